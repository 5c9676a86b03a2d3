"""``safe-nav verify`` and ``safe-nav run``: the verifier's subcommands (``reproduce`` lives beside it).

Run folder layout (written by ``safe-nav collect / train-model / train-policy``, read here)::

    runs/<env>/<name>/data.npz  model.pt  error_bound.json  policy_ep100.zip ...
    runs/<env>/<name>/verify_<policy>_<fingerprint>[_<bound>][_grid<N>][_<scheme>]/
        report.json  report.npz  *.png

The folder name carries the policy file's stem and its behavioural fingerprint, so the reports of two
policies (two checkpoints, or a file from elsewhere with the same name) never replace each other, and a
folder is written whole (report, then figures) or replaced whole: stale figures never stay beside a new
report.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from verifier.verify import SafetyReport


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("verify", help="verify a trained policy on its learnt model (FRT, BRT, S_safe)")
    p.add_argument("--run", required=True, type=Path, help="run folder with model.pt and error_bound.json")
    p.add_argument("--policy", default="policy_ep600.zip", help="policy file, relative to --run or a path")
    _add_verify_options(p)
    p.set_defaults(func=cmd_verify)

    p = subparsers.add_parser("run", help="the whole pipeline: collect, train model and policy, verify, plot")
    p.add_argument("env", help="environment id, e.g. SafeLandNav-v0")
    p.add_argument("--env-config", dest="env_config_file", metavar="FILE.json", default=None,
                   help="env configuration (gym.make keywords as JSON, or an env_config.json record)")
    p.add_argument("--samples", type=int, default=1000, help="random transitions for the model")
    p.add_argument("--episodes", default="100,300,600", help="policy checkpoints (episodes in the model)")
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<env>/default)")
    _add_verify_options(p)
    p.set_defaults(func=cmd_run)

    try:
        from verifier.reproduce import add_reproduce_command
    except ImportError:  # the reproduce pipeline is optional at import time of the CLI
        return
    add_reproduce_command(subparsers)


def _grid_option(text: str) -> int | str:
    if text == "auto":
        return "auto"
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--grid takes a number of nodes or 'auto', not {text!r}") from None
    if value < 8:
        raise argparse.ArgumentTypeError(f"--grid needs at least 8 nodes per dimension, got {value}")
    return value


def _add_verify_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bound", choices=("3sigma", "conformal", "local", "local_episode"), default="3sigma",
                   help="error bound kind (local: q * sigma(s, a) of the model ensemble, per grid node)")
    p.add_argument("--calibration", choices=("auto", "validation"), default="auto",
                   help="auto: the policy's closed-loop bound file (safe-nav calibrate) when it exists, else "
                   "the model's validation split (error_bound.json)")
    p.add_argument("--grid", type=_grid_option, default=None,
                   help="grid nodes per dimension (default 201 / 81), or 'auto': refine 201 -> 301 -> 401 "
                   "(2-D) or 81 -> 121 (3-D) until the verdict is conclusive")
    p.add_argument("--trust-policy-file", action="store_true",
                   help="load the policy with SB3's full loader, which runs code stored in the file")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars of the solves (default: when the terminal is interactive)")
    p.add_argument("--scheme", default="weno5", choices=("first", "eno2", "weno3", "weno5"))
    p.add_argument("--gt-starts", type=int, default=2000, help="ground-truth starts in S0 (0 to skip)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-plots", action="store_true", help="skip the figures")


def verify_run(
    run: Path,
    policy_file: str | Path,
    bound_kind: str = "3sigma",
    grid: int | str | None = None,
    scheme: str = "weno5",
    gt_starts: int = 2000,
    seed: int = 0,
    plots: bool = True,
    trusted: bool = False,
    progress: bool = False,
    calibration: str = "auto",
) -> tuple[SafetyReport, Path]:
    """Verify one policy of a run folder; writes ``verify_<policy>_<fingerprint>[...]/report.json``
    (+ .npz, figures) beside the run's files (see the module docstring)."""
    import torch

    from training.envs import load_run_env
    from training.error_bound import load as load_bound
    from training.error_bound import path_for
    from training.model import LearnedModel
    from training.policy import load_policy
    from verifier import ground_truth
    from verifier.verify import verify

    torch.set_num_threads(1)
    run = Path(run)
    model_path = run / "model.pt"
    if not model_path.is_file():
        raise FileNotFoundError(f"{model_path} not found: train a model first (safe-nav train-model)")
    env = load_run_env(run)  # the run's own env configuration (env_config.json), the defaults for old runs
    model = LearnedModel.load(model_path, env_config=env)
    policy_path = Path(policy_file)
    if not policy_path.is_absolute() and not policy_path.exists():
        policy_path = run / policy_path
    policy = load_policy(policy_path, env_id=model.env_id, trusted=trusted, env_config=env)
    bound_file = path_for(run, policy_path) if calibration == "auto" else run / "error_bound.json"
    bound = load_bound(bound_file, kind=bound_kind, env_id=model.env_id, model=model, env_config=env)
    geometry = env.unwrapped.geometry
    report = verify(env, model, policy, bound, grid=grid, scheme=scheme, progress=progress,
                    rng=np.random.default_rng(seed))
    truth = None
    if gt_starts > 0:
        truth = ground_truth.evaluate(report, geometry, policy, model, env.unwrapped.true_step,
                                      starts=gt_starts, rng=np.random.default_rng(seed),
                                      process_actions=env.unwrapped.process_actions, error_bound=bound)
    # one folder per policy and configuration, so verifying never overwrites another's report
    suffix = ("" if bound_kind == "3sigma" else f"_{bound_kind}") + ("" if grid is None else f"_grid{grid}")
    suffix += "" if bound_file.name == "error_bound.json" else "_closedloop"
    suffix += "" if scheme == "weno5" else f"_{scheme}"
    out = run / f"verify_{policy_path.stem}_{report.fingerprints['policy'][:8]}{suffix}"
    path = write_report_folder(out, report, geometry, truth if plots else None, plots)
    env.close()
    return report, path


def write_report_folder(out: Path, report: SafetyReport, geometry, truth, plots: bool) -> Path:
    """Write the report (and figures) into a fresh sibling folder, then swap it in for ``out``: a folder
    holds one report and its own figures, never a mix of two runs."""
    import shutil
    import tempfile

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        report.save(tmp / "report.json")
        if plots:
            from verifier.plots import write_report_figures

            write_report_figures(report, geometry, tmp, *((truth.starts, truth.unsafe) if truth else ()))
        tmp.chmod(0o755)
        if out.exists():
            old = out.with_name(f".{out.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / "report.json"


def _agreement(report: SafetyReport, gt: dict) -> str:
    if gt["verdict_agrees"]:
        return " (agrees)"
    return " (the verifier could not conclude)" if not report.conclusive else " (DIFFERS)"


def _progress(args: argparse.Namespace) -> bool:
    import sys

    return sys.stderr.isatty() if args.progress is None else bool(args.progress)


CALIBRATION_KEYS = ("source", "alpha", "n", "n_episodes", "q")


def format_report(report: SafetyReport) -> str:
    """A small text table of a report's answers."""
    rows = [
        ("verdict (augmented learnt model)", report.verdict),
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


def cmd_verify(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    report, path = verify_run(args.run, args.policy, args.bound, args.grid, args.scheme, args.gt_starts,
                              args.seed, not args.no_plots, trusted=args.trust_policy_file,
                              progress=_progress(args), calibration=args.calibration)
    print(format_report(report))
    print(f"report: {path} ({time.perf_counter() - t0:.1f} s)")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from training.commands import resolve_env, run_pipeline
    from training.envs import config_fingerprint

    resolve_env(args)
    episodes = tuple(int(e) for e in str(args.episodes).split(",") if e.strip())
    tag = config_fingerprint(args.env, args.env_config) if args.env_config is not None else None
    run = args.out or Path("runs") / args.env / ("default" if not tag else f"default-cfg{tag[:8]}")
    t0 = time.perf_counter()
    run_pipeline(args.env, run, samples=args.samples, episodes=episodes, seed=args.seed,
                 env_config=args.env_config)
    report, path = verify_run(run, f"policy_ep{max(episodes)}.zip", args.bound, args.grid, args.scheme,
                              args.gt_starts, args.seed, not args.no_plots, progress=_progress(args))
    print(format_report(report))
    print(f"report: {path}; figures in {path.parent} ({time.perf_counter() - t0:.1f} s in all)")
    return 0
