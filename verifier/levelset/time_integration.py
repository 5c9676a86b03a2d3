"""Explicit TVD Runge-Kutta schemes in Shu-Osher form, and the fixed time-step schedule.

Each stage computes ``U_k = a_k * V^n + b_k * (U_{k-1} + dt * L(U_{k-1}))`` with ``U_0 = V^n`` and
``V^{n+1} = U_last``, where L is the spatial operator (the tube rate, <= 0 everywhere):

* order 1 (forward Euler):   (a, b) = (0, 1)
* order 2 (Heun / TVD-RK2):  (0, 1), (1/2, 1/2)
* order 3 (Shu-Osher TVD-RK3): (0, 1), (3/4, 1/4), (1/3, 2/3)

All stages are convex combinations of Euler steps with L <= 0, so V^{n+1} <= V^n pointwise: the tube never
shrinks in time, as it must.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["RK_STAGES", "step_schedule"]

RK_STAGES: dict[int, tuple[tuple[float, float], ...]] = {
    1: ((0.0, 1.0),),
    2: ((0.0, 1.0), (0.5, 0.5)),
    3: ((0.0, 1.0), (0.75, 0.25), (1.0 / 3.0, 2.0 / 3.0)),
}


def step_schedule(dt: float, horizon: float, stops=()) -> np.ndarray:
    """Times 0 = tau_0 < tau_1 < ... < tau_K = horizon reached by steps of at most ``dt``.

    Steps are ``dt`` except the last one before each stop (a save time, and the horizon), which is shortened
    to land exactly on it. Computed in float64; a remainder below 1e-9 dt is absorbed into the previous step.
    """
    marks = sorted({float(s) for s in stops if 0.0 < s < horizon} | {float(horizon)})
    times = [0.0]
    t = 0.0
    for stop in marks:
        n = max(1, math.ceil((stop - t) / dt - 1e-9))
        times.extend(t + dt * np.arange(1, n))
        times.append(stop)
        t = stop
    return np.asarray(times, dtype=np.float64)
