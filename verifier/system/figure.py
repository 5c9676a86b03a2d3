"""The figure of a :class:`~verifier.system.verify_system.SystemReport`: slices of the backward value, the
spec's sets, X0, its certified part and the counterexample.

A panel per pair of states ((0, 1), and (n-2, n-1) when n > 2), the other states fixed at the grid node
nearest X0's centre. Green: the nodes where the grid's lower bound V_0 - B_0 > 0 (the spec holds from
there); red: V_0 + B_0 < 0 (it is violated from there, up to the band); the black line V_0 = 0. Boxes of the
spec (solid: a violation set, dashed: a set to stay in or reach), X0 (blue), and the replayed trajectory
of the counterexample (its start a dot, the violation a star).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_report"]


def _rect(ax: Any, box: Any, dims: tuple[int, int], **kw: Any) -> None:
    from matplotlib.patches import Rectangle

    lo = [box.lo[d] for d in dims]
    hi = [box.hi[d] for d in dims]
    xl, yl = ax.get_xlim(), ax.get_ylim()
    lo = [max(lo[0], xl[0]), max(lo[1], yl[0])]
    hi = [min(hi[0], xl[1]), min(hi[1], yl[1])]
    if hi[0] >= lo[0] and hi[1] >= lo[1]:
        ax.add_patch(Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, **kw))


def plot_report(report: Any, problem: Any, path: str | Path) -> Path:
    """Write the figure of ``report`` (with its ``result`` arrays) for ``problem`` to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = report.result
    grid = res.grid
    n = grid.ndim
    names = list(problem.plant.states)
    pairs = [(0, 1)] if n == 2 else [(0, 1), (n - 2, n - 1)] if n > 2 else [(0, 0)]
    centre = 0.5 * (problem.initial.lo + problem.initial.hi)
    node = grid.nearest_index(centre[None, :])[0]
    fig, axes = plt.subplots(1, len(pairs), figsize=(5.5 * len(pairs), 4.6), squeeze=False)
    for ax, dims in zip(axes[0], pairs, strict=True):
        index = tuple(slice(None) if k in dims else int(node[k]) for k in range(n))
        v, b = res.values[index], res.band[index]
        if n == 1:
            v, b = v[:, None], b[:, None]
        ax1, ax2 = grid.axes[dims[0]], grid.axes[dims[1]] if n > 1 else np.array([0.0, 1.0])
        safe = (v - b > 0).astype(float)
        bad = (v + b < 0).astype(float)
        ext = [ax1[0], ax1[-1], ax2[0], ax2[-1]]
        ax.imshow(np.where(safe > 0, 1.0, np.nan).T, origin="lower", extent=ext, aspect="auto", cmap="Greens",
                  vmin=0, vmax=2, alpha=0.7)
        ax.imshow(np.where(bad > 0, 1.0, np.nan).T, origin="lower", extent=ext, aspect="auto", cmap="Reds",
                  vmin=0, vmax=2, alpha=0.7)
        finite = np.where(np.abs(v) < 1e29, v, np.nan)
        if np.nanmin(finite) < 0 < np.nanmax(finite):
            ax.contour(ax1, ax2, finite.T, levels=[0.0], colors="k", linewidths=1.0)
        ax.set_xlim(ax1[0], ax1[-1])
        ax.set_ylim(ax2[0], ax2[-1])
        for c in problem.spec.components(problem.horizon):
            inner = getattr(c.violation, "inner", None)
            target = inner if inner is not None else c.violation
            for box in target.boxes():
                _rect(ax, box, dims, edgecolor="k", linestyle="--" if inner is not None else "-", lw=1.5)
        _rect(ax, problem.initial, dims, edgecolor="tab:blue", lw=2)
        if report.trajectory is not None:
            xs = np.asarray(report.trajectory["states"])
            ax.plot(xs[:, dims[0]], xs[:, dims[1]], color="tab:purple", lw=1.2)
            ax.plot(xs[0, dims[0]], xs[0, dims[1]], "o", color="tab:purple")
            x = np.asarray(report.counterexample["x"])
            ax.plot(x[dims[0]], x[dims[1]], "*", color="tab:red", ms=12)
        ax.set_xlabel(names[dims[0]])
        ax.set_ylabel(names[dims[1]] if n > 1 else "")
        others = [f"{names[k]}={grid.axes[k][node[k]]:.3g}" for k in range(n) if k not in dims]
        ax.set_title(("slice " + ", ".join(others)) if others else "value V_0", fontsize=9)
    fig.suptitle(f"{report.name}: {report.verdict} ({report.spec}), safe part of X0 "
                 f"{100 * report.safe_fraction:.1f} %", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
