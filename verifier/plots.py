"""Figures like the paper's: the FRT over the learnt and the true dynamics, the BRTs with S_safe and the
ground-truth starts (green safe, red unsafe), and 3-D isosurfaces of the tubes from several viewpoints.

What a verdict rests on is drawn: the counterexample's rollout in the augmented learnt model and the
policy's episode from its start in the true dynamics (``trajectories``, from
``verifier.ground_truth.counterexample_trajectories``); the BRT of each obstacle and, beside them, the
BRT of their union C, which defines S_safe = S0 ∩ {V_C > 0}; S0 and S_safe in distinct colours. Legends
stand outside the arena (below the axes in 2-D, beside the views in 3-D).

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
from verifier.report import SafetyReport
from verifier.s0_lattice import LATTICE_ARRAY, S0Lattice

FRT_COLORS = {"frt_learnt": "navy", "frt_true": "tab:orange"}
BRT_COLORS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive")
UNION_COLOR = "black"  # the BRT of C, the union of the obstacles: what S_safe is made from
S_SAFE_COLOR = "gold"  # S0 is light blue (safe_nav_envs.rendering); S_safe must not look like it
TRAJECTORY_STYLES = {  # the counterexample's evidence
    "model": ("counterexample, augmented learnt model", "magenta", "-"),
    "true": ("same start, true dynamics", "tab:cyan", ":"),
}
LEGEND_BELOW = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.13), "ncol": 1, "fontsize": 7,
                "frameon": False}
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


def _fill_inside(ax: Any, report: SafetyReport, name: str, color: str, alpha: float = 0.15) -> None:
    """Shade ``{values[name] <= 0}`` (a tube's inside), so that inside and outside can be told apart."""
    values = report.values[name]
    if values.min() > 0:
        return
    axes = report.grid.axes
    ax.contourf(axes[0], axes[1], values.T, levels=[float(values.min()) - 1.0, 0.0], colors=[color],
                alpha=alpha)


def _draw_exclusions(ax: Any, report: SafetyReport) -> list[Any]:
    """The boxes cut out of S_safe around colliding starts (``verifier.exclusions``), hatched; their legend
    handle (none when nothing was cut out)."""
    from matplotlib.patches import Patch, Rectangle

    boxes = report.s_safe_exclusions
    for box in boxes:
        c, h = np.asarray(box["center"])[:2], np.asarray(box["half_width"])[:2]
        ax.add_patch(Rectangle(tuple(c - h), *(2 * h), fill=False, hatch="xxx", edgecolor="crimson",
                               linewidth=0.6))
    if not boxes:
        return []
    return [Patch(fill=False, hatch="xxx", edgecolor="crimson",
                  label=f"cut out of S_safe: {len(boxes)} box(es) around colliding starts")]


def _trajectory_bound(report: SafetyReport) -> bool:
    """Whether the report's tubes are the nominal loop's against C grown by a trajectory bound's q."""
    return report.bound_kind == "trajectory"


def _legend_below(ax: Any, handles: list[Any] | None = None) -> None:
    """The legend under the axes, outside the arena (it never covers an obstacle or S0)."""
    if handles is None:
        ax.legend(**LEGEND_BELOW)
    else:
        ax.legend(handles=handles, **LEGEND_BELOW)


def draw_trajectories(ax: Any, trajectories: dict[str, np.ndarray] | None, dims: Sequence[int] = (0, 1)
                      ) -> list[Any]:
    """The counterexample's rollouts (see the module docstring) on a 2-D or 3-D axes: a line from a dot
    (the start) to a cross (the last state); returns legend handles."""
    handles: list[Any] = []
    for key, (label, color, style) in TRAJECTORY_STYLES.items():
        states = None if not trajectories else trajectories.get(key)
        if states is None or len(states) == 0:
            continue
        cols = [np.asarray(states)[:, d] for d in dims]
        ax.plot(*cols, color=color, linestyle=style, linewidth=1.6)
        ax.plot(*[c[:1] for c in cols], "o", color=color, markersize=4)
        ax.plot(*[c[-1:] for c in cols], "x", color=color, markersize=7, markeredgewidth=2)
        handles.append(Line2D([], [], color=color, linestyle=style, marker="x", label=label))
    return handles


def plot_environment(ax: Any, geometry: NavGeometry) -> None:
    """The task alone (the paper's Fig. 2/3, left)."""
    if geometry.dim == 2:
        draw_geometry(ax, geometry)
        _legend_below(ax)
    else:
        draw_geometry_3d(ax, geometry)
    ax.set_title(geometry.name)


def plot_frt(ax: Any, report: SafetyReport, geometry: NavGeometry, title: str | None = None,
             trajectories: dict[str, np.ndarray] | None = None) -> None:
    """2-D: the FRT from S0 over the augmented learnt model and over the true dynamics (Fig. 2/4), and
    the counterexample's rollouts when given."""
    draw_geometry(ax, geometry, labels=False)
    handles = []
    learnt = "FRT, learnt model (nominal, against C grown by q)" if _trajectory_bound(report) else \
        "FRT, augmented learnt model"
    for name, label in (("frt_learnt", learnt), ("frt_true", "FRT, true dynamics")):
        if name in report.values:
            style = "-" if name == "frt_learnt" else "--"
            _zero_contour(ax, report, name, FRT_COLORS[name], linestyles=style, linewidths=1.5)
            handles.append(Line2D([], [], color=FRT_COLORS[name], linestyle=style, label=label))
    handles += draw_trajectories(ax, trajectories)
    _legend_below(ax, handles)
    verdict = report.verdict + (f" (hits {report.hit_obstacles})" if report.hit_obstacles else "")
    ax.set_title(title or f"FRT from S0: {verdict}; FRT ∩ C " + ("≠ ∅" if report.hit_obstacles else "= ∅"),
                 fontsize=9)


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
    trajectories: dict[str, np.ndarray] | None = None,
    per_obstacle: bool = True,
) -> None:
    """2-D: the BRT of their union C (and, with ``per_obstacle``, of each obstacle), S_safe = S0 ∩
    {V_C > 0} shaded, ground-truth starts (Fig. 2/5), and the counterexample's rollouts when given."""
    draw_geometry(ax, geometry, labels=False)
    grid = report.grid
    handles = [Line2D([], [], color="tab:blue", linewidth=6, alpha=0.3, label="S0")]
    for i in range(len(geometry.obstacles) if per_obstacle else 0):
        name = f"brt_obstacle{i + 1}"
        if name not in report.values:
            continue
        color = BRT_COLORS[i % len(BRT_COLORS)]
        _zero_contour(ax, report, name, color, linewidths=1.1)
        handles.append(Line2D([], [], color=color, label=f"BRT of obstacle {i + 1}"))
    if "brt_union" in report.values:
        from matplotlib.patches import Patch

        _fill_inside(ax, report, "brt_union", UNION_COLOR)
        _zero_contour(ax, report, "brt_union", UNION_COLOR, linewidths=1.8, linestyles="--")
        of = "C grown by q" if _trajectory_bound(report) else "C (union)"
        handles.append(Patch(facecolor=UNION_COLOR, alpha=0.15, edgecolor=UNION_COLOR, linestyle="--",
                             label=f"BRT of {of} (shaded: its inside): defines S_safe"))
    if _trajectory_bound(report) and "l_unsafe" in report.values:
        _zero_contour(ax, report, "l_unsafe", "crimson", linewidths=0.9, linestyles=":")
        handles.append(Line2D([], [], color="crimson", linestyle=":", label="C grown by the trajectory "
                              f"bound's q = {report.bound.get('q', 0.0):.3g} m"))
    lattice = getattr(report, "s_safe_lattice", None)
    if lattice:  # S_safe near its boundary on the finer lattice of S0: drawn on that lattice's nodes
        axes = S0Lattice.from_spec(lattice, report.values[LATTICE_ARRAY]).grid.axes
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
        safe = report.is_safe_start(nodes, geometry=geometry).reshape(len(axes[0]), len(axes[1]))
    else:
        axes, safe = grid.axes, report.safe_mask()  # the one S_safe: S0 outside the eroded union BRT
    if safe.any():
        ax.contourf(axes[0], axes[1], safe.T.astype(float), levels=[0.5, 1.5], colors=[S_SAFE_COLOR],
                    alpha=0.6)
    handles.append(Line2D([], [], color=S_SAFE_COLOR, linewidth=6, alpha=0.6, label=_s_safe_label(report)))
    handles += _draw_exclusions(ax, report)
    handles += draw_trajectories(ax, trajectories)
    if starts is not None and unsafe is not None:
        unsafe = np.asarray(unsafe, dtype=bool)
        ax.scatter(*starts[~unsafe].T, s=2, color="tab:green", label="G.T. safe")
        ax.scatter(*starts[unsafe].T, s=2, color="tab:red", label="G.T. unsafe")
        handles += [Line2D([], [], marker="o", linestyle="", color=c, label=lab)
                    for c, lab in (("tab:green", "G.T. safe"), ("tab:red", "G.T. unsafe"))]
    _legend_below(ax, handles)
    of = "C grown by q" if _trajectory_bound(report) else "C"
    ax.set_title(title or f"BRT of {of}; S_safe = S0 ∩ {{V_C > 0}}: {report.safe_fraction:.3f} of S0",
                 fontsize=9)


def plot_obstacle_brts(ax: Any, report: SafetyReport, geometry: NavGeometry,
                       title: str | None = None) -> None:
    """2-D: the BRT of each obstacle alone, the panel beside the union's (:func:`plot_brt`)."""
    draw_geometry(ax, geometry, labels=False)
    handles = []
    for i, name in enumerate(n for n in brt_names(report) if n != "brt_union"):
        color = BRT_COLORS[i % len(BRT_COLORS)]
        _zero_contour(ax, report, name, color, linewidths=1.4)
        share = report.brt_unsafe_fraction.get(str(i + 1))
        handles.append(Line2D([], [], color=color, label=f"BRT of obstacle {i + 1}"
                              + ("" if share is None else f": {share:.3f} of S0")))
    _legend_below(ax, handles)
    ax.set_title(title or "BRT of each obstacle (their union is C's)", fontsize=9)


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
    names: Sequence[str] | Sequence[Sequence[str]],
    views: Sequence[tuple[float, float]] = VIEWS,
    starts: np.ndarray | None = None,
    unsafe: np.ndarray | None = None,
    title: str | Sequence[str] = "",
    trajectories: dict[str, np.ndarray] | None = None,
) -> Figure:
    """Rows of 3-D views of tubes (Fig. 3/6): ``names`` the tubes of one row, or a list of rows (e.g. the
    BRT of each obstacle, then beside it the union's), ``title`` one per row; ground-truth starts and the
    counterexample's rollouts if given; each row's legend to the right of its views, outside them."""
    rows = [list(names)] if not names or isinstance(names[0], str) else [list(r) for r in names]
    titles = [title] * len(rows) if isinstance(title, str) else list(title)
    fig = Figure(figsize=(4.2 * len(views), 4.2 * len(rows)))
    colors = _tube_colors()
    for i, (row, row_title) in enumerate(zip(rows, titles, strict=True)):
        handles: list[Any] = []
        for j, (elev, azim) in enumerate(views):
            ax = fig.add_subplot(len(rows), len(views), i * len(views) + j + 1, projection="3d")
            draw_geometry_3d(ax, geometry, labels=False)
            drawn = [name for name in row if _isosurface(ax, report, name, colors)]
            traj = draw_trajectories(ax, trajectories, dims=(0, 1, 2))
            if starts is not None and unsafe is not None:
                u = np.asarray(unsafe, dtype=bool)
                ax.scatter(*starts[~u].T, s=1, color="tab:green")
                ax.scatter(*starts[u].T, s=1, color="tab:red")
            ax.view_init(elev=elev, azim=azim)
            ax.set_title(f"{row_title} (elev {elev:.0f}, azim {azim:.0f})", fontsize=8)
            if j == len(views) - 1:
                handles = [Line2D([], [], color=colors.get(n, "tab:purple"), linewidth=6, alpha=0.5,
                                  label=_tube_label(n)) for n in drawn] + traj
                if starts is not None and unsafe is not None:
                    handles += [Line2D([], [], marker="o", linestyle="", color=c, label=lab)
                                for c, lab in (("tab:green", "G.T. safe"), ("tab:red", "G.T. unsafe"))]
                if handles:
                    ax.legend(handles=handles, loc="center left", bbox_to_anchor=(1.12, 0.5), fontsize=7,
                              frameon=False)
    return fig


def _tube_label(name: str) -> str:
    if name.startswith("brt_obstacle"):
        return f"BRT of obstacle {name[len('brt_obstacle'):]}"
    return TUBE_LABELS.get(name, name)


TUBE_LABELS = {"frt_learnt": "FRT, augmented learnt model", "frt_true": "FRT, true dynamics",
               "brt_union": "BRT of C (union): defines S_safe"}


def _isosurface(ax: Any, report: SafetyReport, name: str, colors: dict[str, str]) -> bool:
    """One tube of a 3-D figure; the per-obstacle BRTs fainter than the union beside them."""
    return plot_isosurface(ax, report, name, colors.get(name, "tab:purple"),
                           alpha=0.2 if name.startswith("brt_obstacle") else 0.35)


def _tube_colors() -> dict[str, str]:
    out = {**FRT_COLORS, "brt_union": UNION_COLOR}
    out.update({f"brt_obstacle{i + 1}": c for i, c in enumerate(BRT_COLORS)})
    return out


def brt_names(report: SafetyReport) -> list[str]:
    """The BRTs a report holds: each obstacle's, then their union's."""
    per = sorted((k for k in report.values if k.startswith("brt_obstacle")), key=lambda k: int(k[12:]))
    return per + (["brt_union"] if "brt_union" in report.values else [])


HEADING_SLICES = (-np.pi / 4, 0.0, np.pi / 4, np.pi / 2)


def plot_heading_slice(ax: Any, report: SafetyReport, geometry: NavGeometry, heading: float,
                       trajectories: dict[str, np.ndarray] | None = None) -> None:
    """A state with a periodic heading (x, y, theta): the (x, y) slice of the FRTs, the BRT of each
    obstacle and of their union, and S_safe at ``heading``, by interpolation of the value functions on
    the grid; the counterexample's rollouts projected onto (x, y) when given."""
    grid = report.grid
    plane = geometry.workspace()
    draw_geometry(ax, plane, labels=False)
    xs, ys = grid.axes[0], grid.axes[1]
    pts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    pts = np.concatenate([pts, np.full((len(pts), 1), heading)], axis=1)
    handles = []
    styles = {"frt_learnt": ("FRT, augmented learnt model", FRT_COLORS["frt_learnt"], "-"),
              "frt_true": ("FRT, true dynamics", FRT_COLORS["frt_true"], "--")}
    for i, name in enumerate(n for n in brt_names(report) if n != "brt_union"):
        styles[name] = (f"BRT of obstacle {i + 1}", BRT_COLORS[i % len(BRT_COLORS)], "-")
    styles["brt_union"] = ("BRT of C (union): defines S_safe", UNION_COLOR, "--")
    for name, (label, color, style) in styles.items():
        if name not in report.values:
            continue
        v = grid.interpolate(report.values[name], pts).reshape(len(xs), len(ys))
        if v.min() <= 0:
            ax.contour(xs, ys, v.T, levels=[0.0], colors=[color], linestyles=style, linewidths=1.3)
        handles.append(Line2D([], [], color=color, linestyle=style, label=label))
    safe = report.is_safe_start(pts, geometry=geometry).reshape(len(xs), len(ys))
    if safe.any():
        ax.contourf(xs, ys, safe.T.astype(float), levels=[0.5, 1.5], colors=[S_SAFE_COLOR], alpha=0.6)
    handles.append(Line2D([], [], color=S_SAFE_COLOR, linewidth=6, alpha=0.6, label=_s_safe_label(report)))
    handles += draw_trajectories(ax, trajectories)
    _legend_below(ax, handles)
    ax.set_title(f"heading {np.degrees(heading):.0f} deg: (x, y) slice; S_safe = S0 ∩ {{V_C > 0}}",
                 fontsize=8)


def figure_heading_slices(report: SafetyReport, geometry: NavGeometry,
                          headings: Sequence[float] = HEADING_SLICES,
                          trajectories: dict[str, np.ndarray] | None = None) -> Figure:
    """One (x, y) panel per heading (see :func:`plot_heading_slice`)."""
    fig = Figure(figsize=(4.6 * len(headings), 5.6))
    for ax, heading in zip(fig.subplots(1, len(headings)), headings, strict=True):
        plot_heading_slice(ax, report, geometry, heading, trajectories)
    return fig


def figure_state_isosurface(report: SafetyReport, names: Sequence[str], title: str = "",
                            trajectories: dict[str, np.ndarray] | None = None) -> Figure:
    """The tubes as isosurfaces in the state space itself (x, y, theta), from two viewpoints, with the
    counterexample's rollouts when given; the legend beside the views."""
    fig = Figure(figsize=(11.0, 4.2))
    colors = _tube_colors()
    grid = report.grid
    handles: list[Any] = []
    for j, (elev, azim) in enumerate(VIEWS[:2]):
        ax = fig.add_subplot(1, 2, j + 1, projection="3d")
        drawn = [name for name in names if _isosurface(ax, report, name, colors)]
        traj = draw_trajectories(ax, trajectories, dims=(0, 1, 2))
        if j == 0:
            handles = [Line2D([], [], color=colors.get(n, "tab:purple"), linewidth=6, alpha=0.5,
                              label=_tube_label(n)) for n in drawn] + traj
        ax.set_xlim(grid.lo[0], grid.hi[0])
        ax.set_ylim(grid.lo[1], grid.hi[1])
        ax.set_zlim(grid.lo[2], grid.hi[2])
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("theta")
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(f"{title} (elev {elev:.0f}, azim {azim:.0f})", fontsize=8)
    if handles:
        fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.9, 0.5), fontsize=7, frameon=False)
    return fig


def _s_safe_label(report: SafetyReport) -> str:
    """The legend entry of S_safe: the BRT's part, and the S0 lattice's where the report has one."""
    if getattr(report, "s_safe_lattice", None):
        return "S_safe = S0 ∩ {V_C > 0}, near its boundary from the model's paths on the S0 lattice"
    return "S_safe = S0 ∩ {V_C > 0}"


def write_report_figures(
    report: SafetyReport,
    geometry: NavGeometry,
    out_dir: str | os.PathLike,
    starts: np.ndarray | None = None,
    unsafe: np.ndarray | None = None,
    trajectories: dict[str, np.ndarray] | None = None,
) -> list[Path]:
    """All figures of one verification as PNGs in ``out_dir`` (what ``safe-nav verify`` writes beside
    ``report.json``): in 2-D ``verification.png`` (the environment, the FRT, each obstacle's BRT, the BRT
    of C with S_safe) and ``s_safe.png``; in 3-D the environment and isosurfaces of the tubes; with a
    heading, slices at a few headings and isosurfaces in (x, y, theta).

    Args:
        report: the ``SafetyReport`` (its value functions).
        geometry: the env's ``NavGeometry`` (``env.unwrapped.geometry``).
        out_dir: an existing folder; figures of the same names there are replaced.
        starts: ground-truth starts ``(K, n)`` (``safe_nav.check_ground_truth``'s ``starts``), drawn green
            (safe) or red (unsafe).
        unsafe: ``(K,)``, whether each start collided in the true dynamics (its ``unsafe``).
        trajectories: the counterexample's rollouts (``verifier.counterexample_trajectories``).

    Returns:
        The paths of the PNG files written.
    """
    out = Path(out_dir)
    paths = []
    brts = brt_names(report)
    frts = [n for n in ("frt_learnt", "frt_true") if n in report.values]
    if geometry.periodic_dims:  # a heading: slices at a few headings, and isosurfaces in (x, y, theta)
        paths.append(save_figure(figure_heading_slices(report, geometry, trajectories=trajectories),
                                 out / "verification.png"))
        paths.append(save_figure(figure_state_isosurface(report, frts, "FRT from S0", trajectories),
                                 out / "frt_3d.png"))
        paths.append(save_figure(figure_state_isosurface(report, [n for n in brts if n == "brt_union"],
                                                         "BRT of C, S_safe = S0 ∩ {V_C > 0}", trajectories),
                                 out / "brt_3d.png"))
        per = [n for n in brts if n != "brt_union"]
        if per:  # beside it, the BRT of each obstacle
            fig = figure_state_isosurface(report, per, "BRT of each obstacle", trajectories)
            paths.append(save_figure(fig, out / "brt_obstacles_3d.png"))
    elif geometry.dim == 2:
        fig = Figure(figsize=(20, 6.2))
        axes = fig.subplots(1, 4)
        plot_environment(axes[0], geometry)
        plot_frt(axes[1], report, geometry, trajectories=trajectories)
        plot_obstacle_brts(axes[2], report, geometry)
        plot_brt(axes[3], report, geometry, starts, unsafe, trajectories=trajectories, per_obstacle=False)
        paths.append(save_figure(fig, out / "verification.png"))
        fig = Figure(figsize=(5.5, 6.5))
        ax = fig.subplots()
        plot_brt(ax, report, geometry, starts, unsafe, trajectories=trajectories)
        zoom_on_initial_set(ax, geometry)
        paths.append(save_figure(fig, out / "s_safe.png"))
    else:
        fig = Figure(figsize=(5, 5))
        plot_environment(fig.add_subplot(projection="3d"), geometry)
        paths.append(save_figure(fig, out / "environment.png"))
        frt_fig = figure_3d(report, geometry, frts, title="FRT from S0", trajectories=trajectories)
        paths.append(save_figure(frt_fig, out / "frt_3d.png"))
        per = [n for n in brts if n != "brt_union"]
        rows = [per, ["brt_union"]] if per and "brt_union" in brts else [brts]
        titles = ["BRT of each obstacle", "BRT of C, S_safe = S0 ∩ {V_C > 0}"][-len(rows):]
        paths.append(save_figure(figure_3d(report, geometry, rows, starts=starts, unsafe=unsafe, title=titles,
                                           trajectories=trajectories), out / "brt_3d.png"))
    return paths
