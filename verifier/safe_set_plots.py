"""Figures of the maximal safe set: V* and S* = {V* > 0} with the obstacles, and a policy's S_safe inside S*.

2-D: filled contours of V*, the zero level (the boundary of S*) and S* ∩ S0; with a ``SafetyReport`` of a
controller on the same grid, its S_safe drawn inside S* ∩ S0 (gold: S0 is light blue). Legends stand
below the axes, outside the arena. 3-D: the zero isosurface of V* (marching
cubes, as ``verifier.plots`` draws the tubes) from several viewpoints. Headless (``matplotlib.figure``
without pyplot), written atomically through ``verifier.plots.save_figure``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from safe_nav_envs.geometry import NavGeometry
from safe_nav_envs.rendering import draw_geometry, draw_geometry_3d
from verifier.maximal_safe_set import SafeSetReport, coverage
from verifier.plots import LEGEND_BELOW, S_SAFE_COLOR, VIEWS, save_figure, zoom_on_initial_set

S_STAR_COLOR = "tab:green"


def plot_value(ax: Any, report: SafeSetReport, geometry: NavGeometry) -> None:
    """2-D: V* as filled contours, its zero level (the boundary of S*) and the obstacles on top."""
    axes = report.grid.axes
    v = report.v_star
    top = float(np.abs(v).max()) or 1.0
    mesh = ax.contourf(axes[0], axes[1], v.T, levels=np.linspace(-top, top, 21), cmap="RdBu", alpha=0.8)
    ax.figure.colorbar(mesh, ax=ax, shrink=0.8, label="V*")
    if v.min() <= 0 <= v.max():
        ax.contour(axes[0], axes[1], v.T, levels=[0.0], colors=["k"], linewidths=1.2)
    draw_geometry(ax, geometry, labels=False)
    ax.set_title(f"V* (K = {len(report.actions)} actions, T = {report.horizon:g} s); S* = {{V* > 0}}",
                 fontsize=9)


def plot_safe_sets(ax: Any, report: SafeSetReport, geometry: NavGeometry, safety_report: Any = None,
                   title: str | None = None) -> None:
    """2-D: S* (shaded), S* ∩ S0, and a controller's S_safe (from ``safety_report``) inside it."""
    draw_geometry(ax, geometry, labels=False)
    axes = report.grid.axes
    handles = [Line2D([], [], color="tab:blue", linewidth=6, alpha=0.3, label="S0")]
    s_star = report.safe_mask()
    if s_star.any():
        ax.contourf(axes[0], axes[1], s_star.T.astype(float), levels=[0.5, 1.5], colors=[S_STAR_COLOR],
                    alpha=0.15)
        ax.contour(axes[0], axes[1], report.v_star.T, levels=[0.0], colors=[S_STAR_COLOR], linewidths=1.2)
    handles.append(Line2D([], [], color=S_STAR_COLOR, linewidth=6, alpha=0.3, label="S* (maximal safe set)"))
    label = f"S* ∩ S0: {100 * report.s0_fraction:.1f} % of S0"
    if safety_report is not None:
        safe = np.asarray(safety_report.safe_mask(), dtype=bool)
        if safe.any():
            ax.contourf(axes[0], axes[1], safe.T.astype(float), levels=[0.5, 1.5], colors=[S_SAFE_COLOR],
                        alpha=0.6)
        handles.append(Line2D([], [], color=S_SAFE_COLOR, linewidth=6, alpha=0.6,
                              label="S_safe(pi) = S0 ∩ {V_C > 0}"))
        label += f"; coverage of S_safe(pi) = {coverage(safety_report, report, check_bound=False):.3f}"
    ax.legend(handles=handles, **LEGEND_BELOW)
    ax.set_title(title or label, fontsize=9)


def figure_3d(report: SafeSetReport, geometry: NavGeometry, views=VIEWS) -> Figure:
    """3-D: the zero isosurface of V* (the boundary of S*) with the obstacles, from ``views``."""
    from skimage.measure import marching_cubes

    fig = Figure(figsize=(4.2 * len(views), 4.2))
    v = report.v_star
    mesh = None
    if v.min() <= 0 <= v.max():
        grid = report.grid
        verts, faces, _, _ = marching_cubes(v, level=0.0, spacing=tuple(grid.spacing))
        mesh = (verts + np.array([a[0] for a in grid.axes]), faces)
    for j, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), j + 1, projection="3d")
        draw_geometry_3d(ax, geometry, labels=False)
        if mesh is not None:
            verts, faces = mesh
            ax.plot_trisurf(verts[:, 0], verts[:, 1], faces, verts[:, 2], color=S_STAR_COLOR, alpha=0.35,
                            linewidth=0)
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(f"boundary of S* (elev {elev:.0f}, azim {azim:.0f})", fontsize=8)
        if j == len(views) - 1 and mesh is not None:
            ax.legend(handles=[Line2D([], [], color=S_STAR_COLOR, linewidth=6, alpha=0.35,
                                      label="boundary of S* = {V* = 0}")],
                      loc="center left", bbox_to_anchor=(1.12, 0.5), fontsize=7, frameon=False)
    return fig


def write_safe_set_figures(report: SafeSetReport, geometry: NavGeometry, out_dir: str | os.PathLike,
                           safety_report: Any = None) -> list[Path]:
    """All figures of a safe set as PNGs in ``out_dir`` (``value.png``, ``safe_sets.png`` and
    ``safe_sets_s0.png`` in 2-D, ``s_star_3d.png`` in 3-D); returns their paths."""
    out = Path(out_dir)
    planar = geometry.workspace()
    if report.grid.ndim == 2 and planar.dim == 2:
        fig = Figure(figsize=(11, 5.4))
        left, right = fig.subplots(1, 2, gridspec_kw={"wspace": 0.35})
        plot_value(left, report, planar)
        plot_safe_sets(right, report, planar, safety_report)
        paths = [save_figure(fig, out / "value.png")]
        fig = Figure(figsize=(5, 5.8))
        ax = fig.subplots()
        plot_safe_sets(ax, report, planar, safety_report)
        zoom_on_initial_set(ax, planar)
        return paths + [save_figure(fig, out / "safe_sets_s0.png")]
    if report.grid.ndim == 3 and planar.dim == 3:
        return [save_figure(figure_3d(report, planar), out / "s_star_3d.png")]
    return []  # a grid over a heading (SafeDubinsNav-v0): no planar picture of S* is drawn
