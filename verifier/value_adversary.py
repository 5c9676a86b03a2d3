"""The value function's own adversary: the worst-case disturbance that the BRT's solve defines for free.

The BRT of C solves ``dV/dt + min{0, H(s, grad V)} = 0`` with ``H(s, p) = p . F(s) - sum_i delta_i |p_i|``
(design.md, sections 4 and 8). The disturbance in the box ``|e_i| <= delta_i`` that attains the minimum is a
corner, chosen per dimension by the sign of the gradient:

    e*_i(s, t) = -delta_i sign(dV(s, t)/ds_i),

the direction in which the value, the closest approach to C still reachable, falls fastest. At the env's
time step this is ``e_k = u_k d(s_k, a_k)`` with ``u_k = -sign(grad V(s_k, -tau_k))``, where
``tau_k = T - k dt`` is the time to go and ``d`` the per-step bound (per node for local bounds: the corner is
scaled by ``d(s, pi(s))``). Where the gradient vanishes (V flat, far from C) the corner points down
``grad l_C``, towards C.

Rolled out from a start inside the BRT it should reach C (a counterexample, replayable like any other);
from a start just outside it should not, and its closest approach should not fall below V(start) by more
than the BRT's resolution band (``verifier.self_checks.brt_value_consistency``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from verifier.levelset.grid import Grid

SAVES = 24  # time-to-go slices of V kept for the adversary (V between them is the nearest slice)
FLAT = 1e-9  # |dV/ds_i| below this is "flat": fall back to -grad l_C


@dataclass(frozen=True)
class ValueAdversary:
    """``u(k, s) = -sign(grad V(s, -tau_k))`` from slices ``values[j] = V(., -taus[j])`` of one BRT solve.

    ``taus`` ascending (0 is the target itself, ``horizon`` the final value); ``towards_c(s)`` returns
    ``grad l_C`` (the fallback direction, ``(M, n)``).
    """

    grid: Grid
    taus: np.ndarray
    values: tuple[np.ndarray, ...]
    horizon: float
    dt: float
    towards_c: Callable[[np.ndarray], np.ndarray]

    @classmethod
    def from_saved(cls, grid: Grid, saved: dict[float, np.ndarray], horizon: float, dt: float,
                   towards_c: Callable[[np.ndarray], np.ndarray]) -> ValueAdversary:
        """From a solve's ``ReachResult.saved`` (``{tau: V(., -tau)}``)."""
        if not saved:
            raise ValueError("the value adversary needs saved slices of V (brt(..., save_times=...))")
        taus = np.array(sorted(saved))
        return cls(grid, taus, tuple(np.asarray(saved[t]) for t in taus), float(horizon), float(dt),
                   towards_c)

    def slice_at(self, k: int) -> np.ndarray:
        """V at the time to go of step ``k``, ``tau_k = T - k dt`` (the nearest saved slice)."""
        tau = self.horizon - k * self.dt
        return self.values[int(np.argmin(np.abs(self.taus - tau)))]

    def gradient(self, values: np.ndarray, states: np.ndarray) -> np.ndarray:
        """``grad V`` at ``states (M, n)``: central differences of the interpolated V over one cell."""
        states = np.asarray(states, dtype=np.float64)
        m, n = states.shape
        h = np.asarray(self.grid.spacing, dtype=np.float64)
        probe = np.repeat(states[:, None, :], 2 * n, axis=1)
        for i in range(n):
            probe[:, 2 * i, i] += h[i]
            probe[:, 2 * i + 1, i] -= h[i]
        v = self.grid.interpolate(values, probe.reshape(-1, n)).reshape(m, n, 2)
        return (v[..., 0] - v[..., 1]) / (2 * h)

    def __call__(self, k: int, states: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        """The signs ``u_k`` in ``{-1, 1}^n`` of the worst disturbance at step ``k`` (``actions`` unused:
        the bound's scale ``d(s, a)`` is applied by the rollout)."""
        g = self.gradient(self.slice_at(k), states)
        fallback = self.towards_c(states)
        g = np.where(np.abs(g) > FLAT, g, fallback)
        return np.where(g > 0, -1.0, 1.0)


def save_times(horizon: float, count: int = SAVES) -> np.ndarray:
    """The times to go at which the union BRT keeps V for the adversary: ``count + 1`` even slices."""
    return np.linspace(0.0, float(horizon), int(count) + 1)
