"""The counterexample search of a user's problem: simulate many starts of X0 at once, descend on the
robustness, replay the best with ``solve_ivp`` (:mod:`verifier.system.replay`).

1. starts: the X0 samples where the grid's value V_0 is lowest (the value function knows where the
   violation is nearest), X0's corners and centre, and uniform random starts (a numpy ``Generator``);
2. a batch simulation (RK4, the solve's sub-steps doubled, u held per period) gives each start's
   robustness rho (min over the active components of the level function along the path, < 0 violated);
   with a disturbance, the adversary of the value function picks each period's disturbance among the
   box's corners and centre: the one minimising min(path level, I[V_{k+1}](Phi_d(x))) (design.md sec. 8);
3. a local search on rho from the lowest starts: a batch of Gaussian trials in X0 around each (the
   point dimensions fixed), each start moving to its best trial when it improves, the step halved when
   none does;
4. every start with rho < 0 (lowest first, a few) is replayed; the first replay that violates is the
   counterexample.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from verifier.levelset.grid import Grid
from verifier.system.controllers import Controller
from verifier.system.plant import Plant
from verifier.system.replay import Replay, replay
from verifier.system.sampled_data import BIG, cell_weights
from verifier.system.sets import Box
from verifier.system.specs import Component

__all__ = ["FalsifyResult", "falsify", "simulate"]

MAX_CORNERS = 16


@dataclass
class FalsifyResult:
    """The counterexample (a violating :class:`Replay`) or None; the simulated starts and their rho."""

    counterexample: Replay | None
    starts: np.ndarray
    rho: np.ndarray
    replays: int
    best_rho: float
    replayed: list[Replay] = field(default_factory=list)


def _disturbance_candidates(plant: Plant) -> np.ndarray:
    rad, cen = plant.disturbance_radius, plant.disturbance_centre
    dims = np.flatnonzero(rad > 0)
    if len(dims) == 0:
        return cen[None, :]
    corners = []
    for c in range(min(2 ** len(dims), MAX_CORNERS)):
        d = cen.copy()
        for b, k in enumerate(dims):
            d[k] += rad[k] if (c >> b) & 1 else -rad[k]
        corners.append(d)
    return np.asarray([cen, *corners])


def _period(plant: Plant, x, u, d, period, substeps, comps, t_k):
    """One period for a batch: the end states and the minimum level of each always-component on it."""
    mins = np.full((len(comps), len(x)), np.inf)
    discrete = plant.time == "discrete"
    ts = np.array([t_k]) if discrete else t_k + np.arange(substeps + 1) * (period / substeps)
    xj = x
    h = period / max(1, substeps)
    for j, t in enumerate(ts):
        if j > 0:
            k1 = plant.rhs(xj, u, d)
            k2 = plant.rhs(xj + 0.5 * h * k1, u, d)
            k3 = plant.rhs(xj + 0.5 * h * k2, u, d)
            k4 = plant.rhs(xj + h * k3, u, d)
            xj = xj + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        for ci, c in enumerate(comps):
            if not c.final and c.active(np.array([t]))[0]:
                mins[ci] = np.minimum(mins[ci], c.violation.level(xj))
    end = plant.rhs(x, u, d) if discrete else xj
    return end, mins


def simulate(plant: Plant, controller: Controller, comps: list[Component], x0: np.ndarray, period: float,
             steps: int, substeps: int, values_by_step: list[np.ndarray] | None = None,
             grid: Grid | None = None) -> tuple[np.ndarray, np.ndarray]:
    """rho (M,) of the starts ``x0`` (M, n) and the disturbances used (M, steps, n) (see the module
    docstring; the adversary needs ``values_by_step`` and ``grid``)."""
    x = np.asarray(x0, float).copy()
    M = len(x)
    rho = np.full(M, np.inf)
    cands = _disturbance_candidates(plant)
    adversary = plant.disturbed and values_by_step and grid is not None
    used = np.tile(plant.disturbance_centre, (M, steps, 1))
    for k in range(steps):
        u = controller(x)
        if not adversary:
            end, mins = _period(plant, x, u, None, period, substeps, comps, k * period)
        else:
            best = np.full(M, np.inf)
            end = x.copy()
            mins = np.full((len(comps), M), np.inf)
            for d in cands:
                e_d, m_d = _period(plant, x, u, d, period, substeps, comps, k * period)
                idx, w, _ = cell_weights(grid, e_d)
                nxt = np.sum(w * values_by_step[k + 1].reshape(-1)[idx].astype(float), axis=1)
                score = np.minimum(np.min(m_d, axis=0), np.where(nxt >= BIG / 10, np.inf, nxt))
                better = score < best
                best = np.where(better, score, best)
                end[better] = e_d[better]
                mins[:, better] = m_d[:, better]
                used[better, k] = d
        rho = np.minimum(rho, np.min(mins, axis=0))
        x = end
    for c in comps:
        if c.final:
            rho = np.minimum(rho, c.violation.level(x))
    rho = np.where(np.isfinite(rho) | (rho == np.inf), rho, np.inf)
    return rho, used


def _clip(x: np.ndarray, initial: Box) -> np.ndarray:
    return np.clip(x, initial.lo, initial.hi)


def falsify(plant: Plant, controller: Controller, comps: list[Component], initial: Box, period: float,
            steps: int, substeps: int, rng: np.random.Generator, *, seeds: np.ndarray | None = None,
            n_random: int = 256, n_local: int = 16, iterations: int = 8, per_start: int = 8,
            max_replays: int = 4,
            values_by_step: list[np.ndarray] | None = None, grid: Grid | None = None) -> FalsifyResult:
    """Search X0 for a violation and replay it (see the module docstring)."""
    lo, hi = initial.lo, initial.hi
    width = hi - lo
    corners = np.array([[hi[k] if (c >> k) & 1 else lo[k] for k in range(len(lo))]
                        for c in range(2 ** min(len(lo), 4))])
    rand = lo + rng.random((n_random, len(lo))) * width
    starts = np.concatenate([s for s in (seeds, corners, 0.5 * (lo + hi)[None, :], rand)
                             if s is not None and len(s)])
    sim = dict(values_by_step=values_by_step, grid=grid)
    rho, used = simulate(plant, controller, comps, starts, period, steps, substeps, **sim)
    order = np.argsort(rho)[:n_local]
    x, r, dist = starts[order].copy(), rho[order].copy(), used[order].copy()
    sigma = 0.1 * width
    for _ in range(iterations):
        if np.all(width == 0) or np.min(r) < -10 * 1e-7:
            break
        # `per_start` Gaussian trials around each of the lowest starts, all in one batch
        trial = _clip(np.repeat(x, per_start, axis=0) + rng.normal(size=(len(x) * per_start, x.shape[1]))
                      * sigma, initial)
        r_t, u_t = simulate(plant, controller, comps, trial, period, steps, substeps, **sim)
        r_t = r_t.reshape(len(x), per_start)
        best = np.argmin(r_t, axis=1)
        r_b = r_t[np.arange(len(x)), best]
        better = r_b < r
        pick = np.arange(len(x)) * per_start + best
        x[better], r[better] = trial[pick][better], r_b[better]
        dist[better] = u_t[pick][better]
        if not better.any():
            sigma = 0.5 * sigma
    all_x = np.concatenate([starts, x])
    all_r = np.concatenate([rho, r])
    replays: list[Replay] = []
    for j in np.argsort(r)[:max_replays]:
        if r[j] >= 0:
            break
        rep = replay(plant, controller, comps, x[j], period, steps, dist[j] if plant.disturbed else None)
        replays.append(rep)
        if rep.violated:
            return FalsifyResult(rep, all_x, all_r, len(replays), float(np.min(all_r)), replays)
    return FalsifyResult(None, all_x, all_r, len(replays), float(np.min(all_r)), replays)
