"""Reward shaping for training in the learnt model: progress measured along the geodesic to the goal.

The env's reward pays ``PROGRESS_SCALE`` (10) per metre gained towards the goal in a straight line
(``safe_nav_envs.task.step_outcome``). On SafeLandNav-v0 the straight line from S0 runs into obstacle 2,
and that reward makes "straight at the goal, then along obstacle 2's face" a local optimum (README,
Training). The trainer of ``training.sac`` therefore replaces the Euclidean progress term, in the
transitions it learns from and nowhere else, by the same term measured along the obstacle-aware
(geodesic) distance::

    r' = r - PROGRESS_SCALE * (d_goal(s) - d_goal(s')) + Phi(s') - Phi(s),
    Phi(s) = -PROGRESS_SCALE * d_geo(s)

``F = Phi(s') - Phi(s)`` is potential-based shaping (Ng, Harada and Russell 1999) of the env's reward
without its progress term; the env's progress term is the same with the Euclidean distance for
``d_geo``. ``Phi`` is 0 at the goal, so an undiscounted episode's shaped return is the env's bonuses and
penalties plus ``-Phi(start)`` plus, when it ends elsewhere, ``Phi(end)``: ending far from the goal (a
collision, an exit, the time limit) costs ``PROGRESS_SCALE`` per geodesic metre left. With the discount
``gamma < 1`` the trainer uses, progress made earlier is worth more: the reward asks for the fastest
route, and following the geodesic downhill at full speed is that route (the low-grip patch aside). Ng's
form ``gamma * Phi(s') - Phi(s)`` (``shaped_rewards(..., gamma)``) would leave the discounted task's
optimal policies exactly unchanged, and with them its weak incentive to hurry (README, Training).

For a robot with a heading (SafeDubinsNav-v0: the state ``(x, y, theta)``, one periodic dimension and two
position dimensions) the potential also counts the turn still to make::

    d(s) = d_geo(x, y) + turn_cost * |wrap(theta - theta*(x, y))|   (0 in the goal)

with ``theta*`` the direction of steepest descent of ``d_geo`` and ``turn_cost`` ``TURN_COST`` = 1 m/rad
(SafeDubinsNav-v0's top speed over its top turn rate, 1 m/s over 1 rad/s: turning on the spot, then
driving, takes ``d`` seconds at full speed). Without it a step's shaped reward does not depend on the
turn rate (it changes the heading by at most 0.1 rad a step, and with it only later progress), the
critics' estimate of the turn's worth is lost in their error, and SAC learnt to drive at a fixed
heading past the goal (docs/training.md, "The Dubins controller").

``d_geo`` is computed once per geometry on a grid of the arena (:func:`geodesic_potential`: Dijkstra
over a 16-neighbour stencil in 2-D, 26 in 3-D, from the goal's cells outwards) and interpolated
multilinearly. The grid's cost per metre is 1 in free space, rises linearly to ``1 + margin_cost`` over
the last ``margin`` metres before the inflated obstacles (C: the obstacles grown by the robot's radius)
so that the shortest route keeps some clearance, and is ``INSIDE_COST`` inside C (finite, so that the
potential is defined and continuous everywhere; a state in C ends the episode anyway). The env's own
reward, termination and ``info`` are unchanged: the real env, the evaluations and the learnt-model envs
(``training.model_env``) all report the env's reward.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from safe_nav_envs.geometry import NavGeometry, wrap_angle
from safe_nav_envs.task import PROGRESS_SCALE

INSIDE_COST = 50.0  # cost per metre inside the inflated obstacles (relative to 1 in free space)
MAX_NODES = 200_000  # the grid is coarsened until it has at most this many nodes
GOAL_TOLERANCE = 1e-6  # d_geo (m) at most this is in the goal (the grid's source edges add 1e-12)
TURN_COST = 1.0  # metres per radian of heading error (SafeDubinsNav-v0: top speed 1 m/s / top turn 1 rad/s)


@dataclass(frozen=True)
class GeodesicPotential:
    """``Phi(s) = -scale * d_geo(s)`` with ``d_geo`` the geodesic distance to the goal on a grid over the
    state dimensions ``dims`` (the positions), from ``lo`` in steps ``step`` (``values``: metres at the
    grid's nodes, axis ``k`` along ``dims[k]``). ``heading_dim``: the state dimension of the robot's
    heading (None: none), whose error from the geodesic's direction adds ``turn_cost`` metres per
    radian (the module docstring)."""

    dims: tuple[int, ...]
    lo: np.ndarray
    step: np.ndarray
    values: np.ndarray
    scale: float = PROGRESS_SCALE
    heading_dim: int | None = None
    turn_cost: float = 0.0

    def distance(self, states: np.ndarray) -> np.ndarray:
        """``d(s)`` at ``states`` ``(M, n)``: ``d_geo``, multilinear between the nodes (clamped to the
        grid), plus the heading's term where the geodesic has a heading term (the module docstring)."""
        s = np.asarray(states, dtype=np.float64)
        d = self.geodesic_distance(s)
        if self.heading_dim is None or self.turn_cost == 0.0:
            return d
        error = np.abs(wrap_angle(s[..., self.heading_dim] - self.descent_heading(s)))
        return d + self.turn_cost * error * (d > GOAL_TOLERANCE)

    def descent_heading(self, states: np.ndarray) -> np.ndarray:
        """``theta*``: the direction (rad) of steepest descent of ``d_geo`` in the first two position
        dimensions, by central differences half a cell wide."""
        s = np.asarray(states, dtype=np.float64)
        grad = []
        for k in self.dims[:2]:
            e = np.zeros(s.shape[-1])
            e[k] = 0.5 * float(self.step[0])
            grad.append(self.geodesic_distance(s + e) - self.geodesic_distance(s - e))
        return np.arctan2(-grad[1], -grad[0])

    def geodesic_distance(self, states: np.ndarray) -> np.ndarray:
        """``d_geo`` at ``states`` ``(M, n)``, multilinear between the nodes (clamped to the grid)."""
        p = np.asarray(states, dtype=np.float64)[..., list(self.dims)]
        shape = np.asarray(self.values.shape)
        u = (p - self.lo) / self.step
        i0 = np.clip(np.floor(u).astype(np.int64), 0, shape - 2)
        t = np.clip(u - i0, 0.0, 1.0)
        out = np.zeros(p.shape[:-1])
        for corner in itertools.product((0, 1), repeat=len(self.dims)):
            c = np.asarray(corner)
            w = np.prod(np.where(c == 1, t, 1.0 - t), axis=-1)
            out += w * self.values[tuple((i0 + c)[..., k] for k in range(len(self.dims)))]
        return out

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return -self.scale * self.distance(states)

    def shaped_rewards(self, geometry: NavGeometry, gamma: float, states: np.ndarray,
                       next_states: np.ndarray, rewards: np.ndarray) -> np.ndarray:
        """The env's rewards of ``states -> next_states`` with the Euclidean progress term replaced by
        ``gamma * Phi(s') - Phi(s)`` (the trainer's ``gamma`` is 1: see the module docstring)."""
        euclid = np.maximum(geometry.sdf_goal(states), 0.0) - np.maximum(geometry.sdf_goal(next_states), 0.0)
        return (np.asarray(rewards, dtype=np.float64) - PROGRESS_SCALE * euclid
                + gamma * self(next_states) - self(states))


def _stencil(ndim: int) -> list[tuple[int, ...]]:
    """Neighbour offsets: in 2-D the 16 of |dx|, |dy| <= 2 with gcd 1 (directions every 22.5-26.6
    degrees, a path at most 2.7 % longer than the straight line), else the 3^n - 1 unit ones."""
    reach = 2 if ndim == 2 else 1
    offsets = []
    for off in itertools.product(range(-reach, reach + 1), repeat=ndim):
        if any(off) and math.gcd(*[abs(o) for o in off]) == 1:
            offsets.append(off)
    return offsets


def heading_dim(geometry: NavGeometry) -> int | None:
    """The state dimension of a planar robot's heading: the one periodic dimension of a geometry with two
    position dimensions (SafeDubinsNav-v0's theta), else None."""
    if len(geometry.periodic_dims) == 1 and len(geometry.position_dims) == 2:
        return int(geometry.periodic_dims[0])
    return None


def geodesic_potential(geometry: NavGeometry, resolution: float = 0.05, margin: float = 0.15,
                       margin_cost: float = 2.0, scale: float = PROGRESS_SCALE,
                       turn_cost: float = TURN_COST) -> GeodesicPotential:
    """The geodesic potential of ``geometry`` (see the module docstring) on a grid of cell size
    ``resolution`` (coarsened to at most ``MAX_NODES`` nodes) over the arena's position dimensions;
    ``turn_cost`` (m/rad) weighs the heading's error where the robot has a heading (:func:`heading_dim`)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    ws = geometry.workspace()
    dims = geometry.position_dims
    lo = np.asarray(ws.arena_lo, dtype=np.float64)
    hi = np.asarray(ws.arena_hi, dtype=np.float64)
    res = float(resolution)
    while np.prod(np.floor((hi - lo) / res) + 1) > MAX_NODES:
        res *= 1.25
    shape = tuple(int(k) for k in np.floor((hi - lo) / res) + 1)
    axes = [lo[k] + res * np.arange(shape[k]) for k in range(len(shape))]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(shape))
    clearance = ws.sdf_unsafe(nodes)
    cost = np.where(clearance <= 0.0, INSIDE_COST,
                    1.0 + margin_cost * np.clip(1.0 - clearance / max(margin, 1e-12), 0.0, 1.0))
    index = np.arange(nodes.shape[0]).reshape(shape)
    rows, cols, weights = [], [], []
    for off in _stencil(len(shape)):
        src = tuple(slice(max(0, -o), n - max(0, o)) for o, n in zip(off, shape, strict=True))
        dst = tuple(slice(max(0, o), n - max(0, -o)) for o, n in zip(off, shape, strict=True))
        a, b = index[src].ravel(), index[dst].ravel()
        rows.append(a)
        cols.append(b)
        weights.append(res * math.hypot(*off) * 0.5 * (cost[a] + cost[b]))
    # a virtual source joined to every node within a cell of the goal, at the node's distance to it
    goal_sdf = np.maximum(ws.sdf_goal(nodes), 0.0)
    near = np.flatnonzero(goal_sdf <= res * math.sqrt(len(shape)))
    if near.size == 0:
        raise ValueError(f"{geometry.name}: the goal holds no node of the {res:g} m grid: use a finer one")
    source = nodes.shape[0]
    rows.append(np.full(near.size, source))
    cols.append(near)
    weights.append(goal_sdf[near] * cost[near] + 1e-12)  # scipy drops explicit zeros
    n = source + 1
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n, n)).tocsr()
    dist = dijkstra(graph, directed=True, indices=source)[:source]
    return GeodesicPotential(dims=dims, lo=lo, step=np.full(len(shape), res),
                             values=dist.reshape(shape), scale=float(scale),
                             heading_dim=heading_dim(geometry), turn_cost=float(turn_cost))


__all__ = ["TURN_COST", "GeodesicPotential", "geodesic_potential", "heading_dim"]
