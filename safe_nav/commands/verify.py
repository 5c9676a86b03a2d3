"""``safe-nav verify`` and ``safe-nav run``: verify a policy of a run folder (:mod:`safe_nav.runs`).

``verify`` takes a run folder that training wrote; ``run`` makes one first (collect, train the model and
the policy) and verifies its last checkpoint. Both print the report as a small table and write it,
with its figures, to ``verify_<policy>_<fingerprint>[...]/`` in the run folder.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

from safe_nav.options import (
    BOUND_KINDS,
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
)

if TYPE_CHECKING:
    from verifier.verification import SafetyReport


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = add_parser(subparsers, "verify", "verify a trained policy on its learnt model (FRT, BRT, S_safe)")
    p.add_argument("--run", required=True, type=Path, help="run folder with model.pt and error_bound.json")
    p.add_argument("--policy", default="policy_ep600.zip", help="policy file, relative to --run or a path")
    _add_verify_options(p)
    p.set_defaults(func=cmd_verify)

    p = add_parser(subparsers, "run", "the whole pipeline: collect, train model and policy, verify, plot")
    p.add_argument("env", help="environment id, e.g. SafeLandNav-v0")
    add_env_config(p)
    p.add_argument("--samples", type=positive_int, default=1000, help="random transitions for the model")
    add_episodes(p)
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (none: runs/<env>/default, -cfg<hash> for a configured env)")
    _add_verify_options(p)
    p.set_defaults(func=cmd_run)


def _add_verify_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bound", choices=BOUND_KINDS, default="3sigma",
                   help="error bound kind (local: q * sigma(s, a) of the model ensemble, per grid node)")
    p.add_argument("--calibration", choices=("auto", "validation"), default="auto",
                   help="auto: the policy's closed-loop bound file (safe-nav calibrate) when it exists, else "
                   "the model's validation split (error_bound.json)")
    p.add_argument("--grid", type=grid_option, default=None,
                   help="grid nodes per dimension (none: 201 in 2-D, 81 in 3-D), or 'auto': refine 201 -> "
                   "... -> 801 (2-D) or 81 -> 121 -> 161 (3-D) until the verdict is conclusive")
    p.add_argument("--trust-policy-file", action="store_true",
                   help="load the policy with SB3's full loader, which runs code stored in the file")
    add_progress(p)
    add_solver(p)
    p.add_argument("--gt-starts", type=non_negative_int, default=2000,
                   help="ground-truth starts in S0 (0: skip)")
    add_seed(p, "seed of the counterexample search and the ground truth")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")


def _agreement(report: SafetyReport, gt: dict) -> str:
    if gt["verdict_agrees"]:
        return " (agrees)"
    return " (the verifier could not conclude)" if not report.conclusive else " (DIFFERS)"


CALIBRATION_KEYS = ("source", "alpha", "n", "n_episodes", "q")


def _route(report: SafetyReport) -> str:
    """`` by the BRT route (clearance 0.27 m > band 0.14 m)`` for a safe verdict, else nothing."""
    route = report.routes.get(report.route or "")
    if not route:
        return ""
    return (f" by the {report.route.upper()} route (clearance {route['clearance']:.4f} m > band "
            f"{route['band']:.4f} m)")


def format_report(report: SafetyReport) -> str:
    """A small text table of a report's answers."""
    rows = [
        ("verdict (augmented learnt model)", report.verdict + _route(report)),
        ("FRT margin", f"{report.margin:.4f}"),
        ("FRT clearance / resolution band (m)", f"{report.clearance:.4f} / {report.resolution_band:.4f}"),
        ("FRT hits obstacles", ", ".join(map(str, report.hit_obstacles)) or "none"),
    ]
    for reason in report.reasons:
        rows.append(("  reason", reason))
    cex = report.counterexample
    if cex:
        true = {True: "collides", False: "does not collide", None: "not checked"}[
            cex.get("true_dynamics_collides")]
        rows.append(("counterexample", f"start {[round(x, 3) for x in cex['start']]}, obstacle "
                     f"{cex['obstacle']} at step {cex['collision_step']} ({cex['kind']}); true dynamics "
                     f"from it: {true}"))
    for check in report.self_checks:
        rows.append((f"self-check {check['name']}", "passed" if check["passed"]
                     else f"FAILED ({check['failed']} of {check['checked']})"))
    if report.frt_true:
        rows.append(("verdict (true dynamics FRT)", report.frt_true["verdict"]))
    for step in report.refinement:
        rows.append(("grid refinement", f"{step['grid']}: {step.get('verdict', step.get('skipped'))}"))
    rows += [
        ("safe fraction of S0 (S_safe)", f"{report.safe_fraction:.4f}"),
        ("FRT and BRT agree", "yes" if report.consistent else "NO: " + "; ".join(report.notes)),
        (f"error bound ({report.bound_kind})", ", ".join(f"{x:.2e}" for x in report.error_bound)
         + (" (envelope of q sigma(s, a))" if report.bound.get("state_dependent") else "")),
        ("bound calibration", ", ".join(f"{k} {report.bound[k]}" for k in CALIBRATION_KEYS
                                        if report.bound.get(k) is not None) or "n/a"),
    ]
    gt = report.ground_truth
    if gt:
        rows += [
            ("ground-truth verdict", gt["verdict"] + _agreement(report, gt)),
            ("ground-truth safe fraction", f"{gt['true_safe_fraction']:.4f}"),
            ("false-safe rate", f"{gt['false_safe_rate']:.4f} ({gt['false_safe']} of {gt['starts']})"),
            ("conservatism (false unsafe)", f"{gt['conservatism']:.4f}"),
            ("IoU of S_safe with ground truth", f"{gt['iou']:.4f}"),
            ("bound covers true residuals", "yes" if gt["bound_covers_residuals"] else "no"),
        ]
        cov = gt.get("coverage")
        if cov:
            rows.append(("held-out coverage (G.T. episodes)",
                         f"steps {cov['step_coverage']:.3f}, episodes {cov['episode_coverage']:.3f}, "
                         f"max residual / bound {cov['max_ratio']:.2f}"))
    if report.adversarial:
        adv = report.adversarial
        rows.append(("adversarial defects", f"{adv['defects']} of {adv['starts']} safe starts"))
    rows.append(("verification time (s)", f"{report.timings.get('total', float('nan')):.2f}"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _verify_options(args: argparse.Namespace) -> dict:
    return {"bound_kind": args.bound, "grid": args.grid, "scheme": args.scheme, "gt_starts": args.gt_starts,
            "seed": args.seed, "plots": not args.no_plots, "progress": progress_of(args),
            "calibration": args.calibration, "device": args.device, "dtype": args.dtype}


def cmd_verify(args: argparse.Namespace) -> int:
    import torch

    from safe_nav.runs import verify_run

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    report, path = verify_run(args.run, args.policy, trusted=args.trust_policy_file, **_verify_options(args))
    print(format_report(report))
    print(f"report: {path} ({time.perf_counter() - t0:.1f} s)")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from safe_nav.commands.training import make_run_folder
    from safe_nav.runs import run_pipeline, verify_run
    from training.envs import config_fingerprint

    resolve_env(args)
    if args.gt_starts:  # the ground truth's cost is refused before the training, not after it
        from training.envs import env_spec
        from verifier.ground_truth_cost import check_ground_truth_cost

        geometry = env_spec(args.env, args.env_config).geometry
        check_ground_truth_cost(geometry, args.gt_starts, int(round(geometry.horizon / geometry.dt)))
    tag = config_fingerprint(args.env, args.env_config) if args.env_config is not None else None
    run = args.out or Path("runs") / args.env / ("default" if not tag else f"default-cfg{tag[:8]}")
    make_run_folder(args, run)
    t0 = time.perf_counter()
    run_pipeline(args.env, run, samples=args.samples, episodes=args.episodes, seed=args.seed,
                 env_config=args.env_config, progress=progress_of(args))
    report, path = verify_run(run, f"policy_ep{max(args.episodes)}.zip", **_verify_options(args))
    print(format_report(report))
    print(f"report: {path}; figures in {path.parent} ({time.perf_counter() - t0:.1f} s in all)")
    return 0
