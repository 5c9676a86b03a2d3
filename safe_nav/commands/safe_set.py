"""The ``safe-nav safe-set`` command: the maximal safe set S* of a run's learnt model.

    safe-nav safe-set --run runs/<env>/<name> [--grid N] [--bound KIND]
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

from safe_nav.options import (
    BOUND_KINDS,
    DEFAULT_BOUND_KIND,
    add_parser,
    add_progress,
    add_solver,
    grid_nodes,
    progress_of,
    solver_settings,
)


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = add_parser(subparsers, "safe-set", "the maximal safe set S* of a run's learnt model")
    p.add_argument("--run", required=True, type=Path, help="run folder with model.pt and error_bound.json")
    p.add_argument("--grid", type=grid_nodes, default=None,
                   help="nodes per axis (none: 201 in 2-D, 81 in 3-D)")
    p.add_argument("--bound", choices=BOUND_KINDS, default=DEFAULT_BOUND_KIND, help="error bound kind")
    p.add_argument("--horizon", type=float, default=None, help="horizon T in s (none: the episode length)")
    add_solver(p)
    p.add_argument("--report", type=Path, default=None,
                   help="a controller's report.json (same grid), relative to --run or a path: draw its "
                   "S_safe and print its coverage")
    add_progress(p)
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=cmd_safe_set)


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
    from safe_nav.runs import safe_set_run

    report, path, cov = safe_set_run(args.run, args.grid, args.bound, args.horizon,
                                     solver=solver_settings(args), report_path=args.report,
                                     plots=not args.no_plots, progress=progress_of(args))
    print(format_summary(report, cov))
    print(f"wrote {path}")
    return 0
