"""``safe-nav verify-system FILE [--grid N|auto] [--json] [--fail-on ...]``: verify a user's own system.

FILE is a problem file (:mod:`verifier.system.problem_file`: YAML that runs no code); the controller is an
ONNX graph (read by :mod:`verifier.system.controllers`) or an SB3 zip (read by
``training.policy.load_policy``, which unpickles nothing). The command prints the verdict, the route, the
clearance, the band, the safe part of X0, the counterexample (its start, the time and point of the
violation, the replayed trajectory) and the time, and the field's result line ``name,result,time``
(verified / falsified / unknown). ``--json`` prints one JSON object on stdout instead, and the result line
on stderr. A figure (``--figure``, default ``<name>.verify.png`` in the current folder; ``--no-figure``)
shows slices of the value, the spec's sets and the counterexample.

Exit codes: 0 done (with ``--fail-on never``, the default), 1 an error (a malformed file: the key and its
line), 2 a usage error, 3 the verdict is at or below ``--fail-on`` (unsafe < inconclusive < safe).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from safe_nav.options import add_parser, add_seed, grid_option

EXIT_VERDICT = 3
ORDER = ("unsafe", "inconclusive", "safe")  # worst first
FAIL_ON = ("unsafe", "inconclusive", "never")


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = add_parser(subparsers, "verify-system",
                   "verify your own system: a plant, a controller and a spec from a problem file")
    p.add_argument("file", type=Path, help="the problem file (YAML; see verifier.system.problem_file)")
    p.add_argument("--grid", type=grid_option, default=None,
                   help="nodes per axis, or 'auto' (the file's grid key, else auto: 201 in 2-D, 71 in 3-D, "
                        "31 in 4-D, coarsened to fit)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout; the result line on stderr")
    p.add_argument("--fail-on", choices=FAIL_ON, default="never",
                   help="exit 3 when the verdict is at or below this (unsafe < inconclusive < safe)")
    p.add_argument("--figure", type=Path, default=None, help="where to write the figure (PNG)")
    p.add_argument("--no-figure", action="store_true", help="skip the figure")
    p.add_argument("--max-seconds", type=float, default=600.0,
                   help="refuse a grid whose estimated time exceeds this")
    add_seed(p, help="seed of the counterexample search")
    p.set_defaults(func=cmd_verify_system)


def _zip_loader(path: Path) -> Any:
    from training.policy import load_policy

    return load_policy(path)


def format_report(report: Any, problem: Any, figure: Path | None) -> str:
    """The report as lines of text (see the module docstring)."""
    plant = problem.plant
    rows = [
        ("problem", f"{report.name} ({plant.n} state(s), {plant.m} control(s), {plant.time} time, period "
                    f"{problem.period:g}, {problem.steps} steps, T = {problem.horizon:g})"),
        ("spec", report.spec),
        ("verdict", report.verdict.upper()),
        ("route", report.route),
        ("clearance", f"{report.clearance:.4g} (the grid value, min over X0)"),
        ("band", f"{report.band:.4g} (interpolation, flow and path errors, propagated)"),
        ("margin", f"{report.margin:.4g} (clearance - band, > 0 proves safe)"),
        ("safe part of X0", f"{100 * report.safe_fraction:.1f} %"),
        ("grid", f"{' x '.join(map(str, report.grid))} ({report.substeps} RK4 sub-steps per period; "
                 f"estimate {report.estimate['bytes'] / 2**20:.0f} MiB, {report.estimate['seconds']:.1f} s)"),
    ]
    if plant.disturbed:
        box = [round(r, 6) for r in report.disturbance_box]
        rows.append(("disturbance", f"box on the period map +-{box}"))
    cex = report.counterexample
    if cex is None:
        rows.append(("counterexample", "none"))
    else:
        rows.append(("counterexample", f"x0 = {[round(float(v), 6) for v in cex['x0']]}: {cex['what']} at "
                                       f"t = {cex['t']:.4g}, x = {[round(float(v), 6) for v in cex['x']]} "
                                       f"(first at t = {cex['t_enter']:.4g}; robustness {cex['rho']:.4g}, "
                                       "replayed by solve_ivp, rtol 1e-9)"))
        traj = report.trajectory
        times = traj["times"]
        for k in range(problem.steps + 1):
            j = min(range(len(times)), key=lambda i: abs(times[i] - k * problem.period))
            rows.append(("  replay" if k == 0 else "", f"t = {times[j]:.4g}: "
                         f"{[round(float(v), 5) for v in traj['states'][j]]}"))
    for i, r in enumerate(report.reasons):
        rows.append(("reasons" if i == 0 else "", r))
    t = report.timings
    rows.append(("time", f"{report.time_s:.2f} s (grid solve {t.get('grid_solve_s', 0):.2f} s, "
                         f"counterexample search {t.get('falsify_s', 0):.2f} s)"))
    if figure is not None:
        rows.append(("figure", str(figure)))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def cmd_verify_system(args: argparse.Namespace) -> int:
    from verifier.system.problem_file import read_problem
    from verifier.system.verify_system import SystemOptions, verify_system

    problem, extras = read_problem(args.file, zip_loader=_zip_loader)
    grid = args.grid if args.grid is not None else (extras.get("grid") or "auto")
    options = SystemOptions(grid=grid, seed=args.seed, max_seconds=args.max_seconds)
    report = verify_system(problem, options)
    figure = None
    if not args.no_figure:
        from verifier.system.figure import plot_report

        figure = plot_report(report, problem, args.figure or Path(f"{report.name}.verify.png"))
    if args.json:
        out = report.to_dict()
        out["figure"] = str(figure) if figure else None
        print(json.dumps(out))
        print(report.result_line, file=sys.stderr)
    else:
        print(format_report(report, problem, figure))
        print(report.result_line)
    if args.fail_on != "never" and ORDER.index(report.verdict) <= ORDER.index(args.fail_on):
        return EXIT_VERDICT
    return 0
