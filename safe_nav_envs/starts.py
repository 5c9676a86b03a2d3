"""Starts drawn from S0, the set of initial states: the one sampler every package uses.

- i.i.d. uniform from S0 (``geometry.initial_set.sample``), what an env's reset does;
- with ``accept``: i.i.d. from the accepted part of S0 (rejection sampling), e.g. S_safe of a report;
- with ``lattice=True``: about half on a regular lattice inside S0, the rest uniform random (the ground
  truth and the counterexample search: the lattice covers S0 evenly, the random starts fill between).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["lattice_points", "sample_starts"]


def sample_starts(
    geometry: Any,
    count: int,
    rng: np.random.Generator,
    *,
    lattice: bool = False,
    accept: Callable[[np.ndarray], np.ndarray] | None = None,
    max_draws: int | None = None,
) -> np.ndarray:
    """``count`` starts in S0 of ``geometry`` (a ``NavGeometry``), ``(count, n)`` float64 (module
    docstring). ``accept``: (M, n) -> (M,) bools, the part of S0 to draw from; at most ``max_draws``
    (default ``200 count``) draws, then ``ValueError``. ``lattice`` and ``accept`` do not combine."""
    if lattice:
        if accept is not None:
            raise ValueError("lattice starts cannot be restricted by accept")
        return _lattice_starts(geometry, count, rng)
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if accept is None:
        return np.asarray(geometry.initial_set.sample(rng, count), dtype=np.float64)
    limit = max_draws if max_draws is not None else 200 * count
    out: list[np.ndarray] = []
    have = drawn = 0
    while have < count and drawn < limit:
        batch = np.asarray(geometry.initial_set.sample(rng, 2 * count), dtype=np.float64)
        drawn += len(batch)
        kept = batch[np.asarray(accept(batch), dtype=bool)]
        out.append(kept)
        have += len(kept)
    if have < count:
        raise ValueError(
            f"only {have} of {drawn} starts drawn from S0 were accepted ({count} needed): the accepted set "
            "(S_safe?) is empty or tiny; calibrate from all of S0 instead (no report)"
        )
    return np.concatenate(out)[:count]


def lattice_points(geometry: Any, count: int) -> np.ndarray:
    """The regular-lattice part of ``sample_starts(geometry, count, rng, lattice=True)``: at most
    ``count // 2`` lattice points inside S0 (deterministic; the random starts follow them)."""
    if count < 2:
        raise ValueError(f"need at least 2 ground-truth starts, got {count}")
    s0 = geometry.initial_set
    lo, hi = np.asarray(s0.lo, dtype=np.float64), np.asarray(s0.hi, dtype=np.float64)  # its bounding box
    n = geometry.dim
    lattice_target = count // 2
    fill = s0.volume() / np.prod(hi - lo)  # share of the bounding box inside S0
    per_axis = max(2, int(np.floor((lattice_target / fill) ** (1.0 / n))))
    while True:
        axes = [np.linspace(a, b, per_axis) for a, b in zip(lo, hi, strict=True)]
        lattice = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
        lattice = lattice[geometry.sdf_initial(lattice) <= 0]
        if len(lattice) <= lattice_target or per_axis == 2:
            return lattice
        per_axis -= 1


def _lattice_starts(geometry: Any, count: int, rng: np.random.Generator) -> np.ndarray:
    """About half the starts on a regular lattice inside S0 (:func:`lattice_points`), the rest uniform
    random in S0 (i.i.d., after the lattice)."""
    lattice = lattice_points(geometry, count)
    random = geometry.initial_set.sample(rng, count - len(lattice))
    return geometry.wrap_states(np.concatenate([lattice, random], axis=0))
