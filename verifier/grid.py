"""Node-centred Cartesian grids for the level-set solver.

A grid is the tensor product of ``n`` uniform 1-D coordinate vectors; node ``i`` of axis ``k`` sits at
``lo[k] + i * spacing[k]`` with ``spacing[k] = (hi[k] - lo[k]) / (shape[k] - 1)``, so both bounds are grid
nodes. Arrays of values on the grid have shape ``grid.shape`` and are indexed ``values[i0, i1, ...]``
(``indexing="ij"``); vector-valued arrays (points, vector fields) put the component last,
``(*grid.shape, n)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Grid"]


@dataclass(frozen=True, eq=False)
class Grid:
    """A node-centred grid on the box ``[lo, hi]`` with ``shape`` nodes (bounds included)."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]
    _points: list = field(default_factory=list, repr=False, compare=False)  # lazily filled cache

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
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "shape", shape)

    @classmethod
    def from_bounds(cls, lo, hi, shape) -> Grid:
        """The grid with ``shape`` nodes per axis on ``[lo, hi]``, both bounds included."""
        return cls(tuple(np.atleast_1d(lo)), tuple(np.atleast_1d(hi)), tuple(np.atleast_1d(shape)))

    # ------------------------------------------------------------------ geometry
    @property
    def ndim(self) -> int:
        return len(self.shape)

    @property
    def size(self) -> int:
        """Number of grid nodes."""
        return int(np.prod(self.shape, dtype=np.int64))

    @property
    def spacing(self) -> np.ndarray:
        """Node spacing per axis, ``(hi - lo) / (shape - 1)``, shape ``(n,)``."""
        return (np.asarray(self.hi) - np.asarray(self.lo)) / (np.asarray(self.shape) - 1)

    @property
    def axes(self) -> list[np.ndarray]:
        """The 1-D coordinate vectors, one per axis (``np.linspace(lo, hi, shape)``)."""
        return [np.linspace(a, b, s) for a, b, s in zip(self.lo, self.hi, self.shape, strict=True)]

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
        return isinstance(other, Grid) and (self.lo, self.hi, self.shape) == (other.lo, other.hi, other.shape)

    def __hash__(self) -> int:
        return hash((self.lo, self.hi, self.shape))

    # ------------------------------------------------------------------ lookup
    def contains(self, states) -> np.ndarray:
        """Whether each state of an ``(M, n)`` array lies in the box ``[lo, hi]``, shape ``(M,)``."""
        s = self._as_states(states)
        return np.all((s >= np.asarray(self.lo)) & (s <= np.asarray(self.hi)), axis=1)

    def nearest_index(self, states) -> np.ndarray:
        """Index of the nearest grid node for each state (clamped to the grid), int array ``(M, n)``."""
        s = self._as_states(states)
        idx = np.rint((s - np.asarray(self.lo)) / self.spacing).astype(np.int64)
        return np.clip(idx, 0, np.asarray(self.shape) - 1)

    def interpolate(self, values, states) -> np.ndarray:
        """Multilinear interpolation of grid ``values`` at ``states``.

        ``values`` has shape ``grid.shape``; ``states`` is ``(M, n)`` (or a single ``(n,)`` state) and the
        result has shape ``(M,)`` (or is a float). States outside the box are clamped onto it, i.e. they get
        the value of the nearest boundary point: use :meth:`contains` to tell them apart.
        """
        values = np.asarray(values)
        if values.shape != self.shape:
            raise ValueError(f"values have shape {values.shape}, expected the grid shape {self.shape}")
        single = np.ndim(states) == 1
        s = self._as_states(states)
        pos = (s - np.asarray(self.lo)) / self.spacing  # fractional node index per axis
        pos = np.clip(pos, 0.0, np.asarray(self.shape) - 1.0)
        i0 = np.minimum(np.floor(pos).astype(np.int64), np.asarray(self.shape) - 2)
        frac = pos - i0  # in [0, 1]
        out = np.zeros(len(s), dtype=np.float64)
        # Sum over the 2^n corners of each cell: prod_k (frac_k if corner_k else 1 - frac_k) * V[corner].
        for corner in range(2**self.ndim):
            bits = [(corner >> k) & 1 for k in range(self.ndim)]
            weight = np.ones(len(s))
            for k, b in enumerate(bits):
                weight *= frac[:, k] if b else 1.0 - frac[:, k]
            index = tuple(i0[:, k] + b for k, b in enumerate(bits))
            out += weight * values[index]
        return float(out[0]) if single else out

    def _as_states(self, states) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        if s.ndim == 1:
            s = s[None, :]
        if s.ndim != 2 or s.shape[1] != self.ndim:
            raise ValueError(f"states must have shape (M, {self.ndim}), got {np.shape(states)}")
        return s
