"""Benchmark the whole verification of a trained controller, and its ground truth.

For each env: a model on 1000 random samples and a SAC policy (trained once into ``runs/bench/<env>``
if missing, or taken from ``--run``), then, timed:

- ``verify``: the closed-loop field from the networks (one batched pass), the FRT over the augmented
  learnt model and over the true dynamics, the BRT of each obstacle and of their union (201x201 in
  2-D, 81^3 in 3-D; WENO5 + TVD-RK3, float32), the counterexample search (nominal, box-corner and
  gradient-attack rollouts from S0) and the self-checks of both FRTs; ``added_s`` is the cost of the
  search and the checks, the parts the three-valued verdict added;
- ``ground_truth``: true-dynamics rollouts from 2000 starts in S0 and the adversarial rollouts.

Prints one JSON line per env, bound and stage (median and min over ``--repeats`` runs after a warm-up;
with several ``--bounds`` the verifications alternate between them, so their times are measured side by
side, and a last line gives each bound's median over the first's). Targets: land verification under 5 s
and aerial under 60 s with the search and the self-checks (issue 9), ground truth under 30 s, and a
per-node bound (``local``: q sigma(s, a) at every grid node) within 20 % of the constant one (issue 10).
``--bounds 3sigma trajectory`` times the trajectory route (the nominal loop against C grown by q, and its
real-env replays) beside the per-step one, on the same grid.

    python benchmarks/verify.py --env all [--run DIR --policy policy_ep600.zip] [--bounds 3sigma local]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

ENVS = ("SafeLandNav-v0", "SafeAerialNav-v0")


def ensure_run(env_id: str, run: Path) -> Path:
    from safe_nav import run_pipeline

    if not (run / "model.pt").is_file() or not (run / "policy_ep100.zip").is_file():
        run_pipeline(env_id, run, samples=1000, episodes=(100,), seed=0, progress=False)
    return run


def _bound(run, kind: str, policy_file: str):
    """The validation split's bound of ``kind``; the trajectory bound from the policy's closed-loop file
    (calibrated first when missing: 200 real-env episodes)."""
    if kind != "trajectory":
        return run.bound(kind, calibration="validation")
    return run.bound(kind, policy_file, file=run.closed_loop_bound_file(policy_file))


def bench_env(env_id: str, run_dir: Path, repeats: int, gt_starts: int, policy_file: str,
              kinds: list[str]) -> list[dict]:
    from safe_nav import check_ground_truth, load_run, verify_policy

    run = load_run(run_dir, env_id=env_id)
    policy = run.policy(policy_file)
    bounds = {kind: _bound(run, kind, policy_file) for kind in kinds}

    for bound in bounds.values():
        verify_policy(run, policy, bound, grid=21)  # warm-up: compiles the kernels
    times: dict[str, list[float]] = {kind: [] for kind in kinds}
    reports = {}
    for _ in range(repeats):
        for kind, bound in bounds.items():  # alternate: the bounds see the same machine load
            t0 = time.perf_counter()
            reports[kind] = verify_policy(run, policy, bound)
            times[kind].append(time.perf_counter() - t0)
    rows = []
    for kind, report in reports.items():
        rows.append({
            "env": env_id, "stage": "verify", "bound": kind, "grid": report.grid_shape,
            "scheme": report.scheme,
            "horizon": report.horizon, "median_s": statistics.median(times[kind]), "min_s": min(times[kind]),
            "stages_s": {k: round(v, 3) for k, v in report.timings.items()}, "verdict": report.verdict,
            "safe_fraction": report.safe_fraction, "reasons": report.reasons,
            "added_s": {k: round(report.timings.get(k, 0.0), 3)
                        for k in ("counterexample_search", "self_checks", "true_checks")},
        })
    if len(kinds) > 1:
        base = statistics.median(times[kinds[0]])
        rows.append({"env": env_id, "stage": "verify", "ratio_over_" + kinds[0]:
                     {k: round(statistics.median(v) / base, 3) for k, v in times.items()}})
    report = reports[kinds[0]]
    gt_times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        check_ground_truth(run, report, policy, starts=gt_starts, seed=i)
        gt_times.append(time.perf_counter() - t0)
    rows.append({
        "env": env_id, "stage": "ground_truth", "starts": gt_starts,
        "median_s": statistics.median(gt_times), "min_s": min(gt_times),
        "true_rollouts_s": round(report.timings["ground_truth"], 3),
        "adversarial_s": round(report.timings["adversarial"], 3),
        "adversarial_rollouts": report.adversarial["rollouts"],
    })
    run.close()
    return rows


def main() -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--env", default="SafeLandNav-v0", choices=(*ENVS, "all"))
    parser.add_argument("--run", type=Path, default=None, help="run folder with model.pt and the policy")
    parser.add_argument("--policy", default="policy_ep100.zip", help="policy file in the run folder")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--gt-starts", type=int, default=2000)
    parser.add_argument("--bounds", nargs="+", default=["3sigma"],
                        help="bound kinds to time side by side (local ones need an ensemble model)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for env_id in ENVS if args.env == "all" else (args.env,):
        run = ensure_run(env_id, args.run or Path("runs") / "bench" / env_id)
        for row in bench_env(env_id, run, args.repeats, args.gt_starts, args.policy, args.bounds):
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
