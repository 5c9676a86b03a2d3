"""Regions that S_safe leaves out because rollouts from them collide although the BRT called them safe.

A colliding start inside the BRT's S_safe shows the BRT under-resolved there (an unsafe sliver thinner than
a cell, design.md section 8). Refining the grid is the cure (``verify(grid="auto")`` does); where it cannot
help, S_safe must still agree with every rollout the verifier has seen, so the region the failing rollouts
start from is removed:

1. **tracing the sliver**: around each such start, probes on circles (spheres in 3-D) of radii 1/2, 1 and
   2 cells, at ``DIRECTIONS`` directions each (2 mm apart at one cell of a 201^2 land grid), are rolled out
   with every disturbance of the search (nominal, corners, switching, the value adversary); those that
   collide join the sliver and are traced in turn (a continuation along it, ``MAX_FRONTIER`` new points
   per round, bounded by ``MAX_PROBES`` rollout starts);
2. **widening**: each colliding start of the sliver becomes a box of half-widths ``(1 + k) h_i + band``
   (``k`` the S_safe erosion in cells; ``band`` the BRT's resolution band in state-space metres, its band
   in value over V's slope near S0, on the non-periodic axes), which S_safe excludes
   (``SafetyReport.is_safe_start``, ``safe_mask``).

So S_safe holds neither the start found nor its traced neighbours on the sliver; a sliver narrower than
the probes' spacing can still slip between them, and one that no search start lies on is never seen.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from safe_nav_envs.geometry import NavGeometry
from verifier.closed_loop import ClosedLoop
from verifier.rollouts import SignPolicy, rollout

MAX_PROBES = 16384  # rollout starts of one trace, over all rounds
MAX_ROUNDS = 64
MAX_FRONTIER = 16  # new colliding points traced further per round
RADII_CELLS = (0.5, 1.0, 2.0)
DIRECTIONS = {2: 64, 3: 192}  # probe directions per radius (others: 32 n)


def directions(n: int) -> np.ndarray:
    """Unit directions ``(D, n)``: even angles in 2-D, a Fibonacci sphere in 3-D, ``+-`` axes and
    diagonals otherwise."""
    if n == 1:
        return np.array([[1.0], [-1.0]])
    if n == 2:
        t = np.linspace(0.0, 2 * np.pi, DIRECTIONS[2], endpoint=False)
        return np.stack([np.cos(t), np.sin(t)], axis=1)
    if n == 3:
        k = np.arange(DIRECTIONS[3]) + 0.5
        z = 1.0 - 2.0 * k / DIRECTIONS[3]
        phi = np.pi * (1.0 + 5**0.5) * k
        r = np.sqrt(1.0 - z * z)
        return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    corners = np.array(np.meshgrid(*[[-1.0, 0.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T
    corners = corners[np.abs(corners).sum(axis=1) > 0]
    return corners / np.linalg.norm(corners, axis=1, keepdims=True)


def trace(loop: ClosedLoop, geometry: NavGeometry, seeds: np.ndarray, spacing: np.ndarray,
          sequences: list[np.ndarray | SignPolicy], steps: int) -> np.ndarray:
    """Colliding starts of S0 on the slivers through ``seeds`` (module docstring), the seeds included:
    ``(M, n)``. ``sequences``: sign arrays ``(steps, n)`` or adversaries, each rolled out from every probe."""
    seeds = np.atleast_2d(np.asarray(seeds, dtype=np.float64))
    n = geometry.dim
    h = np.asarray(spacing, dtype=np.float64)
    offsets = np.concatenate([r * directions(n) * h for r in RADII_CELLS], axis=0)
    key_step = h / 4  # probes closer than a quarter cell count as one
    seen: set[tuple[int, ...]] = {tuple(k) for k in np.round(seeds / key_step).astype(np.int64)}
    found = [seeds]
    frontier = seeds[:MAX_FRONTIER]
    probes = 0
    for _ in range(MAX_ROUNDS):
        cand = geometry.wrap_states((frontier[:, None, :] + offsets[None]).reshape(-1, n))
        keys = np.round(cand / key_step).astype(np.int64)
        idx = []
        for j, key in enumerate(map(tuple, keys)):
            if key not in seen:
                seen.add(key)
                idx.append(j)
        cand = cand[idx]
        cand = cand[geometry.sdf_initial(cand) <= 0][: max(0, MAX_PROBES - probes)]
        if not len(cand):
            break
        probes += len(cand)
        hit = np.zeros(len(cand), dtype=bool)
        for seq in sequences:
            signs = seq if callable(seq) else np.broadcast_to(seq, (len(cand), *np.shape(seq)))
            hit |= rollout(loop, geometry, cand, signs, steps).collides
        fresh = cand[hit]
        if not len(fresh):
            break
        found.append(fresh)
        frontier = fresh[np.linspace(0, len(fresh) - 1, min(len(fresh), MAX_FRONTIER)).astype(np.int64)]
    return np.concatenate(found, axis=0)


def boxes(starts: np.ndarray, spacing: np.ndarray, margin_cells: float, band: float,
          periodic_dims: tuple[int, ...]) -> list[dict[str, list[float]]]:
    """The excluded boxes around colliding ``starts`` (module docstring), as JSON-ready dicts."""
    h = np.asarray(spacing, dtype=np.float64)
    half = (1.0 + float(margin_cells)) * h
    spatial = np.ones(len(h), dtype=bool)
    spatial[list(periodic_dims)] = False
    half = np.where(spatial, half + float(band), half)
    return [{"center": [float(x) for x in s], "half_width": [float(w) for w in half]} for s in starts]


def excluded(states: np.ndarray, exclusions: list[dict[str, list[float]]], periodic_dims: tuple[int, ...],
             period: Callable[[int], float]) -> np.ndarray:
    """Whether each of ``states (M, n)`` lies in one of the ``exclusions`` boxes (``period(i)`` the period
    of a periodic axis i, for the wrapped difference)."""
    states = np.atleast_2d(np.asarray(states, dtype=np.float64))
    out = np.zeros(len(states), dtype=bool)
    if not exclusions:
        return out
    centers = np.asarray([e["center"] for e in exclusions], dtype=np.float64)
    half = np.asarray([e["half_width"] for e in exclusions], dtype=np.float64)
    chunk = max(1, 2**22 // (len(centers) * states.shape[1]))  # about 32 MiB of differences at a time
    for lo in range(0, len(states), chunk):
        diff = states[lo:lo + chunk, None, :] - centers[None]
        for i in periodic_dims:
            p = period(i)
            diff[..., i] = np.mod(diff[..., i] + p / 2, p) - p / 2
        out[lo:lo + chunk] = np.all(np.abs(diff) <= half[None], axis=-1).any(axis=1)
    return out
