"""``safe-nav verify`` and ``safe-nav run``: verify a policy of a run folder (:mod:`safe_nav.runs`).

``verify`` takes a run folder that training wrote; ``run`` makes one first (collect, train the model and
the policy) and verifies its last checkpoint. Both print the report as a small table and write it,
with its figures, to ``verify_<policy>_<fingerprint>[...]/`` in the run folder.

For scripts: ``--json`` prints the summary (:func:`summary`) as one JSON object on stdout, and the table
and every message on stderr; ``--fail-on LEVEL`` exits with :data:`EXIT_VERDICT` (3) when the verdict is
at or below LEVEL (unsafe < inconclusive < safe). Exit codes: 0 done (with ``--fail-on never``, the
default, whatever the verdict), 1 an error, 2 a usage error, 3 the verdict failed ``--fail-on``, 130
interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safe_nav.options import (
    BOUND_COVERAGE_TARGET,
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
                   help="error bound: trajectory (how far the policy's real episodes stray from the learnt "
                   "model's own path, calibrated first if the run has no error_bound_<policy>.json; the "
                   "nominal loop is verified against C grown by that much: P(collision) <= alpha for a "
                   "fresh episode), calibrated (a per-step box, split conformal on the same closed-loop "
                   "steps: local q * sigma(s, a) for an ensemble, constant conformal for one model: a "
                   "robust statement for the augmented model), or a kind of the bound files (3sigma: the "
                   "paper's, on the validation split)")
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


def _agreement(report: SafetyReport, gt: dict) -> str:
    if gt["verdict_agrees"]:
        return " (agrees)"
    return " (the verifier could not conclude)" if not report.conclusive else " (DIFFERS)"


def _ground_truth_verdict(report: SafetyReport, gt: dict) -> str:
    """The ground truth's verdict, never "safe" beside a counterexample that collides in the true dynamics
    (a report whose ground truth did not roll the counterexample's start out, e.g. an older one)."""
    cex = report.counterexample or {}
    if gt["verdict"] == "safe" and cex.get("true_dynamics_collides"):
        return "unsafe (its sampled starts are safe, but the counterexample collides in the true dynamics)"
    return gt["verdict"] + _agreement(report, gt)


CALIBRATION_KEYS = ("source", "alpha", "n", "n_episodes", "q")


def _route(report: SafetyReport) -> str:
    """`` by the BRT route (clearance 0.27 m > band 0.14 m)`` for a safe verdict, else nothing."""
    route = report.routes.get(report.route or "")
    if not route:
        return ""
    return (f" by the {report.route.upper()} route (clearance {route['clearance']:.4f} m > band "
            f"{route['band']:.4f} m)")


def bound_coverage(report: SafetyReport) -> tuple[str, dict | None]:
    """Where the bound's held-out coverage comes from and the coverage: the ground-truth episodes when they
    were run (held out from any calibration), else the calibration's own held-out episodes."""
    gt_cov = (report.ground_truth or {}).get("coverage")
    if gt_cov:
        if "all_starts" in gt_cov:  # the trajectory bound: over the ground truth's i.i.d. starts
            return f"{gt_cov['episodes']} G.T. episodes from i.i.d. starts", gt_cov
        return f"{report.ground_truth['starts']} G.T. episodes", gt_cov
    cov = report.bound.get("coverage")
    if cov and "episodes" in cov:
        return f"{cov['episodes']} held-out calibration episodes", cov
    return "", None


def _is_trajectory(report: SafetyReport) -> bool:
    return report.bound_kind == "trajectory"


def _coverage_text(report: SafetyReport, cov: dict, where: str) -> str:
    """The bound's held-out coverage in one phrase, with what each number means."""
    if _is_trajectory(report):
        pac = (report.bound.get("coverage") or {}).get("pac_coverage_95")
        return (f"{cov['episode_coverage']:.3f} of whole episodes stray less than q from the model's path "
                f"({where})" + (f"; at least {pac:.3f} of fresh episodes, with 95 % confidence"
                                if pac is not None else ""))
    text = (f"{cov['step_coverage']:.3f} of steps and {cov['episode_coverage']:.3f} of whole episodes within "
            f"the bound ({where})")
    ratio = cov.get("max_ratio")
    known = ratio is not None and math.isfinite(ratio)
    return text + (f"; largest residual {ratio:.2f}x the bound" if known else "")


def _caveat(report: SafetyReport, cov: dict) -> str:
    """What a "safe" verdict does not show, given the bound's held-out coverage ("" when nothing)."""
    if _is_trajectory(report):
        pac = (report.bound.get("coverage") or {}).get("pac_coverage_95")
        if pac is not None and cov["episode_coverage"] < pac:
            return (f" (but the bound covers only {cov['episode_coverage']:.3f} of held-out episodes, below "
                    f"its 95 % level {pac:.3f}: the episodes may not be exchangeable with the calibration's)")
        return ""
    if cov["step_coverage"] < BOUND_COVERAGE_TARGET:
        return (f" (but the bound covers only {cov['step_coverage']:.3f} of held-out steps, below "
                f"{BOUND_COVERAGE_TARGET}: safe for the learnt model, not shown for the true system)")
    return ""


def bound_rows(report: SafetyReport) -> list[tuple[str, str]]:
    """The verdict's first line and the bound line beside it: which bound, and the share of held-out
    closed-loop steps and episodes it covers (for a trajectory bound: of episodes that stray less than q
    from the model's path). A "safe" whose bound covers fewer than it should says so on its first line."""
    where, cov = bound_coverage(report)
    source = report.bound.get("source") or "?"
    verdict = report.verdict + _route(report)
    label = "verdict (learnt model's nominal paths)" if _is_trajectory(report) else \
        "verdict (augmented learnt model)"
    name = report.bound_kind
    if _is_trajectory(report):
        name += f" (q = {report.bound.get('q', float('nan')):.4f} m, alpha {report.bound.get('alpha')})"
    if cov is None:
        line = f"{name} ({source}); held-out coverage not measured"
        if report.verdict == "safe":
            verdict += " (under a bound whose coverage of the true errors was not measured)"
    else:
        line = f"{name} ({source}); held-out coverage: {_coverage_text(report, cov, where)}"
        if report.verdict == "safe":
            verdict += _caveat(report, cov)
    return [(label, verdict), ("bound", line)]


def _per_step_text(report: SafetyReport) -> str:
    """The per-step box the tubes were solved with (none for a trajectory bound: C grown by q instead)."""
    if _is_trajectory(report):
        return (f"no per-step box: the nominal loop against C grown by q = {report.bound.get('q', 0.0):.4f} "
                f"m (time-indexed: q_time = {report.bound.get('q_time', float('nan')):.4f} m)")
    return ", ".join(f"{x:.2e}" for x in report.error_bound) + (
        " (envelope of q sigma(s, a))" if report.bound.get("state_dependent") else "")


def format_report(report: SafetyReport) -> str:
    """A small text table of a report's answers."""
    rows = [*bound_rows(report)]
    if getattr(report, "guarantee", None):
        rows.append(("what the verdict rests on", f"{report.guarantee['rests_on']} "
                     f"({report.guarantee['kind']}): {report.guarantee['text']}"))
    rows += [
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
        (f"error bound ({report.bound_kind})", _per_step_text(report)),
        ("bound calibration", ", ".join(f"{k} {report.bound[k]}" for k in CALIBRATION_KEYS
                                        if report.bound.get(k) is not None) or "n/a"),
    ]
    gt = report.ground_truth
    if gt:
        known = gt.get("known_starts", 0)
        of = f"{gt['starts']}" + (f" starts: {gt['starts'] - known} sampled, {known} the report's own"
                                  if known else "")
        rows += [
            ("ground-truth verdict", _ground_truth_verdict(report, gt)),
            ("ground-truth safe fraction", f"{gt['true_safe_fraction']:.4f}"),
            ("false-safe rate", f"{gt['false_safe_rate']:.4f} ({gt['false_safe']} of {of})"),
            ("conservatism (false unsafe)", f"{gt['conservatism']:.4f}"),
            ("IoU of S_safe with ground truth", f"{gt['iou']:.4f}"),
        ]
    if getattr(report, "real_system", None):
        rows.append(("real system", report.real_system["text"] + f" ({report.real_system['source']})"))
    if report.adversarial:
        adv = report.adversarial
        rows.append(("adversarial defects", f"{adv['defects']} of {adv['starts']} safe starts"))
    rows.append(("verification time (s)", f"{report.timings.get('total', float('nan')):.2f}"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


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


def _finite(x: Any) -> Any:
    """JSON has no NaN or Infinity: those become null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


GROUND_TRUTH_KEYS = ("verdict", "verdict_agrees", "true_safe_fraction", "false_safe", "false_safe_rate",
                     "conservatism", "iou", "starts", "sampled_starts", "known_starts", "known_colliding",
                     "bound_covers_residuals", "coverage")


def summary(report: SafetyReport, path: Path | None = None) -> dict[str, Any]:
    """The report's answers as plain JSON data: what ``--json`` prints.

    ``verdict``, ``route`` (the verdict's route where the report has one, else null), ``reasons``,
    ``safe_fraction``, ``report`` (the path of report.json), the FRT's margin, clearance and band, the
    obstacles it hits, the counterexample (start, obstacle, step, kind, whether the true dynamics collide
    from it), the self-checks, the true-dynamics FRT's verdict, the error bound, ``ground_truth`` (its
    figures, or null when it was not computed), ``adversarial``, ``guarantee`` (what the verdict rests on:
    the per-step box, robust, or the trajectory bound, probabilistic), ``real_system`` (k collisions in N
    real episodes and the 95 % bound on P(collision) they give, ``verifier.real_system``), ``bound`` (the
    report's bound summary) and the timings.
    """
    cex = report.counterexample
    gt = report.ground_truth
    out: dict[str, Any] = {
        "verdict": report.verdict,
        "route": getattr(report, "route", None),
        "routes": getattr(report, "routes", None) or None,
        "reasons": list(report.reasons),
        "safe_fraction": report.safe_fraction,
        "report": None if path is None else str(path),
        "env_id": report.env_id,
        "margin": report.margin,
        "clearance": report.clearance,
        "resolution_band": report.resolution_band,
        "hit_obstacles": list(report.hit_obstacles),
        "counterexample": None if not cex else {
            k: cex.get(k) for k in ("start", "obstacle", "collision_step", "kind", "true_dynamics_collides")},
        "self_checks": [{k: c.get(k) for k in ("name", "passed", "checked", "failed")}
                        for c in report.self_checks],
        "verdict_true_dynamics": report.frt_true["verdict"] if report.frt_true else None,
        "consistent": report.consistent,
        "bound_kind": report.bound_kind,
        "error_bound": list(report.error_bound),
        "grid_shape": list(report.grid_shape),
        "ground_truth": None if not gt else {k: gt[k] for k in GROUND_TRUTH_KEYS if k in gt}
        | {"verdict": _ground_truth_verdict(report, gt).split(" ")[0]},
        "adversarial": None if not report.adversarial else {
            k: report.adversarial.get(k) for k in ("starts", "defects", "touching")},
        "guarantee": getattr(report, "guarantee", None) or None,
        "real_system": getattr(report, "real_system", None),
        "bound": dict(report.bound),
        "timings": dict(report.timings),
    }
    return _finite(out)


def _finish(report: SafetyReport, path: Path, args: argparse.Namespace, tail: str) -> int:
    """Print the table (stdout; stderr with --json), the JSON summary (--json) and the exit code."""
    table = sys.stderr if args.json else sys.stdout
    print(format_report(report), file=table)
    print(tail, file=table)
    if args.json and not _write_stdout(json.dumps(summary(report, path), sort_keys=False)):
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
