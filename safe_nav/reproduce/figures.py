"""The reproduce figures, drawn from the reports the stages wrote (never recomputed here).

Which figures an env gets follows from its geometry, not from its id: a planar arena gets the grid of
FRTs and BRTs over models x policies; a 3-D arena the isosurfaces from three viewpoints per controller; an
arena with a heading (a periodic state dimension) the (x, y) slices at a few headings and the
isosurfaces in (x, y, theta).
"""

from __future__ import annotations

import hashlib
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav.reproduce.plan import EnvPlan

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


def write_land_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """environment.png, frt_grid.png (models x policies), brt_grid.png (zoom on S0 with the G.T. starts)."""
    from matplotlib.figure import Figure

    from verifier.plots import plot_brt, plot_environment, plot_frt, save_figure, zoom_on_initial_set
    from verifier.verify import SafetyReport

    geometry = _geometry(plan)
    written = []
    fig = Figure(figsize=(5.5, 5))
    plot_environment(fig.subplots(), geometry)
    save_figure(fig, out_dir / "environment.png")
    written.append("environment.png")
    rows, cols = len(plan.samples), len(plan.episodes)
    reports = {
        (n, k): SafetyReport.load(env_dir / f"model_{n}" / f"verify_ep{k}{plan.tag}" / "report.json")
        for n in plan.samples
        for k in plan.episodes
    }
    for kind in ("frt", "brt"):
        fig = Figure(figsize=(4.4 * cols, 4.2 * rows))
        axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False))
        for i, n in enumerate(plan.samples):
            for j, k in enumerate(plan.episodes):
                report, ax = reports[(n, k)], axes[i, j]
                tag = f"{n} samples, ep {k}"
                if kind == "frt":
                    true = (report.frt_true or {}).get("verdict", "n/a")
                    plot_frt(
                        ax,
                        report,
                        geometry,
                        title=f"{tag}: learnt {report.verdict}{report.hit_obstacles or ''}, true {true}",
                    )
                else:
                    starts, unsafe = _load_gt(env_dir / f"model_{n}" / f"verify_ep{k}{plan.tag}")
                    gt = report.ground_truth or {}
                    plot_brt(
                        ax,
                        report,
                        geometry,
                        starts,
                        unsafe,
                        title=f"{tag}: S_safe {report.safe_fraction:.2f}, "
                        f"G.T. {gt.get('true_safe_fraction', float('nan')):.2f}",
                    )
                    zoom_on_initial_set(ax, geometry, pad=0.25)
                    ax.set_aspect("equal")
                if (i, j) != (0, 0) and ax.get_legend() is not None:
                    ax.get_legend().remove()  # one legend per figure, on the first panel
        name = f"{kind}_grid.png"
        save_figure(fig, out_dir / name)
        written.append(name)
    return written


def write_aerial_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """environment.png, then per controller frt_3d / brt_3d from three viewpoints."""
    from matplotlib.figure import Figure

    from verifier.plots import figure_3d, plot_environment, save_figure
    from verifier.verify import SafetyReport

    geometry = _geometry(plan)
    fig = Figure(figsize=(5.5, 5))
    plot_environment(fig.add_subplot(projection="3d"), geometry)
    save_figure(fig, out_dir / "environment.png")
    written = ["environment.png"]
    for n in plan.samples:
        for k in plan.episodes:
            folder = env_dir / f"model_{n}" / f"verify_ep{k}{plan.tag}"
            report = SafetyReport.load(folder / "report.json")
            starts, unsafe = _load_gt(folder)
            suffix = "" if len(plan.samples) * len(plan.episodes) == 1 else f"_model{n}_ep{k}"
            names = ["frt_learnt"] + (["frt_true"] if "frt_true" in report.values else [])
            fig = figure_3d(report, geometry, names, title=f"FRT ({report.verdict})")
            save_figure(fig, out_dir / f"frt_3d{suffix}.png")
            fig = figure_3d(
                report,
                geometry,
                ["brt_union"],
                starts=starts,
                unsafe=unsafe,
                title=f"BRT (S_safe {report.safe_fraction:.2f})",
            )
            save_figure(fig, out_dir / f"brt_3d{suffix}.png")
            written += [f"frt_3d{suffix}.png", f"brt_3d{suffix}.png"]
    return written


def write_dubins_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """Per controller: (x, y) slices of the tubes and S_safe at a few headings, and the isosurfaces of
    the FRT and the BRT in (x, y, theta)."""
    from verifier.plots import figure_heading_slices, figure_state_isosurface, save_figure
    from verifier.verify import SafetyReport

    geometry = _geometry(plan)
    written = []
    for n in plan.samples:
        for k in plan.episodes:
            report = SafetyReport.load(env_dir / f"model_{n}" / f"verify_ep{k}{plan.tag}" / "report.json")
            suffix = "" if len(plan.samples) * len(plan.episodes) == 1 else f"_model{n}_ep{k}"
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
    single = len(plan.samples) * len(plan.episodes) == 1
    suffixes = ["" if single else f"_model{n}_ep{k}" for n in plan.samples for k in plan.episodes]
    kind = _kind(plan)
    if kind == "heading":
        return [f"{name}{s}.png" for s in suffixes for name in ("slices", "frt_3d", "brt_3d")]
    if kind == "3d" or not plan.samples:
        return ["environment.png"] + [f"{name}{s}.png" for s in suffixes for name in ("frt_3d", "brt_3d")]
    return ["environment.png", "frt_grid.png", "brt_grid.png"]


def figures_code(writer: FigureWriter) -> str:
    """Hash of the figure code (``writer`` and ``verifier.plots``): new plotting code redoes the figures."""
    from verifier import plots

    text = inspect.getsource(writer) + Path(plots.__file__).read_text(encoding="utf-8")
    return hashlib.sha256(text.encode()).hexdigest()[:16]
