"""S_safe of the trajectory route on a lattice of S0 finer than the grid, from the model's own paths.

The trajectory route verifies the learnt model's nominal closed loop: no disturbance, so each start has
one path, and S_safe is the set of starts whose path keeps the trajectory bound's ``q`` from C
(``verifier.trajectory_route``). The grid's BRT gives that set over all of S0 at once, but only up to its
band and the erosion by a cell: a safe part of S0 two cells thick (a controller that clips an obstacle's
corner from most of S0) is all band. Where the nominal loop has no disturbance, the BRT's value at a
start is its path's closest approach to C, and that can be computed exactly at any start by rolling the
path out. So near S_safe's boundary the report also holds:

- a lattice over the grid cells that hold S0, ``refinement`` times finer than the grid (capped at
  ``MAX_NODES`` nodes); at each node near the BRT's boundary (its value within a few cells and the band
  of 0) the margin ``m(s) = min_y l_C(y) - q`` of the model's path from it
  (``safe_nav_core.trajectory_scores.nominal_clearance``, each step's segment sampled as the clearance
  score samples it), elsewhere the BRT's value (the grid decides there);
- a start lies in this part of S_safe iff it lies in the lattice's box and every one of the 2^n corners
  of its lattice cell has a positive margin: every corner's path keeps ``q`` from C;
- between lattice nodes nothing is proved: the margin may dip below 0 in a sliver thinner than a
  lattice cell. So S_safe is checked against the exact margins at ``CHECK_STARTS`` i.i.d. starts from
  S0 (and the lattice against the search's colliding starts: a lattice that holds one is not used):
  ``k`` of ``N`` random starts it holds whose margin is not positive give ``P(a start in S_safe has
  m <= 0) <= epsilon`` at 95 % (one-sided Clopper-Pearson, ``verifier.real_system``), reported beside
  alpha: a fresh episode from S0 collides and starts in S_safe with probability at most
  ``alpha + epsilon`` (``verifier.trajectory_route.s_safe_statement``).

S_safe is the union of the grid's part and the lattice's (less the excluded regions); ``safe_fraction``
is then measured on the lattice's S0 nodes (``verifier.report.SafeStarts.fraction``). The verification
builds the lattice only when the verdict is not "safe" and the grid's S_safe is not all of S0: there is
a boundary in S0 to resolve.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from safe_nav_core import trajectory_scores as ts
from safe_nav_envs.geometry import NavGeometry
from safe_nav_envs.starts import sample_starts
from verifier.levelset.grid import Grid
from verifier.real_system import clopper_pearson_upper

LATTICE_ARRAY = "s_safe_lattice"  # the report's array of the lattice's margins (its own shape)
MAX_NODES = 60_000  # lattice nodes at most (each one nominal rollout of the horizon)
MAX_REFINEMENT = 8  # lattice nodes per grid cell and axis, at most
CHECK_STARTS = 1000  # i.i.d. starts from S0 whose exact margin checks the lattice


@dataclass(frozen=True)
class S0Lattice:
    """The lattice part of S_safe: ``grid`` (the lattice) and ``values`` (the margins at its nodes,
    ``grid.shape``)."""

    grid: Grid
    values: np.ndarray

    def contains(self, states: np.ndarray) -> np.ndarray:
        """Whether each of ``(M, n)`` states lies in the lattice's box, in a cell whose 2^n corners all
        have a positive margin."""
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        grid = self.grid
        inside = grid.contains(states)
        out = np.zeros(len(states), dtype=bool)
        if not inside.any():
            return out
        shape, per = np.asarray(grid.shape), grid.periodic
        pos = (states[inside] - np.asarray(grid.lo)) / grid.spacing
        cell = np.floor(pos)
        i0 = np.where(per, np.mod(cell, shape), np.clip(cell, 0, shape - 2)).astype(np.int64)
        low = np.full(len(i0), np.inf)
        for corner in range(2 ** grid.ndim):
            bits = np.array([(corner >> k) & 1 for k in range(grid.ndim)])
            idx = np.where(per, np.mod(i0 + bits, shape), i0 + bits)
            low = np.minimum(low, self.values[tuple(idx.T)])
        out[inside] = low > 0
        return out

    def spec(self) -> dict[str, Any]:
        """The lattice's grid, as the report stores it."""
        return {"lo": list(self.grid.lo), "hi": list(self.grid.hi), "shape": list(self.grid.shape),
                "periodic": list(self.grid.periodic_dims)}

    @classmethod
    def from_spec(cls, spec: dict[str, Any], values: np.ndarray) -> S0Lattice:
        grid = Grid.from_bounds(spec["lo"], spec["hi"], spec["shape"], tuple(spec.get("periodic", ())))
        return cls(grid, np.asarray(values, dtype=np.float64))


def lattice_grid(grid: Grid, l_initial: np.ndarray, max_nodes: int = MAX_NODES) -> tuple[Grid, int]:
    """The lattice over the grid cells around S0's nodes (one cell beyond them), refined by the largest
    factor up to ``MAX_REFINEMENT`` whose lattice has at most ``max_nodes`` nodes; and that factor. A
    periodic axis that S0's nodes span end to end stays periodic, whole."""
    idx = np.argwhere(l_initial <= 0)
    if not len(idx):
        raise ValueError("no grid node lies in S0: there is no S0 to refine")
    shape = np.asarray(grid.shape)
    lo_i = np.maximum(idx.min(axis=0) - 1, 0)
    hi_i = np.minimum(idx.max(axis=0) + 1, shape - 1)
    whole = grid.periodic & (lo_i == 0) & (hi_i == shape - 1)
    cells = np.where(whole, shape, hi_i - lo_i)
    factor = 1
    for r in range(MAX_REFINEMENT, 0, -1):
        if np.prod(cells * r + np.where(whole, 0, 1), dtype=np.float64) <= max_nodes:
            factor = r
            break
    spacing = grid.spacing
    lo = np.asarray(grid.lo) + lo_i * spacing
    hi = np.where(whole, grid.hi, np.asarray(grid.lo) + hi_i * spacing)
    lattice_shape = cells * factor + np.where(whole, 0, 1)
    return Grid.from_bounds(lo, hi, lattice_shape, tuple(int(i) for i in np.flatnonzero(whole))), factor


def build(model: Any, policy: Any, process: Any, geometry: NavGeometry, grid: Grid, l_initial: np.ndarray,
          v_union: np.ndarray, width: float, q: float, steps: int) -> tuple[S0Lattice, dict[str, Any]]:
    """The lattice part of S_safe (module docstring): the margins at its nodes; and what the report says
    of it: its grid and refinement, q, the nodes rolled out and the seconds it took.

    Only the lattice nodes within a cell's diagonal of S0 where the grid's union BRT ``v_union`` (of C
    grown by q: about the margin itself) lies within ``width`` of 0 are rolled out; elsewhere the grid
    decides, and the node takes the
    interpolated ``v_union``: below ``-width`` the start is far inside the BRT, above ``width`` the grid's
    own S_safe already holds it."""
    t0 = time.perf_counter()
    lattice, factor = lattice_grid(grid, l_initial)
    nodes = lattice.points.reshape(-1, lattice.ndim)
    margin = grid.interpolate(v_union, nodes)
    # the corners of the lattice cells that meet S0: within a cell's diagonal of it
    diagonal = float(np.linalg.norm(lattice.spacing))
    near = (np.abs(margin) < width) & (geometry.sdf_initial(nodes) <= diagonal)
    margin[near] = ts.nominal_clearance(model, policy, geometry, nodes[near], steps, process) - float(q)
    part = S0Lattice(lattice, margin.reshape(lattice.shape))
    return part, part.spec() | {"refinement": int(factor), "q": float(q), "rolled_out": int(near.sum()),
                                "width": float(width), "seconds": round(time.perf_counter() - t0, 3)}


def check(holds: Callable[[np.ndarray], np.ndarray], model: Any, policy: Any, process: Any,
          geometry: NavGeometry, q: float, steps: int, rng: np.random.Generator) -> dict[str, Any]:
    """S_safe (``holds``: states -> bools) against the exact margins of its starts: ``checked`` i.i.d.
    starts from S0, ``held`` of them in S_safe, ``disagree`` of those whose model path does not keep q
    from C, and ``epsilon_95``, the Clopper-Pearson bound on P(a start in S_safe with such a path)."""
    starts = sample_starts(geometry, CHECK_STARTS, rng)
    held = np.asarray(holds(starts), dtype=bool)
    exact = ts.nominal_clearance(model, policy, geometry, starts[held], steps, process) - float(q)
    disagree = int(np.sum(exact <= 0))
    return {"checked": int(len(starts)), "held": int(held.sum()), "disagree": disagree,
            "epsilon_95": clopper_pearson_upper(disagree, len(starts))}
