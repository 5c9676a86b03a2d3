"""Benchmark a sweep of 8 land verifications on the Ray executor against the local one.

Two existing run folders x two checkpoints x two bound kinds (3 sigma and conformal), each verified at
201^2 and checked against 2000 ground-truth starts (``safe_nav.reproduction.sweep``, the ``runs:``
source), once with
``--executor local`` and once with ``--executor ray`` on a local Ray instance of ``--num-cpus`` CPUs,
each into a fresh output folder (nothing cached). The numba kernels are compiled once before (one
verification at 201^2), so both read them from the disk cache. Prints one JSON line per executor (wall
time, Ray's start-up included, and the verdicts) and one comparing them.

On the project's 2-core machine expect no speed-up (a verification already uses both cores); the point
is that the same sweep scales out unchanged to a cluster (``--address``).

    python -m benchmarks.sweep [--runs results/SafeLandNav-v0/model_300 results/SafeLandNav-v0/model_1000]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main() -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--runs", type=Path, nargs="+",
                        default=[Path("results/SafeLandNav-v0/model_300"),
                                 Path("results/SafeLandNav-v0/model_1000")])
    parser.add_argument("--episodes", type=int, nargs="+", default=[100, 600])
    parser.add_argument("--bounds", nargs="+", default=["3sigma", "conformal"])
    parser.add_argument("--gt-starts", type=int, default=2000)
    parser.add_argument("--num-cpus", type=int, default=2)
    parser.add_argument("--address", default=None, help="an existing Ray cluster instead of a local one")
    args = parser.parse_args()

    import torch

    from safe_nav import load_run, verify_policy
    from safe_nav.reproduction.sweep import SweepConfig, run_sweep

    torch.set_num_threads(1)
    with load_run(args.runs[0]) as run:  # compile the kernels of a 201^2 verification (disk cache) first
        verify_policy(run, run.policy(f"policy_ep{args.episodes[0]}.zip"), run.bound())

    rows = {}
    for executor in ("local", "ray"):
        with tempfile.TemporaryDirectory(prefix=f"sweep-{executor}-") as out:
            t0 = time.perf_counter()
            if executor == "ray" and args.address is None:
                import ray

                ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False)
            config = SweepConfig(out=Path(out), runs=tuple(args.runs), episodes=tuple(args.episodes),
                                 bounds=tuple(args.bounds), gt_starts=args.gt_starts, executor=executor,
                                 address=args.address)
            result = run_sweep(config)
            wall = time.perf_counter() - t0
        rows[executor] = {"executor": executor, "verifications": len(result.rows), "wall_s": round(wall, 1),
                          "stage_s": [r["verify_s"] for r in result.rows],
                          "verdicts": [r["verdict"] for r in result.rows]}
        print(json.dumps(rows[executor]), flush=True)
    print(json.dumps({"ray_over_local": round(rows["ray"]["wall_s"] / rows["local"]["wall_s"], 2),
                      "same_verdicts": rows["ray"]["verdicts"] == rows["local"]["verdicts"],
                      "num_cpus": args.num_cpus}), flush=True)


if __name__ == "__main__":
    main()
