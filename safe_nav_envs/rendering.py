"""Drawing the navigation tasks with matplotlib: reusable helpers and the envs' episode renderer.

The ``draw_*`` helpers take a matplotlib ``Axes`` (a 3-D ``Axes3D`` for the ``*_3d`` ones) and a
:class:`~safe_nav_envs.geometry.NavGeometry`, so that other plots (reachable sets, verdicts) can draw
the same scene underneath their own content::

    fig, ax = plt.subplots()
    draw_geometry(ax, LAND_GEOMETRY)
    draw_trajectory(ax, states)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from matplotlib import patches
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from safe_nav_envs.geometry import Ball, Box, Cylinder, NavGeometry

# Colours shared by every plot of the project.
COLORS = {
    "arena": "0.3",
    "initial": "tab:blue",
    "goal": "tab:green",
    "obstacle": "0.45",
    "inflated": "tab:red",
    "trajectory": "tab:orange",
}


def figure_to_rgb(fig: Figure) -> np.ndarray:
    """Render ``fig`` and return its pixels, an ``(H, W, 3)`` uint8 array (a copy)."""
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def inflated_box_outline(box: Box, radius: float, points_per_corner: int = 16) -> np.ndarray:
    """Closed outline ``(K, 2)`` of a 2-D box inflated by ``radius`` (a rounded rectangle)."""
    if box.dim != 2:
        raise ValueError("inflated_box_outline needs a 2-D box")
    (x0, y0), (x1, y1) = box.lo, box.hi
    corners = [((x1, y0), -np.pi / 2), ((x1, y1), 0.0), ((x0, y1), np.pi / 2), ((x0, y0), np.pi)]
    pts = []
    for (cx, cy), start in corners:
        t = start + np.linspace(0.0, np.pi / 2, points_per_corner)
        pts.append(np.stack([cx + radius * np.cos(t), cy + radius * np.sin(t)], axis=-1))
    outline = np.concatenate(pts)
    return np.concatenate([outline, outline[:1]])


def draw_shape(ax: Axes, shape: Ball | Box, **kwargs: Any) -> patches.Patch:
    """Add a 2-D ball (disc) or box (rectangle) as a patch; ``kwargs`` go to the patch."""
    if shape.dim != 2:
        raise ValueError("draw_shape draws 2-D shapes; use draw_shape_3d for 3-D ones")
    if isinstance(shape, Ball):
        patch: patches.Patch = patches.Circle(shape.center, shape.radius, **kwargs)
    elif isinstance(shape, Box):
        lo = shape.lo
        w, h = 2 * np.asarray(shape.half_extents)
        patch = patches.Rectangle((lo[0], lo[1]), w, h, **kwargs)
    else:
        raise TypeError(f"cannot draw {type(shape).__name__} in 2-D")
    ax.add_patch(patch)
    return patch


def draw_geometry(
    ax: Axes, geometry: NavGeometry, *, inflated: bool = True, labels: bool = True
) -> list[Any]:
    """Draw a 2-D task: the arena, S0, the goal, the obstacles and (``inflated``) the unsafe set C's
    outline (the obstacles inflated by the robot radius). Sets equal aspect and the arena limits.
    A task with a heading (SafeDubinsNav-v0) is drawn in the plane: its ``geometry.workspace()``.

    Returns the artists added (for legends or later removal).
    """
    geometry = geometry.workspace()
    if geometry.dim != 2:
        raise ValueError(f"{geometry.name} is {geometry.dim}-D; use draw_geometry_3d")
    lo, hi = np.asarray(geometry.arena_lo), np.asarray(geometry.arena_hi)
    artists: list[Any] = [
        draw_shape(
            ax,
            Box(tuple((lo + hi) / 2), tuple((hi - lo) / 2)),
            fill=False,
            edgecolor=COLORS["arena"],
            linewidth=1.5,
            label="arena" if labels else None,
        ),
        draw_shape(
            ax,
            geometry.initial_set,
            facecolor=COLORS["initial"],
            alpha=0.3,
            edgecolor=COLORS["initial"],
            label="S0" if labels else None,
        ),
        draw_shape(
            ax,
            geometry.goal,
            facecolor=COLORS["goal"],
            alpha=0.3,
            edgecolor=COLORS["goal"],
            label="goal" if labels else None,
        ),
    ]
    for i, ob in enumerate(geometry.obstacles):
        first = labels and i == 0
        artists.append(
            draw_shape(
                ax, ob, facecolor=COLORS["obstacle"], edgecolor="k", label="obstacle" if first else None
            )
        )
        if inflated and isinstance(ob, Box):
            xy = inflated_box_outline(ob, geometry.robot_radius)
            (line,) = ax.plot(
                xy[:, 0],
                xy[:, 1],
                "--",
                color=COLORS["inflated"],
                linewidth=1.0,
                label="unsafe set C" if first else None,
            )
            artists.append(line)
    pad = 0.05 * (hi - lo)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_aspect("equal")
    ax.set_xlabel(geometry.state_names[0])
    ax.set_ylabel(geometry.state_names[1])
    return artists


def _box_edges(box: Box) -> list[np.ndarray]:
    lo, hi = box.lo, box.hi
    corners = np.array([[(hi if (k >> d) & 1 else lo)[d] for d in range(3)] for k in range(8)])
    edges = []
    for a in range(8):
        for d in range(3):
            b = a | (1 << d)
            if b != a:
                edges.append(corners[[a, b]])
    return edges


def draw_shape_3d(
    ax: Any,
    shape: Ball | Box | Cylinder,
    *,
    color: str,
    alpha: float = 0.3,
    wireframe: bool = False,
    inflate: float = 0.0,
    label: str | None = None,
) -> list[Any]:
    """Add a 3-D box (edges), ball or vertical cylinder (surface, or ``wireframe`` outlines) to an
    ``Axes3D``; ``inflate`` grows a cylinder by that radius (its side and caps)."""
    artists: list[Any] = []
    if isinstance(shape, Box):
        for i, e in enumerate(_box_edges(shape)):
            artists += ax.plot(
                e[:, 0], e[:, 1], e[:, 2], color=color, linewidth=1.2, label=label if i == 0 else None
            )
    elif isinstance(shape, Cylinder):
        cx, cy, z0 = shape.base_center
        r = shape.radius + inflate
        t = np.linspace(0.0, 2 * np.pi, 40)
        zs = np.array([max(z0 - inflate, 0.0), z0 + shape.height + inflate])
        if wireframe:
            for j, z in enumerate(zs):
                artists += ax.plot(
                    cx + r * np.cos(t),
                    cy + r * np.sin(t),
                    np.full_like(t, z),
                    "--",
                    color=color,
                    linewidth=0.8,
                    label=label if j == 0 else None,
                )
        else:
            tt, zz = np.meshgrid(t, zs)
            artists.append(
                ax.plot_surface(
                    cx + r * np.cos(tt),
                    cy + r * np.sin(tt),
                    zz,
                    color=color,
                    alpha=alpha,
                    linewidth=0,
                    label=label,
                )
            )
    elif isinstance(shape, Ball):
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
        c, r = np.asarray(shape.center), shape.radius
        artists.append(
            ax.plot_surface(
                c[0] + r * np.cos(u) * np.sin(v),
                c[1] + r * np.sin(u) * np.sin(v),
                c[2] + r * np.cos(v),
                color=color,
                alpha=alpha,
                linewidth=0,
                label=label,
            )
        )
    else:
        raise TypeError(f"cannot draw {type(shape).__name__} in 3-D")
    return artists


def draw_geometry_3d(
    ax: Any, geometry: NavGeometry, *, inflated: bool = True, labels: bool = True
) -> list[Any]:
    """Draw a 3-D task on an ``Axes3D``: S0 and the goal (box edges), the obstacles (surfaces) and
    (``inflated``) the outline of the unsafe set C; sets the arena limits and a true-scale box aspect.

    Returns the artists added.
    """
    geometry = geometry.workspace()
    if geometry.dim != 3:
        raise ValueError(f"{geometry.name} is {geometry.dim}-D; use draw_geometry")
    artists = draw_shape_3d(ax, geometry.initial_set, color=COLORS["initial"], label="S0" if labels else None)
    artists += draw_shape_3d(ax, geometry.goal, color=COLORS["goal"], label="goal" if labels else None)
    for i, ob in enumerate(geometry.obstacles):
        first = labels and i == 0
        artists += draw_shape_3d(
            ax, ob, color=COLORS["obstacle"], alpha=0.35, label="obstacle" if first else None
        )
        if inflated:
            artists += draw_shape_3d(
                ax,
                ob,
                color=COLORS["inflated"],
                wireframe=True,
                inflate=geometry.robot_radius,
                label="unsafe set C" if first else None,
            )
    lo, hi = np.asarray(geometry.arena_lo), np.asarray(geometry.arena_hi)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(tuple(hi - lo))
    ax.set_xlabel(geometry.state_names[0])
    ax.set_ylabel(geometry.state_names[1])
    ax.set_zlabel(geometry.state_names[2])
    return artists


def draw_trajectory(ax: Any, states: np.ndarray, **kwargs: Any) -> list[Any]:
    """Draw a path ``(T, 2)`` on 2-D axes or ``(T, 3)`` on 3-D axes, with its start and end marked."""
    s = np.asarray(states, dtype=np.float64).reshape(len(states), -1)
    kwargs.setdefault("color", COLORS["trajectory"])
    kwargs.setdefault("linewidth", 1.5)
    cols = [s[:, i] for i in range(s.shape[1])]
    artists = list(ax.plot(*cols, **kwargs))
    if len(s):
        artists += ax.plot(*[c[:1] for c in cols], "o", color=kwargs["color"], markersize=4)
        artists += ax.plot(*[c[-1:] for c in cols], "x", color=kwargs["color"], markersize=6)
    return artists


class EpisodeRenderer:
    """The envs' renderer: the task drawn once, the trajectory so far updated on every ``draw``.

    ``human=False`` renders off-screen on an Agg canvas (no pyplot state); ``human=True`` opens a
    pyplot window (and only draws, without pausing, when the backend is not interactive). A task with
    a heading is drawn in the plane of its positions (``geometry.workspace()``).
    """

    def __init__(self, geometry: NavGeometry, *, human: bool = False, fps: float = 10.0) -> None:
        self.geometry = geometry
        self.human = human
        self.fps = fps
        workspace = geometry.workspace()
        projection = "3d" if workspace.dim == 3 else None
        size = (6.0, 5.5) if workspace.dim == 3 else (6.0, 5.0)
        if human:
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=size)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            self._plt = None
            self.fig = Figure(figsize=size, dpi=80)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_subplot(projection=projection)
        if workspace.dim == 3:
            draw_geometry_3d(self.ax, workspace)
        else:
            draw_geometry(self.ax, workspace)
        self.ax.set_title(geometry.name)
        self._path: list[Any] = []

    def draw(self, trajectory: np.ndarray) -> np.ndarray | None:
        """Show ``trajectory`` ``(T, n)`` (its positions); returns the RGB frame off-screen, ``None`` in
        human mode."""
        for artist in self._path:
            artist.remove()
        positions = np.asarray(trajectory, dtype=np.float64).reshape(len(trajectory), -1)
        positions = positions[:, list(self.geometry.position_dims)]
        self._path = draw_trajectory(self.ax, positions) if len(positions) else []
        if not self.human:
            return figure_to_rgb(self.fig)
        canvas = self.fig.canvas
        canvas.draw_idle()
        if getattr(canvas, "required_interactive_framework", None) is not None:
            self._plt.pause(1.0 / self.fps)
        else:
            canvas.draw()
        return None

    def close(self) -> None:
        if self._plt is not None:
            self._plt.close(self.fig)
