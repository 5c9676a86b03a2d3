"""Disturbance sets for ds/dt = F(s) + e: sets of error vectors e around 0, not regions of the state space.

Every set enters the solver only through its support function in the Hamiltonian and through the
Lax-Friedrichs dissipation bounds:

* ``DisturbanceBox(delta)``:  E = {|e_i| <= delta_i};  min_{e in E} p.e = -sum_i delta_i |p_i|;
  alpha_i += delta_i.
* ``DisturbanceBall(delta)``: E = {|e|_2 <= delta};    min_{e in E} p.e = -delta |p|_2;  alpha_i += delta
  (|e_i| <= delta on the ball, so the same per-axis bound as the box that contains it).

* ``NodeBox(delta)``: a box per grid node, E(s) = {|e_i| <= delta_i(s)} with ``delta`` an array
  ``(*grid.shape, n)`` (design.md sec. 7, local bounds): min_{e in E(s)} p.e = -sum_i delta_i(s) |p_i|,
  alpha_i(s) += delta_i(s).

The BRT of an unsafe target lets the disturbance *help* reach it, hence the minimum (design.md sec. 4).

The names say what the sets are for: ``safe_nav_envs.Box`` and ``safe_nav_envs.Ball`` are shapes of the
state space (obstacles, S0, the goal: a centre, a signed distance), these are bounds on an error vector
(half-widths about 0, a support function). ``Box`` and ``Ball`` here are deprecated aliases of
``DisturbanceBox`` and ``DisturbanceBall``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["DisturbanceBall", "DisturbanceBox", "NodeBox", "as_disturbance"]


def _check_nonneg(name: str, delta: np.ndarray) -> None:
    if not np.all(np.isfinite(delta)):
        raise ValueError(f"{name} disturbance bound must be finite, got {delta.tolist()}")
    if np.any(delta < 0):
        raise ValueError(f"{name} disturbance bound must be >= 0, got {delta.tolist()}")


@dataclass(frozen=True)
class DisturbanceBox:
    """The box {e : |e_i| <= delta_i}; ``delta`` a scalar (same for every axis) or one value per axis."""

    delta: object

    def __post_init__(self) -> None:
        d = np.atleast_1d(np.asarray(self.delta, dtype=np.float64))
        if d.ndim != 1:
            raise ValueError(f"DisturbanceBox half-widths must be a scalar or a 1-D sequence, got shape "
                             f"{d.shape}")
        _check_nonneg("DisturbanceBox", d)
        object.__setattr__(self, "delta", tuple(float(x) for x in d))

    def half_widths(self, ndim: int) -> np.ndarray:
        """The per-axis half-widths delta_i, shape ``(ndim,)``."""
        d = np.asarray(self.delta, dtype=np.float64)
        if d.size == 1:
            return np.full(ndim, d[0])
        if d.size != ndim:
            raise ValueError(f"DisturbanceBox has {d.size} half-widths but the grid has {ndim} dimensions")
        return d.copy()

    def support(self, p: np.ndarray) -> np.ndarray:
        """min_{e in E} p.e for gradients ``p`` of shape (..., n)."""
        return -np.sum(self.half_widths(p.shape[-1]) * np.abs(p), axis=-1)


@dataclass(frozen=True)
class DisturbanceBall:
    """The Euclidean ball {e : |e|_2 <= delta}, ``delta`` a non-negative scalar."""

    delta: float

    def __post_init__(self) -> None:
        d = np.asarray(self.delta, dtype=np.float64)
        if d.ndim != 0:
            raise ValueError(f"DisturbanceBall radius must be a scalar, got shape {d.shape}")
        _check_nonneg("DisturbanceBall", np.atleast_1d(d))
        object.__setattr__(self, "delta", float(d))

    def half_widths(self, ndim: int) -> np.ndarray:
        """Per-axis bound on |e_i| over the ball (= delta), shape ``(ndim,)``; used for alpha_i."""
        return np.full(ndim, self.delta)

    def support(self, p: np.ndarray) -> np.ndarray:
        """min_{e in E} p.e = -delta |p| for gradients ``p`` of shape (..., n)."""
        return -self.delta * np.linalg.norm(p, axis=-1)


@dataclass(frozen=True, eq=False)
class NodeBox:
    """A box per grid node, {e : |e_i| <= delta[..., i]}; ``delta`` a float64 array ``(*grid.shape, n)``."""

    delta: np.ndarray

    def __post_init__(self) -> None:
        d = np.asarray(self.delta, dtype=np.float64)
        if d.ndim < 2:
            raise ValueError(f"NodeBox half-widths must be an array (*grid.shape, n), got shape {d.shape}")
        for what, bad in (("finite", ~np.isfinite(d)), (">= 0", d < 0)):
            if bad.any():
                first = tuple(int(i) for i in np.argwhere(bad)[0])
                raise ValueError(
                    f"per-node disturbance half-widths must be {what}: {int(bad.sum())} bad value(s), the "
                    f"first {float(d[first])!r} at grid node {first[:-1]}, axis {first[-1]}"
                )
        d = d.copy()
        d.flags.writeable = False
        object.__setattr__(self, "delta", d)

    def half_widths(self, ndim: int) -> np.ndarray:
        """The per-node, per-axis half-widths delta_i(s), shape ``(*grid.shape, ndim)``."""
        if self.delta.shape[-1] != ndim:
            raise ValueError(
                f"NodeBox has {self.delta.shape[-1]} half-widths per node but the grid has {ndim} dimensions"
            )
        return self.delta

    def support(self, p: np.ndarray) -> np.ndarray:
        """min_{e in E(s)} p.e for gradients ``p`` of shape (*grid.shape, n), one per node."""
        return -np.sum(self.delta * np.abs(p), axis=-1)


def as_disturbance(disturbance, ndim: int, shape=None) -> DisturbanceBox | DisturbanceBall | NodeBox:
    """Normalise ``None``, a scalar, a per-axis sequence, a ``DisturbanceBox``, a ``DisturbanceBall``, or
    (with the grid ``shape``) a per-node array ``(*shape, ndim)`` or ``NodeBox`` to a checked set."""
    if disturbance is None:
        return DisturbanceBox(0.0)
    if isinstance(disturbance, DisturbanceBall):
        return disturbance
    if isinstance(disturbance, NodeBox) or (
        shape is not None and np.ndim(disturbance) >= 2 and not isinstance(disturbance, DisturbanceBox)
    ):
        node = disturbance if isinstance(disturbance, NodeBox) else NodeBox(disturbance)
        want = (*tuple(shape), ndim) if shape is not None else node.delta.shape
        if node.delta.shape != want:
            raise ValueError(
                f"per-node disturbance has shape {node.delta.shape}, expected (*grid.shape, n) = {want}"
            )
        return node
    if isinstance(disturbance, DisturbanceBox):
        box = disturbance
    else:
        try:
            arr = np.asarray(disturbance, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"disturbance must be a scalar, a sequence of per-axis half-widths, DisturbanceBox or "
                f"DisturbanceBall; got "
                f"{disturbance!r}"
            ) from err
        box = DisturbanceBox(arr)
    box.half_widths(ndim)  # raises on a length mismatch
    return box


_RENAMED = {"Box": "DisturbanceBox", "Ball": "DisturbanceBall"}


def __getattr__(name: str) -> Any:
    """``Box`` and ``Ball``: deprecated aliases (a DeprecationWarning) of the disturbance sets' names."""
    new = _RENAMED.get(name)
    if new is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"{__name__}.{name} is deprecated: use {new} (the disturbance set; safe_nav_envs.{name} is "
                  "the obstacle shape)", DeprecationWarning, stacklevel=2)
    return globals()[new]
