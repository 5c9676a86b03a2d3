"""The reproduce figures, drawn from the reports the stages wrote (never recomputed here).

Which figures an env gets follows from its geometry, not from its id: a planar arena gets the grid of
FRTs and BRTs over models x controllers, the bound field d(s, pi(s)) of each local-bound variant beside its
FRT, and the maximal safe set S*; a 3-D arena the isosurfaces from three viewpoints per controller and S*;
an arena with a heading (a periodic state dimension) the (x, y) slices at a few headings and the
isosurfaces in (x, y, theta). ``figure_names(plan)`` lists what the writer of ``figure_writer(plan)``
writes.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav.reproduction.naming import (
    controller_bound,
    controller_bound_file,
    controller_folder,
    controller_label,
    controller_policy,
    model_folder,
)
from safe_nav.reproduction.plan import EnvPlan, Variant

FigureWriter = Callable[[EnvPlan, Path, Path], list[str]]


def _geometry(plan: EnvPlan) -> Any:
    env = plan.make_env()
    try:
        return env.unwrapped.geometry
    finally:
        env.close()


def _load_gt(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    with np.load(folder / "ground_truth.npz") as z:
        return z["starts"], z["unsafe"]


def _suffixes(plan: EnvPlan) -> list[tuple[int, str, str]]:
    """``(samples, controller, file suffix)`` per controller; no suffix when there is only one."""
    single = len(plan.samples) * len(plan.controllers) == 1
    return [(n, c, "" if single else f"_model{n}_{c}") for n in plan.samples for c in plan.controllers]


def _local_variants(plan: EnvPlan) -> list[Variant]:
    return [v for v in plan.variants if v.kind.startswith("local")]


def _safe_set_figures(plan: EnvPlan, env_dir: Path, out_dir: Path, geometry: Any) -> list[str]:
    """S* of the largest model, with its last controller's S_safe inside (``verifier.safe_set_plots``)."""
    if plan.safe_set_grid is None or not plan.samples:
        return []
    from verifier.maximal_safe_set import SafeSetReport
    from verifier.report import SafetyReport
    from verifier.safe_set_plots import write_safe_set_figures

    n = max(plan.samples)
    star = SafeSetReport.load(model_folder(env_dir, n) / "safe_set" / "safe_set.json")
    last = controller_folder(env_dir.parent, plan, n, plan.controllers[-1])
    safety = SafetyReport.load(last / "report.json")
    same_grid = list(safety.grid_shape) == list(star.grid_shape)
    paths = write_safe_set_figures(star, geometry, out_dir / f"safe_set_model{n}",
                                   safety if same_grid else None)
    return [str(Path(p).relative_to(out_dir)) for p in paths]


def _safe_set_names(plan: EnvPlan, dim: int) -> list[str]:
    if plan.safe_set_grid is None or not plan.samples:
        return []
    folder = f"safe_set_model{max(plan.samples)}"
    names = ("value.png", "safe_sets_s0.png") if dim == 2 else ("s_star_3d.png",)
    return [f"{folder}/{name}" for name in names]


def bound_field(plan: EnvPlan, model_dir: Path, controller: str, variant: Variant, grid: Any) -> np.ndarray:
    """|d(s, a)|_2 at each node of ``grid`` with a = the env-processed action of the controller: the
    state-dependent bound the verifier used, evaluated as ``verify`` does."""
    from safe_nav.runs import load_run

    with load_run(model_dir, env_id=plan.env_id) as run:
        policy = controller_policy(run, controller)
        file = controller_bound_file(model_dir, controller, variant)
        bound = controller_bound(run, controller, variant.kind, file, policy)
        points = grid.points.reshape(-1, grid.ndim)
        actions = run.env.unwrapped.process_actions(policy(points))
        d = np.asarray(bound.at(points, actions), dtype=np.float64)
    return np.linalg.norm(d, axis=1).reshape(grid.shape)


def write_land_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """environment.png, frt_grid.png (models x controllers), brt_grid.png (zoom on S0 with the G.T.
    starts), bound_field.png (d(s, pi(s)) of each local variant beside its FRT, largest model) and S*."""
    from matplotlib.figure import Figure

    from verifier.plots import (
        plot_bound_field,
        plot_brt,
        plot_environment,
        plot_frt,
        save_figure,
        zoom_on_initial_set,
    )
    from verifier.report import SafetyReport

    geometry = _geometry(plan)
    written = []
    fig = Figure(figsize=(5.5, 5))
    plot_environment(fig.subplots(), geometry)
    save_figure(fig, out_dir / "environment.png")
    written.append("environment.png")
    rows, cols = len(plan.samples), len(plan.controllers)
    reports = {(n, c): SafetyReport.load(controller_folder(env_dir.parent, plan, n, c) / "report.json")
               for n in plan.samples for c in plan.controllers}
    for kind in ("frt", "brt"):
        fig = Figure(figsize=(4.4 * cols, 4.2 * rows))
        axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False))
        for i, n in enumerate(plan.samples):
            for j, c in enumerate(plan.controllers):
                report, ax = reports[(n, c)], axes[i, j]
                tag = f"{n} samples, {controller_label(c)}"
                if kind == "frt":
                    true = (report.frt_true or {}).get("verdict", "n/a")
                    plot_frt(ax, report, geometry,
                             title=f"{tag}: learnt {report.verdict}{report.hit_obstacles or ''}, true {true}")
                else:
                    starts, unsafe = _load_gt(controller_folder(env_dir.parent, plan, n, c))
                    gt = report.ground_truth or {}
                    plot_brt(ax, report, geometry, starts, unsafe,
                             title=f"{tag}: S_safe {report.safe_fraction:.2f}, "
                             f"G.T. {gt.get('true_safe_fraction', float('nan')):.2f}")
                    zoom_on_initial_set(ax, geometry, pad=0.25)
                    ax.set_aspect("equal")
                if (i, j) != (0, 0) and ax.get_legend() is not None:
                    ax.get_legend().remove()  # one legend per figure, on the first panel
        name = f"{kind}_grid.png"
        save_figure(fig, out_dir / name)
        written.append(name)
    local = _local_variants(plan)
    if local and plan.samples:
        n = max(plan.samples)
        fields = {}
        for v in local:
            for c in plan.controllers:
                report = SafetyReport.load(controller_folder(env_dir.parent, plan, n, c, v) / "report.json")
                fields[(v, c)] = (report, bound_field(plan, model_folder(env_dir, n), c, v, report.grid))
        vmax = max(float(f.max()) for _, f in fields.values())
        fig = Figure(figsize=(4.4 * cols, 4.0 * len(local)))
        axes = np.atleast_2d(fig.subplots(len(local), cols, squeeze=False))
        image = None
        for i, v in enumerate(local):
            for j, c in enumerate(plan.controllers):
                report, field = fields[(v, c)]
                source = "closed loop" if v.calibration == "closed_loop" else "validation"
                image = plot_bound_field(axes[i, j], report, geometry, field, vmax=vmax,
                                         title=f"{controller_label(c)}, {v.kind} ({source}): "
                                               f"{report.verdict}")
        fig.colorbar(image, ax=axes, shrink=0.8, label="|d(s, pi(s))| per step (m)")
        save_figure(fig, out_dir / "bound_field.png")
        written.append("bound_field.png")
    return written + _safe_set_figures(plan, env_dir, out_dir, geometry)


def write_aerial_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """environment.png, then per controller frt_3d / brt_3d from three viewpoints, and S*."""
    from matplotlib.figure import Figure

    from verifier.plots import figure_3d, plot_environment, save_figure
    from verifier.report import SafetyReport

    geometry = _geometry(plan)
    fig = Figure(figsize=(5.5, 5))
    plot_environment(fig.add_subplot(projection="3d"), geometry)
    save_figure(fig, out_dir / "environment.png")
    written = ["environment.png"]
    for n, c, suffix in _suffixes(plan):
        folder = controller_folder(env_dir.parent, plan, n, c)
        report = SafetyReport.load(folder / "report.json")
        starts, unsafe = _load_gt(folder)
        names = ["frt_learnt"] + (["frt_true"] if "frt_true" in report.values else [])
        fig = figure_3d(report, geometry, names, title=f"{controller_label(c)}: FRT ({report.verdict})")
        save_figure(fig, out_dir / f"frt_3d{suffix}.png")
        fig = figure_3d(report, geometry, ["brt_union"], starts=starts, unsafe=unsafe,
                        title=f"{controller_label(c)}: BRT (S_safe {report.safe_fraction:.2f})")
        save_figure(fig, out_dir / f"brt_3d{suffix}.png")
        written += [f"frt_3d{suffix}.png", f"brt_3d{suffix}.png"]
    return written + _safe_set_figures(plan, env_dir, out_dir, geometry)


def write_dubins_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """Per controller: (x, y) slices of the tubes and S_safe at a few headings, and the isosurfaces of
    the FRT and the BRT in (x, y, theta)."""
    from verifier.plots import figure_heading_slices, figure_state_isosurface, save_figure
    from verifier.report import SafetyReport

    geometry = _geometry(plan)
    written = []
    for n, c, suffix in _suffixes(plan):
        report = SafetyReport.load(controller_folder(env_dir.parent, plan, n, c) / "report.json")
        save_figure(figure_heading_slices(report, geometry), out_dir / f"slices{suffix}.png")
        save_figure(figure_state_isosurface(report, ["frt_learnt"], f"FRT ({report.verdict})"),
                    out_dir / f"frt_3d{suffix}.png")
        brt_title = f"BRT (S_safe {report.safe_fraction:.2f})"
        save_figure(figure_state_isosurface(report, ["brt_union"], brt_title),
                    out_dir / f"brt_3d{suffix}.png")
        written += [f"slices{suffix}.png", f"frt_3d{suffix}.png", f"brt_3d{suffix}.png"]
    return written


def _kind(plan: EnvPlan) -> str:
    geometry = _geometry(plan)
    if geometry.periodic_dims:
        return "heading"
    return "3d" if geometry.dim == 3 else "planar"


def figure_writer(plan: EnvPlan) -> FigureWriter:
    """The figure writer for the plan's env (see the module docstring)."""
    return {"heading": write_dubins_figures, "3d": write_aerial_figures}.get(_kind(plan), write_land_figures)


def figure_names(plan: EnvPlan) -> list[str]:
    """The files the writer of :func:`figure_writer` produces, in ``<env>/figures/``."""
    kind = _kind(plan)
    suffixes = [s for _, _, s in _suffixes(plan)]
    if kind == "heading":
        return [f"{name}{s}.png" for s in suffixes for name in ("slices", "frt_3d", "brt_3d")]
    if kind == "3d" or not plan.samples:
        return (["environment.png"] + [f"{name}{s}.png" for s in suffixes for name in ("frt_3d", "brt_3d")]
                + _safe_set_names(plan, 3))
    names = ["environment.png", "frt_grid.png", "brt_grid.png"]
    return names + (["bound_field.png"] if _local_variants(plan) else []) + _safe_set_names(plan, 2)


def figures_code(writer: FigureWriter) -> str:
    """Hash of the figure code (this module and ``verifier.plots``, ``verifier.safe_set_plots``): new
    plotting code redoes the figures."""
    from verifier import plots, safe_set_plots

    text = "".join(Path(m.__file__).read_text(encoding="utf-8") for m in (plots, safe_set_plots))
    text += Path(__file__).read_text(encoding="utf-8") + writer.__name__
    return hashlib.sha256(text.encode()).hexdigest()[:16]
