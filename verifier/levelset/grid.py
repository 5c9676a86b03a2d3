"""Node-centred Cartesian grids for the level-set solver.

A grid is the tensor product of ``n`` uniform 1-D coordinate vectors; node ``i`` of axis ``k`` sits at
``lo[k] + i * spacing[k]`` with ``spacing[k] = (hi[k] - lo[k]) / (shape[k] - 1)``, so both bounds are grid
nodes. Arrays of values on the grid have shape ``grid.shape`` and are indexed ``values[i0, i1, ...]``
(``indexing="ij"``); vector-valued arrays (points, vector fields) put the component last,
``(*grid.shape, n)``.

Periodic axes (``periodic_dims``, hj_reachability's convention): on such an axis the N nodes are
``lo + k (hi - lo) / N``, k = 0..N-1 (``hi`` excluded, it is the same point as ``lo``), spacing
``(hi - lo) / N``; the solver's stencils wrap around it, :meth:`Grid.interpolate` and
:meth:`Grid.nearest_index` wrap coordinates into ``[lo, hi)`` and :meth:`Grid.contains` accepts any value.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Grid", "central_gradient"]


@dataclass(frozen=True, eq=False)
class Grid:
    """A node-centred grid on the box ``[lo, hi]`` with ``shape`` nodes (bounds included, except ``hi`` on
    the ``periodic_dims`` axes)."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    _points: list = field(default_factory=list, repr=False, compare=False)  # lazily filled cache
    periodic_dims: tuple[int, ...] = field(default=(), kw_only=True)

    def __post_init__(self) -> None:
        lo = tuple(float(x) for x in np.atleast_1d(np.asarray(self.lo, dtype=np.float64)))
        hi = tuple(float(x) for x in np.atleast_1d(np.asarray(self.hi, dtype=np.float64)))
        shape_arr = np.atleast_1d(np.asarray(self.shape))
        if not np.issubdtype(shape_arr.dtype, np.integer) and not np.all(shape_arr == np.round(shape_arr)):
            raise ValueError(f"grid shape must be integers, got {self.shape!r}")
        shape = tuple(int(s) for s in shape_arr)
        if not (len(lo) == len(hi) == len(shape)) or len(shape) == 0:
            raise ValueError(
                "lo, hi and shape must have the same (non-zero) length, got "
                f"{len(lo)}, {len(hi)}, {len(shape)}"
            )
        if not all(np.isfinite(lo)) or not all(np.isfinite(hi)):
            raise ValueError(f"grid bounds must be finite, got lo={lo}, hi={hi}")
        for k, (a, b, s) in enumerate(zip(lo, hi, shape, strict=True)):
            if not b > a:
                raise ValueError(f"grid axis {k}: hi ({b}) must be greater than lo ({a})")
            if s < 3:
                raise ValueError(f"grid axis {k}: at least 3 nodes are needed, got {s}")
        dims = self.periodic_dims if self.periodic_dims is not None else ()
        periodic = []
        for d in np.atleast_1d(np.asarray(dims, dtype=object)).tolist():
            if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or not (0 <= d < len(shape)):
                raise ValueError(
                    f"periodic_dims must be axis indices in 0..{len(shape) - 1}, got {self.periodic_dims!r}"
                )
            periodic.append(int(d))
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "periodic_dims", tuple(sorted(set(periodic))))

    @classmethod
    def from_bounds(cls, lo, hi, shape, periodic_dims=()) -> Grid:
        """The grid with ``shape`` nodes per axis on ``[lo, hi]``, both bounds included, except on the
        ``periodic_dims`` axes (an int or a sequence), where the nodes are lo + k (hi - lo)/N, k < N."""
        if isinstance(periodic_dims, (int, np.integer)) and not isinstance(periodic_dims, bool):
            periodic_dims = (int(periodic_dims),)
        return cls(tuple(np.atleast_1d(lo)), tuple(np.atleast_1d(hi)), tuple(np.atleast_1d(shape)),
                   periodic_dims=tuple(periodic_dims))

    # ------------------------------------------------------------------ geometry
    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        """Number of grid nodes."""
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def periodic(self) -> np.ndarray:
        """Boolean mask of the periodic axes, shape ``(n,)``."""
        mask = np.zeros(self.ndim, dtype=bool)
        mask[list(self.periodic_dims)] = True
        return mask

    @property
    def spacing(self) -> np.ndarray:
        """Node spacing per axis, ``(hi - lo) / (shape - 1)``, or ``(hi - lo) / shape`` on a periodic axis."""
        cells = np.asarray(self.shape) - np.where(self.periodic, 0, 1)
        return (np.asarray(self.hi) - np.asarray(self.lo)) / cells

    @property
    def axes(self) -> list[np.ndarray]:
        """The 1-D coordinate vectors, one per axis (``np.linspace(lo, hi, shape)``; ``hi`` excluded on a
        periodic axis)."""
        return [
            np.linspace(a, b, s, endpoint=not p)
            for a, b, s, p in zip(self.lo, self.hi, self.shape, self.periodic, strict=True)
        ]

    @property
    def points(self) -> np.ndarray:
        """All grid states, float64 array of shape ``(*shape, n)`` (computed once, then cached)."""
        if not self._points:
            mesh = np.meshgrid(*self.axes, indexing="ij")
            pts = np.stack(mesh, axis=-1)
            pts.flags.writeable = False
            self._points.append(pts)
        return self._points[0]

    def __eq__(self, other) -> bool:
        return isinstance(other, Grid) and (self.lo, self.hi, self.shape, self.periodic_dims) == (
            other.lo, other.hi, other.shape, other.periodic_dims
        )

    def __hash__(self) -> int:
        return hash((self.lo, self.hi, self.shape, self.periodic_dims))

    # ------------------------------------------------------------------ lookup
    def contains(self, states) -> np.ndarray:
        """Whether each state of an ``(M, n)`` array lies in the box ``[lo, hi]`` (any value on a periodic
        axis), shape ``(M,)``."""
        s = self._as_states(states)
        inside = (s >= np.asarray(self.lo)) & (s <= np.asarray(self.hi))
        return np.all(inside | self.periodic, axis=1)

    def nearest_index(self, states) -> np.ndarray:
        """Index of the nearest grid node for each state (clamped to the grid; wrapped on a periodic axis),
        int array ``(M, n)``."""
        s = self._as_states(states)
        idx = np.rint((s - np.asarray(self.lo)) / self.spacing).astype(np.int64)
        shape = np.asarray(self.shape)
        return np.where(self.periodic, np.mod(idx, shape), np.clip(idx, 0, shape - 1))

    def interpolate(self, values, states) -> np.ndarray:
        """Multilinear interpolation of grid ``values`` at ``states``.

        ``values`` has shape ``grid.shape``; ``states`` is ``(M, n)`` (or a single ``(n,)`` state) and the
        result has shape ``(M,)`` (or is a float). States outside the box are clamped onto it, i.e. they get
        the value of the nearest boundary point: use :meth:`contains` to tell them apart. On a periodic
        axis the coordinate is wrapped instead, and the cell between the last node and ``hi`` interpolates
        between the last and the first node.
        """
        values = np.asarray(values)
        if values.shape != self.shape:
            raise ValueError(f"values have shape {values.shape}, expected the grid shape {self.shape}")
        single = np.ndim(states) == 1
        s = self._as_states(states)
        shape = np.asarray(self.shape)
        per = self.periodic
        pos = (s - np.asarray(self.lo)) / self.spacing  # fractional node index per axis
        pos = np.where(per, np.mod(pos, shape), np.clip(pos, 0.0, shape - 1.0))
        i0 = np.where(per, np.minimum(np.floor(pos).astype(np.int64), shape - 1),
                      np.minimum(np.floor(pos).astype(np.int64), shape - 2))
        frac = pos - i0  # in [0, 1]
        out = np.zeros(len(s), dtype=np.float64)
        # Sum over the 2^n corners of each cell: prod_k (frac_k if corner_k else 1 - frac_k) * V[corner].
        for corner in range(2**self.ndim):
            bits = [(corner >> k) & 1 for k in range(self.ndim)]
            weight = np.ones(len(s))
            for k, b in enumerate(bits):
                weight *= frac[:, k] if b else 1.0 - frac[:, k]
            index = tuple(
                np.mod(i0[:, k] + b, shape[k]) if per[k] else i0[:, k] + b for k, b in enumerate(bits)
            )
            out += weight * values[index]
        return float(out[0]) if single else out

    def _as_states(self, states) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        if s.ndim == 1:
            s = s[None, :]
        if s.ndim != 2 or s.shape[1] != self.ndim:
            raise ValueError(f"states must have shape (M, {self.ndim}), got {np.shape(states)}")
        return s


def central_gradient(grid: Grid, values: np.ndarray) -> np.ndarray:
    """grad V by central differences, (V_{i+1} - V_{i-1}) / (2 dx), float64 (*grid.shape, n).

    At the two ends of a non-periodic axis one-sided first differences; on a periodic axis the neighbours
    wrap around.
    """
    v = np.asarray(values, dtype=np.float64)
    out = np.empty((*grid.shape, grid.ndim))
    for d, (h, per) in enumerate(zip(grid.spacing, grid.periodic, strict=True)):
        if per:
            out[..., d] = (np.roll(v, -1, axis=d) - np.roll(v, 1, axis=d)) / (2.0 * h)
        else:
            out[..., d] = np.gradient(v, h, axis=d, edge_order=1)
    return out
