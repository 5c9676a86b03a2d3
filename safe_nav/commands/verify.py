"""``safe-nav verify`` and ``safe-nav run``: verify a policy of a run folder (:mod:`safe_nav.runs`).

``verify`` takes a run folder that training wrote; ``run`` makes one first (collect, train the model and
the policy) and verifies its last checkpoint. Both print the report as a small table and write it,
with its figures, to ``verify_<policy>_<fingerprint>[...]/`` in the run folder.

For scripts: ``--json`` prints the summary (``safe_nav.report_summary``) as one JSON object on stdout,
and the table and every message on stderr; ``--fail-on LEVEL`` exits with :data:`EXIT_VERDICT` (3) when
the verdict is at or below LEVEL (unsafe < inconclusive < safe). Exit codes: 0 done (with
``--fail-on never``, the default, whatever the verdict), 1 an error, 2 a usage error, 3 the verdict failed
``--fail-on``, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from safe_nav.options import (
    VERIFY_BOUNDS,
    add_ensemble,
    add_env_config,
    add_episodes,
    add_parser,
    add_progress,
    add_seed,
    add_solver,
    grid_option,
    non_negative_int,
    positive_int,
    progress_of,
    resolve_env,
    solver_settings,
)
from safe_nav.report_text import format_report, report_summary

if TYPE_CHECKING:
    from verifier.report import SafetyReport

EXIT_VERDICT = 3  # the verdict is at or below --fail-on
VERDICT_ORDER = ("unsafe", "inconclusive", "safe")  # worst first
FAIL_ON = ("unsafe", "inconclusive", "never")


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = add_parser(subparsers, "verify", "verify a trained policy on its learnt model (FRT, BRT, S_safe)")
    p.add_argument("--run", required=True, type=Path, help="run folder with model.pt and error_bound.json")
    p.add_argument("--policy", default="policy_ep600.zip",
                   help="policy file (an SB3 zip or an ONNX graph, .onnx), relative to --run or a path")
    p.add_argument("--vecnormalize", type=Path, default=None, metavar="PATH",
                   help="the VecNormalize statistics the policy was trained with (VecNormalize.save's .pkl, "
                   "read without running code, or an .npz of mean, var, clip_obs, epsilon), relative to "
                   "--run or a path")
    p.add_argument("--action-rescale", type=action_range, default=None, metavar="LOW,HIGH",
                   help="the policy was trained under gymnasium's RescaleAction(env, LOW, HIGH): its actions "
                   "in [LOW, HIGH] are mapped onto the env's action box")
    _add_verify_options(p)
    p.set_defaults(func=cmd_verify)

    p = add_parser(subparsers, "run", "the whole pipeline: collect, train model and policy, verify, plot")
    p.add_argument("env", help="environment id, e.g. SafeLandNav-v0")
    add_env_config(p)
    p.add_argument("--samples", type=positive_int, default=1000, help="random transitions for the model")
    add_ensemble(p, 1, help="model members (1: the paper's single model, verified under the constant "
                 "conformal bound; more: the local bound q * sigma(s, a) from their spread)")
    add_episodes(p)
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (none: runs/<env>/default, -cfg<hash> for a configured env)")
    _add_verify_options(p)
    p.set_defaults(func=cmd_run)


def _add_verify_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bound", choices=VERIFY_BOUNDS, default="trajectory",
                   help="error bound: trajectory (how much closer to C the policy's real episodes come than "
                   "the learnt model's own path, calibrated first if the run has no "
                   "error_bound_<policy>.json; the nominal loop is verified against C grown by that "
                   "much: P(collision) <= alpha for a fresh episode), calibrated (a per-step box, split "
                   "conformal on the same closed-loop steps: local q * sigma(s, a) for an ensemble, "
                   "constant conformal for one model: a robust statement for the augmented model), or a "
                   "kind of the bound files (3sigma: the paper's, on the validation split)")
    p.add_argument("--calibration", choices=("auto", "validation"), default="auto",
                   help="auto: the policy's closed-loop bound file (safe-nav calibrate) when it exists, else "
                   "the model's validation split (error_bound.json)")
    p.add_argument("--grid", type=grid_option, default=None,
                   help="grid nodes per dimension (none: 201 in 2-D, 81 in 3-D; 'auto' in 2-D under "
                   "--bound trajectory), or 'auto': refine 201 -> ... -> 801 (2-D) or 81 -> 121 -> 161 "
                   "(3-D) until the verdict is conclusive")
    p.add_argument("--trust-policy-file", action="store_true",
                   help="load the policy with SB3's full loader, which runs code stored in the file")
    add_progress(p)
    add_solver(p)
    p.add_argument("--gt-starts", type=non_negative_int, default=2000,
                   help="ground-truth starts in S0 (0: skip)")
    add_seed(p, "seed of the counterexample search and the ground truth")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--fail-on", choices=FAIL_ON, default="never",
                   help=f"exit with code {EXIT_VERDICT} when the verdict is at or below this level (unsafe < "
                   "inconclusive < safe): unsafe fails on unsafe, inconclusive on both; never: exit 0")
    p.add_argument("--json", action="store_true",
                   help="print the report's summary as one JSON object on stdout (the table and the "
                   "messages go to stderr)")


FLOAT32_MAX = 3.4028234663852886e38  # policies compute in float32: a range beyond it overflows


def action_range(text: str) -> tuple[float, float]:
    """``--action-rescale LOW,HIGH``: two finite numbers, LOW < HIGH."""
    parts = text.split(",")
    try:
        low, high = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--action-rescale must be LOW,HIGH (two numbers), not {text!r}"
                                         ) from None
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise argparse.ArgumentTypeError(f"--action-rescale needs finite LOW < HIGH, got {text!r}")
    if high - low > FLOAT32_MAX or max(abs(low), abs(high)) > FLOAT32_MAX / 2:
        raise argparse.ArgumentTypeError(f"--action-rescale {text}: beyond what a float32 policy output can "
                                         f"hold (|LOW|, |HIGH| and HIGH - LOW at most {FLOAT32_MAX / 2:.3g})")
    return low, high


def fails(verdict: str, fail_on: str) -> bool:
    """Whether ``verdict`` is at or below ``fail_on`` (unsafe < inconclusive < safe; never: never)."""
    if fail_on not in FAIL_ON:
        raise ValueError(f"fail_on must be one of {', '.join(FAIL_ON)}, not {fail_on!r}")
    if verdict not in VERDICT_ORDER:
        raise ValueError(f"unknown verdict {verdict!r}")
    return fail_on != "never" and VERDICT_ORDER.index(verdict) <= VERDICT_ORDER.index(fail_on)


def _finish(report: SafetyReport, path: Path, args: argparse.Namespace, tail: str) -> int:
    """Print the table (stdout; stderr with --json), the JSON summary (--json) and the exit code."""
    table = sys.stderr if args.json else sys.stdout
    print(format_report(report), file=table)
    print(tail, file=table)
    if args.json and not _write_stdout(json.dumps(report_summary(report, path), sort_keys=False)):
        print(f"safe-nav {args.command}: error: the JSON summary could not be written to stdout (closed?); "
              f"the report is {path}", file=sys.stderr)
        return 1
    return EXIT_VERDICT if fails(report.verdict, args.fail_on) else 0


def _write_stdout(text: str) -> bool:
    """Print ``text`` on stdout; False when it cannot be written (stdout closed, a broken pipe)."""
    if sys.stdout is None:  # the process was started with stdout closed
        return False
    try:
        print(text, flush=True)
    except (OSError, ValueError):  # a broken pipe, a closed file
        return False
    return True


def _verify_options(args: argparse.Namespace) -> dict:
    return {"bound_kind": args.bound, "grid": args.grid, "solver": solver_settings(args),
            "gt_starts": args.gt_starts, "seed": args.seed, "plots": not args.no_plots,
            "progress": progress_of(args), "calibration": args.calibration}


def cmd_verify(args: argparse.Namespace) -> int:
    from safe_nav.runs import verify_run
    from training.threads import set_torch_threads

    set_torch_threads(1)
    t0 = time.perf_counter()
    options = {"vecnormalize": args.vecnormalize, "action_rescale": args.action_rescale}
    report, path = verify_run(args.run, args.policy, trusted=args.trust_policy_file, **_verify_options(args),
                              policy_options={k: v for k, v in options.items() if v is not None})
    return _finish(report, path, args, f"report: {path} ({time.perf_counter() - t0:.1f} s)")


def cmd_run(args: argparse.Namespace) -> int:
    from safe_nav.runs import make_run_folder, run_pipeline, verify_run
    from training.envs import config_fingerprint

    resolve_env(args)
    if args.gt_starts:  # the ground truth's cost is refused before the training, not after it
        from training.envs import env_spec
        from verifier.ground_truth_cost import check_ground_truth_cost

        geometry = env_spec(args.env, args.env_config).geometry
        check_ground_truth_cost(geometry, args.gt_starts, int(round(geometry.horizon / geometry.dt)))
    tag = config_fingerprint(args.env, args.env_config) if args.env_config is not None else None
    run = args.out or Path("runs") / args.env / ("default" if not tag else f"default-cfg{tag[:8]}")
    make_run_folder(run, args.env, args.env_config, getattr(args, "created_dirs", None))
    t0 = time.perf_counter()
    run_pipeline(args.env, run, samples=args.samples, episodes=args.episodes, seed=args.seed,
                 ensemble=args.ensemble, env_config=args.env_config, progress=progress_of(args))
    report, path = verify_run(run, f"policy_ep{max(args.episodes)}.zip", **_verify_options(args))
    return _finish(report, path, args,
                   f"report: {path}; figures in {path.parent} ({time.perf_counter() - t0:.1f} s in all)")
