"""Figures like the paper's: the FRT over the learnt and the true dynamics, the BRTs with S_safe and the
ground-truth starts (green safe, red unsafe), and 3-D isosurfaces of the tubes from several viewpoints.

Every function draws on an ``Axes`` it is given (so figures can be tiled, as in the 3x3 panels of
``safe-nav reproduce``) or, through :func:`save_figure`, writes one PNG. The scene underneath comes from
``safe_nav_envs.rendering``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from safe_nav_core.io import atomic_write
from safe_nav_envs.geometry import NavGeometry
from safe_nav_envs.rendering import draw_geometry, draw_geometry_3d
from verifier.verification import SafetyReport

FRT_COLORS = {"frt_learnt": "tab:blue", "frt_true": "tab:orange"}
BRT_COLORS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive")
VIEWS = ((25.0, -60.0), (20.0, 30.0), (85.0, -90.0))  # (elevation, azimuth) in degrees


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Write ``fig`` as PNG atomically (a temporary file, then a rename)."""
    return atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight"), suffix=".png")


def _zero_contour(ax: Any, report: SafetyReport, name: str, color: str, **kwargs: Any) -> None:
    axes = report.grid.axes
    values = report.values[name]
    if values.min() > 0:  # empty tube: nothing to draw
        return
    ax.contour(axes[0], axes[1], values.T, levels=[0.0], colors=[color], **kwargs)


def plot_environment(ax: Any, geometry: NavGeometry) -> None:
    """The task alone (the paper's Fig. 2/3, left)."""
    if geometry.dim == 2:
        draw_geometry(ax, geometry)
        ax.legend(loc="upper left", fontsize=7)
    else:
        draw_geometry_3d(ax, geometry)
    ax.set_title(geometry.name)


def plot_frt(ax: Any, report: SafetyReport, geometry: NavGeometry, title: str | None = None) -> None:
    """2-D: the FRT from S0 over the augmented learnt model and over the true dynamics (Fig. 2/4)."""
    draw_geometry(ax, geometry, labels=False)
    handles = []
    for name, label in (("frt_learnt", "FRT, augmented learnt model"), ("frt_true", "FRT, true dynamics")):
        if name in report.values:
            style = "-" if name == "frt_learnt" else "--"
            _zero_contour(ax, report, name, FRT_COLORS[name], linestyles=style, linewidths=1.5)
            handles.append(Line2D([], [], color=FRT_COLORS[name], linestyle=style, label=label))
    ax.legend(handles=handles, loc="upper left", fontsize=7)
    verdict = report.verdict + (f" (hits {report.hit_obstacles})" if report.hit_obstacles else "")
    ax.set_title(title or f"FRT: {verdict}", fontsize=9)


def plot_bound_field(ax: Any, report: SafetyReport, geometry: NavGeometry, d_norm: np.ndarray,
                     title: str | None = None, vmax: float | None = None) -> Any:
    """2-D: the per-step error bound |d(s, pi(s))|_2 along the closed loop as a heat map over the grid
    of ``report`` (``d_norm``: one value per node), with the report's FRT over the augmented learnt model
    and the obstacles drawn over it. Returns the image (for a colour bar)."""
    axes = report.grid.axes
    image = ax.pcolormesh(axes[0], axes[1], np.asarray(d_norm).T, shading="auto", cmap="viridis",
                          vmin=0.0, vmax=vmax)
    draw_geometry(ax, geometry, labels=False)
    _zero_contour(ax, report, "frt_learnt", "white", linewidths=1.5)
    ax.set_title(title or f"|d(s, pi(s))|, FRT {report.verdict}", fontsize=9)
    ax.set_aspect("equal")
    return image


def plot_brt(
    ax: Any,
    report: SafetyReport,
    geometry: NavGeometry,
    starts: np.ndarray | None = None,
    unsafe: np.ndarray | None = None,
    title: str | None = None,
) -> None:
    """2-D: the BRT of each obstacle, S_safe shaded inside S0, and ground-truth starts (Fig. 2/5)."""
    draw_geometry(ax, geometry, labels=False)
    grid = report.grid
    handles = []
    for i in range(len(geometry.obstacles)):
        name = f"brt_obstacle{i + 1}"
        color = BRT_COLORS[i % len(BRT_COLORS)]
        _zero_contour(ax, report, name, color, linewidths=1.3)
        handles.append(Line2D([], [], color=color, label=f"BRT of obstacle {i + 1}"))
    safe = report.safe_mask()  # the one S_safe: S0 outside the eroded union BRT
    if safe.any():
        ax.contourf(grid.axes[0], grid.axes[1], safe.T.astype(float), levels=[0.5, 1.5], colors=["tab:cyan"],
                    alpha=0.35)
    handles.append(Line2D([], [], color="tab:cyan", linewidth=6, alpha=0.35, label="S_safe"))
    if starts is not None and unsafe is not None:
        unsafe = np.asarray(unsafe, dtype=bool)
        ax.scatter(*starts[~unsafe].T, s=2, color="tab:green", label="G.T. safe")
        ax.scatter(*starts[unsafe].T, s=2, color="tab:red", label="G.T. unsafe")
        handles += [Line2D([], [], marker="o", linestyle="", color=c, label=lab)
                    for c, lab in (("tab:green", "G.T. safe"), ("tab:red", "G.T. unsafe"))]
    ax.legend(handles=handles, loc="upper left", fontsize=7)
    ax.set_title(title or f"BRT: safe fraction of S0 = {report.safe_fraction:.3f}", fontsize=9)


def zoom_on_initial_set(ax: Any, geometry: NavGeometry, pad: float = 0.3) -> None:
    """Limit a 2-D axes to S0 and a little around it (to see S_safe and the ground truth)."""
    s0 = geometry.initial_set
    lo = np.asarray(getattr(s0, "lo", np.asarray(s0.center) - getattr(s0, "radius", 0.0)))
    hi = np.asarray(getattr(s0, "hi", np.asarray(s0.center) + getattr(s0, "radius", 0.0)))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)


def plot_isosurface(ax: Any, report: SafetyReport, name: str, color: str, alpha: float = 0.35) -> bool:
    """3-D: the zero isosurface of ``report.values[name]`` by marching cubes; False when the set is empty."""
    from skimage.measure import marching_cubes

    values = report.values[name]
    if values.min() > 0 or values.max() < 0:
        return False
    grid = report.grid
    verts, faces, _, _ = marching_cubes(values, level=0.0, spacing=tuple(grid.spacing))
    verts = verts + np.array([a[0] for a in grid.axes])
    ax.plot_trisurf(verts[:, 0], verts[:, 1], faces, verts[:, 2], color=color, alpha=alpha, linewidth=0)
    return True


def figure_3d(
    report: SafetyReport,
    geometry: NavGeometry,
    names: Sequence[str],
    views: Sequence[tuple[float, float]] = VIEWS,
    starts: np.ndarray | None = None,
    unsafe: np.ndarray | None = None,
    title: str = "",
) -> Figure:
    """A row of 3-D views of the tubes ``names`` (Fig. 3/6), with ground-truth starts if given."""
    fig = Figure(figsize=(4.2 * len(views), 4.2))
    colors = {**FRT_COLORS, "brt_union": "tab:purple"}
    for j, (elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), j + 1, projection="3d")
        draw_geometry_3d(ax, geometry, labels=False)
        for name in names:
            plot_isosurface(ax, report, name, colors.get(name, "tab:purple"))
        if starts is not None and unsafe is not None:
            u = np.asarray(unsafe, dtype=bool)
            ax.scatter(*starts[~u].T, s=1, color="tab:green")
            ax.scatter(*starts[u].T, s=1, color="tab:red")
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(f"{title} (elev {elev:.0f}, azim {azim:.0f})", fontsize=8)
    return fig


HEADING_SLICES = (-np.pi / 4, 0.0, np.pi / 4, np.pi / 2)


def plot_heading_slice(ax: Any, report: SafetyReport, geometry: NavGeometry, heading: float) -> None:
    """A state with a periodic heading (x, y, theta): the (x, y) slice of the FRTs, the union BRT and S_safe
    at ``heading``, by interpolation of the value functions on the grid."""
    grid = report.grid
    plane = geometry.workspace()
    draw_geometry(ax, plane, labels=False)
    xs, ys = grid.axes[0], grid.axes[1]
    pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    pts = np.concatenate([pts, np.full((len(pts), 1), heading)], axis=1)
    handles = []
    styles = {"frt_learnt": ("FRT, augmented learnt model", FRT_COLORS["frt_learnt"], "-"),
              "frt_true": ("FRT, true dynamics", FRT_COLORS["frt_true"], "--"),
              "brt_union": ("BRT of C", "tab:purple", "-")}
    for name, (label, color, style) in styles.items():
        if name not in report.values:
            continue
        v = grid.interpolate(report.values[name], pts).reshape(len(xs), len(ys))
        if v.min() <= 0:
            ax.contour(xs, ys, v.T, levels=[0.0], colors=[color], linestyles=style, linewidths=1.3)
        handles.append(Line2D([], [], color=color, linestyle=style, label=label))
    safe = report.is_safe_start(pts, geometry=geometry).reshape(len(xs), len(ys))
    if safe.any():
        ax.contourf(xs, ys, safe.T.astype(float), levels=[0.5, 1.5], colors=["tab:cyan"], alpha=0.4)
    handles.append(Line2D([], [], color="tab:cyan", linewidth=6, alpha=0.4, label="S_safe"))
    ax.legend(handles=handles, loc="upper left", fontsize=6)
    ax.set_title(f"heading {np.degrees(heading):.0f} deg", fontsize=9)


def figure_heading_slices(report: SafetyReport, geometry: NavGeometry,
                          headings: Sequence[float] = HEADING_SLICES) -> Figure:
    """One (x, y) panel per heading (see :func:`plot_heading_slice`)."""
    fig = Figure(figsize=(4.6 * len(headings), 4.4))
    for ax, heading in zip(fig.subplots(1, len(headings)), headings, strict=True):
        plot_heading_slice(ax, report, geometry, heading)
    return fig


def figure_state_isosurface(report: SafetyReport, names: Sequence[str], title: str = "") -> Figure:
    """The tubes as isosurfaces in the state space itself (x, y, theta), from two viewpoints."""
    fig = Figure(figsize=(8.4, 4.2))
    colors = {**FRT_COLORS, "brt_union": "tab:purple"}
    grid = report.grid
    for j, (elev, azim) in enumerate(VIEWS[:2]):
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        for name in names:
            plot_isosurface(ax, report, name, colors.get(name, "tab:purple"))
        ax.set_xlim(grid.lo[0], grid.hi[0])
        ax.set_ylim(grid.lo[1], grid.hi[1])
        ax.set_zlim(grid.lo[2], grid.hi[2])
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("theta")
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(f"{title} (elev {elev:.0f}, azim {azim:.0f})", fontsize=8)
    return fig


def write_report_figures(
    report: SafetyReport,
    geometry: NavGeometry,
    out_dir: str | os.PathLike,
    starts: np.ndarray | None = None,
    unsafe: np.ndarray | None = None,
) -> list[Path]:
    """All figures of one verification as PNGs in ``out_dir``; returns their paths."""
    out = Path(out_dir)
    paths = []
    if geometry.periodic_dims:  # a heading: slices at a few headings, and isosurfaces in (x, y, theta)
        paths.append(save_figure(figure_heading_slices(report, geometry), out / "verification.png"))
        paths.append(save_figure(figure_state_isosurface(report, ["frt_learnt"], "FRT"), out / "frt_3d.png"))
        paths.append(save_figure(figure_state_isosurface(report, ["brt_union"], "BRT"), out / "brt_3d.png"))
    elif geometry.dim == 2:
        fig = Figure(figsize=(15, 4.6))
        axes = fig.subplots(1, 3)
        plot_environment(axes[0], geometry)
        plot_frt(axes[1], report, geometry)
        plot_brt(axes[2], report, geometry, starts, unsafe)
        paths.append(save_figure(fig, out / "verification.png"))
        fig = Figure(figsize=(5, 5))
        ax = fig.subplots()
        plot_brt(ax, report, geometry, starts, unsafe)
        zoom_on_initial_set(ax, geometry)
        paths.append(save_figure(fig, out / "s_safe.png"))
    else:
        fig = Figure(figsize=(5, 5))
        plot_environment(fig.add_subplot(projection="3d"), geometry)
        paths.append(save_figure(fig, out / "environment.png"))
        frt_fig = figure_3d(report, geometry, ["frt_learnt"], title="FRT")
        paths.append(save_figure(frt_fig, out / "frt_3d.png"))
        paths.append(save_figure(figure_3d(report, geometry, ["brt_union"], starts=starts, unsafe=unsafe,
                                           title="BRT"), out / "brt_3d.png"))
    return paths
