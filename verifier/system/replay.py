"""Replay one trajectory in the user's own dynamics with an ODE solver of its own: the judge of a
counterexample (issue 27, item 3; design.md sec. 9).

At t_k = k Delta the controller reads x(t_k) and u_k is held on [t_k, t_{k+1}); each period is one
``scipy.integrate.solve_ivp`` call (DOP853, rtol 1e-9, atol 1e-12, dense output) of dx/dt = f(x, u_k) + d_k,
with d_k the disturbance of that period (the box's centre when none is given), and with events at the
boundary of every violation set that counts in the period (level(x) = 0), so that an entry between the
solver's own points is located. A discrete-time plant steps x_{k+1} = f(x_k, u_k) + d_k.

The robustness is rho = min over the components and their active times of level(x(t)) (the dense output
at 64 points per period, the events' times and the windows' ends); the spec is violated iff
rho < -VIOLATION_TOL, and the violation is reported at the deepest point (t*, x(t*)) and at the first
time the trajectory is in the violation (``t_enter``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from verifier.system.controllers import Controller
from verifier.system.plant import Plant
from verifier.system.specs import Component

__all__ = ["Replay", "replay", "VIOLATION_TOL", "RTOL", "ATOL"]

RTOL, ATOL = 1e-9, 1e-12
VIOLATION_TOL = 1e-7  # a violation must be deeper than this (level units), far above the replay's error
SAMPLES_PER_PERIOD = 64


@dataclass
class Replay:
    """One replayed trajectory: sample ``times`` (K,) and ``states`` (K, n), the controls per period,
    its robustness ``rho``, whether it violates, and where (the deepest point and the first entry)."""

    x0: np.ndarray
    times: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    rho: float
    violated: bool
    t: float | None
    x: np.ndarray | None
    t_enter: float | None
    what: str
    ok: bool = True
    message: str = ""


def _event(level, offset: float = 0.0):
    def g(t: float, x: np.ndarray) -> float:
        return float(level(x[None, :])[0]) - offset

    return g


def replay(plant: Plant, controller: Controller, components: list[Component], x0: np.ndarray, period: float,
           steps: int, disturbances: np.ndarray | None = None) -> Replay:
    """Replay from ``x0`` for ``steps`` periods (see the module docstring); ``disturbances`` (steps, n)
    gives d_k per period."""
    x = np.asarray(x0, dtype=np.float64).copy()
    n = plant.n
    d_all = np.tile(plant.disturbance_centre, (steps, 1)) if disturbances is None \
        else np.asarray(disturbances, float)
    ts, xs, us = [0.0], [x.copy()], []
    events: list[tuple[float, int]] = []  # (time, component) of every boundary crossing
    for k in range(steps):
        t_k = k * period
        u = controller(x[None, :])[0]
        us.append(u)
        d = d_all[k]
        if plant.time == "discrete":
            x = plant.rhs(x[None, :], u[None, :], d)[0]
            ts.append(t_k + period)
            xs.append(x.copy())
            continue
        active = [ci for ci, c in enumerate(components) if not c.final
                  and c.t2 >= t_k - 1e-12 and c.t1 <= t_k + period + 1e-12]
        evs = [_event(components[ci].violation.level) for ci in active]

        def rhs(t: float, y: np.ndarray, u=u, d=d) -> np.ndarray:
            return plant.rhs(y[None, :], u[None, :], d)[0]

        sol = solve_ivp(rhs, (t_k, t_k + period), x, method="DOP853", rtol=RTOL, atol=ATOL,
                        dense_output=True, events=evs or None)
        if sol.status < 0 or not np.all(np.isfinite(sol.y[:, -1])):
            return Replay(np.asarray(x0, float), np.array(ts), np.array(xs), np.array(us), np.nan, False,
                          None, None, None, "", ok=False,
                          message=f"the ODE solver failed in period {k}: {sol.message}")
        grid_t = np.linspace(t_k, t_k + period, SAMPLES_PER_PERIOD + 1)[1:]
        extra = [e for c in components for e in (c.t1, c.t2) if t_k < e < t_k + period]
        for j, ci in enumerate(active):
            for te in (sol.t_events[j] if sol.t_events is not None else []):
                events.append((float(te), ci))
                extra.append(float(te))
        t_all = np.unique(np.concatenate([grid_t, np.asarray(extra, float)]))
        ts += t_all.tolist()
        xs += list(sol.sol(t_all).T)
        x = sol.y[:, -1].copy()
    times, states = np.asarray(ts), np.asarray(xs).reshape(-1, n)
    return _judge(np.asarray(x0, float), times, states, np.asarray(us), components, steps * period, events)


def _judge(x0, times, states, controls, components, horizon, events) -> Replay:
    rho, t_star, x_star, what = np.inf, None, None, ""
    t_enter = None
    for ci, c in enumerate(components):
        if c.final:
            sel = np.array([int(np.argmin(np.abs(times - horizon)))])
        else:
            sel = np.flatnonzero(c.active(times))
        if len(sel) == 0:
            continue
        level = c.violation.level(states[sel])
        j = int(np.argmin(level))
        if level[j] < rho:
            rho, t_star, x_star, what = float(level[j]), float(times[sel][j]), states[sel][j].copy(), c.what
        inside = sel[level <= 0]
        if len(inside):
            first = float(times[inside[0]])
            for te, cj in events:  # an entry located by an event comes before the first sample inside
                if cj == ci and c.t1 - 1e-12 <= te <= first:
                    first = min(first, te)
            t_enter = first if t_enter is None else min(t_enter, first)
    violated = bool(np.isfinite(rho) and rho < -VIOLATION_TOL)
    return Replay(x0, times, states, controls, float(rho), violated, t_star if violated else None,
                  x_star if violated else None, t_enter if violated else None, what if violated else "")
