"""The ``safe-nav safe-set`` command: the maximal safe set S* of a run's learnt model.

    safe-nav safe-set --run runs/<env>/<name> [--grid N] [--bound 3sigma|conformal|local|local_episode]
                      [--horizon T] [--scheme weno5] [--report verify_.../report.json] [--no-plots]

reads ``model.pt`` and ``error_bound.json`` of the run folder and its env (``safe_nav.runs.load_run``),
and writes ``<run>/safe_set/safe_set.json`` (+ ``.npz``) and
the figures (``verifier.safe_set_plots``): the folder is written whole into a fresh sibling, after every
check (``--report``'s grid, env and model), and then swapped in, so a failing or ``--no-plots`` run never
leaves a new S* beside old figures. With ``--report`` (a controller's SafetyReport; S* is then
computed on its grid unless ``--grid`` is given) the figures draw its S_safe inside S* and the command
prints its coverage.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from safe_nav.options import BOUND_KINDS, add_parser, add_progress, add_solver, grid_nodes, progress_of

SAFE_SET_DIR = "safe_set"


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = add_parser(subparsers, "safe-set", "the maximal safe set S* of a run's learnt model")
    p.add_argument("--run", required=True, type=Path, help="run folder with model.pt and error_bound.json")
    p.add_argument("--grid", type=grid_nodes, default=None,
                   help="nodes per axis (none: 201 in 2-D, 81 in 3-D)")
    p.add_argument("--bound", choices=BOUND_KINDS, default="3sigma", help="error bound kind")
    p.add_argument("--horizon", type=float, default=None, help="horizon T in s (none: the episode length)")
    add_solver(p)
    p.add_argument("--report", type=Path, default=None,
                   help="a controller's report.json (same grid): draw its S_safe and print its coverage")
    add_progress(p)
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=cmd_safe_set)


def safe_set_run(run: Path, grid=None, bound_kind: str = "3sigma", horizon: float | None = None,
                 scheme: str = "weno5", report_path: Path | None = None, plots: bool = True,
                 progress: bool = False, device: str = "cpu", dtype: str = "float32"):
    """Compute and write ``<run>/safe_set/``; returns ``(SafeSetReport, path of safe_set.json, coverage)``.

    ``grid``: nodes per axis, a ``Grid`` or None (the report's grid with ``report_path``, else the default).
    """
    import torch

    from safe_nav.runs import load_run
    from safe_nav_core.io import folder_swap
    from verifier.maximal_safe_set import coverage, safe_set
    from verifier.verification import SafetyReport

    torch.set_num_threads(1)
    safety = SafetyReport.load(report_path) if report_path is not None else None
    if safety is not None and grid is None:
        grid = safety.grid  # coverage needs S* on the controller's grid
    with load_run(run) as loaded:
        bound = loaded.bound(bound_kind, calibration="validation")
        report = safe_set(loaded.env, loaded.model, bound, grid=grid, horizon=horizon, scheme=scheme,
                          progress=progress, device=device, dtype=dtype)
        cov = None if safety is None else coverage(safety, report, check_bound=False)  # checked first
        out = loaded.path / SAFE_SET_DIR
        with folder_swap(out) as tmp:  # written whole, then swapped in: no stale S* or figures
            report.save(tmp / "safe_set.json")
            if plots:
                from verifier.safe_set_plots import write_safe_set_figures

                write_safe_set_figures(report, loaded.geometry, tmp, safety)
    return report, out / "safe_set.json", cov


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
                                     plots=not args.no_plots, progress=progress_of(args), device=args.device,
                                     dtype=args.dtype)
    print(format_summary(report, cov))
    print(f"wrote {path}")
    return 0
