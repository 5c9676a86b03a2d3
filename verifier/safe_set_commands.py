"""The ``safe-nav safe-set`` command: the maximal safe set S* of a run's learnt model.

    safe-nav safe-set --run runs/<env>/<name> [--grid N] [--bound 3sigma|conformal|local|local_episode]
                      [--horizon T] [--scheme weno5] [--report verify_.../report.json] [--no-plots]

reads ``model.pt`` and ``error_bound.json`` of the run folder and its env (``training.envs.load_run_env``
where the folder records a configured env), and writes ``<run>/safe_set/safe_set.json`` (+ ``.npz``) and
the figures (``verifier.safe_set_plots``). With ``--report`` (a controller's SafetyReport; S* is then
computed on its grid unless ``--grid`` is given) the figures draw its S_safe inside S* and the command
prints its coverage.
"""

from __future__ import annotations

import argparse
from pathlib import Path

SAFE_SET_DIR = "safe_set"


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    from training.error_bound import KINDS

    p = subparsers.add_parser("safe-set", help="the maximal safe set S* of a run's learnt model")
    p.add_argument("--run", required=True, type=Path, help="run folder with model.pt and error_bound.json")
    p.add_argument("--grid", type=int, default=None, help="nodes per axis (default 201 in 2-D, 81 in 3-D)")
    p.add_argument("--bound", choices=KINDS, default="3sigma", help="error bound kind")
    p.add_argument("--horizon", type=float, default=None, help="horizon T in s (default the episode length)")
    p.add_argument("--scheme", default="weno5", choices=("first", "eno2", "weno3", "weno5"))
    p.add_argument("--report", type=Path, default=None,
                   help="a controller's report.json (same grid): draw its S_safe and print its coverage")
    p.add_argument("--progress", action="store_true", help="show the solver's progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=cmd_safe_set)


def load_run(run: Path, bound_kind: str):
    """The env, model and error bound of a run folder."""
    import training.envs as envs
    from training.error_bound import load as load_bound
    from training.model import LearnedModel

    model_path = run / "model.pt"
    if not model_path.is_file():
        raise FileNotFoundError(f"{model_path} not found: train a model first (safe-nav train-model)")
    model = LearnedModel.load(model_path)
    bound = load_bound(run / "error_bound.json", kind=bound_kind, env_id=model.env_id, model=model)
    load_run_env = getattr(envs, "load_run_env", None)
    env = load_run_env(run, model.env_id) if load_run_env is not None else envs.make_env(model.env_id)
    return env, model, bound


def safe_set_run(run: Path, grid=None, bound_kind: str = "3sigma", horizon: float | None = None,
                 scheme: str = "weno5", report_path: Path | None = None, plots: bool = True,
                 progress: bool = False):
    """Compute and write ``<run>/safe_set/``; returns ``(SafeSetReport, path of safe_set.json, coverage)``.

    ``grid``: nodes per axis, a ``Grid`` or None (the report's grid with ``report_path``, else the default).
    """
    import torch

    from verifier.safe_set import coverage, safe_set
    from verifier.verify import SafetyReport

    torch.set_num_threads(1)
    run = Path(run)
    env, model, bound = load_run(run, bound_kind)
    safety = SafetyReport.load(report_path) if report_path is not None else None
    if safety is not None and grid is None:
        grid = safety.grid  # coverage needs S* on the controller's grid
    report = safe_set(env, model, bound, grid=grid, horizon=horizon, scheme=scheme, progress=progress)
    out = run / SAFE_SET_DIR
    path = report.save(out / "safe_set.json")
    cov = None if safety is None else coverage(safety, report, check_bound=False)
    if plots:
        from verifier.safe_set_plots import write_safe_set_figures

        write_safe_set_figures(report, env.unwrapped.geometry, out, safety)
    env.close()
    return report, path, cov


def format_summary(report, cov: float | None) -> str:
    rows = [
        ("env", report.env_id),
        ("grid", " x ".join(map(str, report.grid_shape))),
        ("actions (K)", str(len(report.actions))),
        (f"error bound ({report.bound_kind})", ", ".join(f"{x:.2e}" for x in report.error_bound)),
        ("horizon", f"{report.horizon:g} s ({report.steps} solver steps)"),
        ("S* share of the grid", f"{100 * report.s_star_fraction:.1f} %"),
        ("S* n S0 share of S0", f"{100 * report.s0_fraction:.1f} % ({report.s_star_s0_nodes} of "
                                f"{report.s0_nodes} nodes)"),
        ("solve", f"{report.timings.get('solve', 0.0):.1f} s "
                  f"(total {report.timings.get('total', 0.0):.1f} s)"),
    ]
    if cov is not None:
        rows.append(("coverage of S_safe(pi)", f"{cov:.3f}"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def cmd_safe_set(args: argparse.Namespace) -> int:
    report, path, cov = safe_set_run(args.run, args.grid, args.bound, args.horizon, args.scheme, args.report,
                                     plots=not args.no_plots, progress=args.progress)
    print(format_summary(report, cov))
    print(f"wrote {path}")
    return 0
