"""The closed-loop vector field F(s) = f(s, pi(s)) / dt and its disturbance box, on grid points.

A learnt model ``f_theta`` predicts one env step, ``Delta s = f_theta(s, a)``, so the continuous-time field
whose reachable tubes the solver computes is ``F(s) = f_theta(s, pi(s)) / dt``; a per-step modelling-error
bound ``d`` (|true Delta s - f_theta| <= d per dimension) becomes the disturbance box ``delta = d / dt``.
The policy and the model do not change with time, so F is evaluated ONCE per grid point, with one batched
pass of both networks; nothing of the networks runs inside the solver's time loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from safe_nav_core.interfaces import DynamicsModel, StatePolicy

TrueStep = Callable[[np.ndarray, np.ndarray], np.ndarray]
ActionMap = Callable[[np.ndarray], np.ndarray]
StateMap = Callable[[np.ndarray], np.ndarray]
BoundMap = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _checked(
    name: str, array: np.ndarray, shape: tuple[int, ...], states: np.ndarray | None = None
) -> np.ndarray:
    out = np.asarray(array, dtype=np.float64)
    if out.shape != shape:
        raise ValueError(f"{name} returned shape {out.shape}, expected {shape}")
    bad = ~np.isfinite(out)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        where = "" if states is None else f", at state {np.round(states[row], 6).tolist()}"
        raise ValueError(
            f"{name} returned {int(bad.any(axis=-1).sum())} non-finite rows (NaN/Inf); the first is row {row}"
            f"{where}"
        )
    return out


def policy_actions(policy: StatePolicy, states: np.ndarray, action_dim: int | None = None) -> np.ndarray:
    """``pi(states)`` as a checked float64 array of shape (M, m)."""
    actions = np.asarray(policy(states), dtype=np.float64)
    if actions.ndim != 2 or actions.shape[0] != len(states):  # (M,), or (m, M): not a row per state
        m_text = "m" if action_dim is None else str(action_dim)
        hint = (" (its transpose: return actions of shape (states, action size))"
                if actions.ndim == 2 and actions.shape[1] == len(states) else "")
        raise ValueError(f"policy returned shape {actions.shape} for {len(states)} states, expected "
                         f"({len(states)}, {m_text}): one action row per state{hint}")
    m = actions.shape[-1] if action_dim is None else action_dim
    return _checked("policy", actions, (len(states), m), states)


def disturbance_from_bound(bound: np.ndarray, dt: float) -> np.ndarray:
    """delta = d / dt: a per-step error bound as a continuous-time disturbance box half-width."""
    d = np.asarray(bound, dtype=np.float64).reshape(-1)
    if np.any(~np.isfinite(d)) or np.any(d < 0):
        raise ValueError(f"error bound must be finite and non-negative, got {d}")
    return d / float(dt)


@dataclass(frozen=True)
class ClosedLoop:
    """The augmented learnt closed loop as the env executes it, one env step at a time.

    ``step(s, e) = clamp(s + f_theta(s, a) + e)`` with ``a = process(pi(s))``: ``process`` is the env's
    own action processing (clipping into the action box, ``NavEnv.process_actions``) and ``clamp`` its
    hard state constraints (``NavGeometry.clamp_states``, the ground of the aerial task). The verifier's
    field, its rollouts and its counterexample search all go through this one object, so that the
    verified system is the executed one. ``bound(s, a)`` gives the per-step error bound d, ``(M, n)``.
    """

    model: DynamicsModel
    policy: StatePolicy
    bound: BoundMap
    process: ActionMap | None = None
    clamp: StateMap | None = None
    action_low: np.ndarray | None = None  # the action box ``process`` clips into, when known
    action_high: np.ndarray | None = None
    state_lo: np.ndarray | None = None  # the hard state bounds ``clamp`` clamps at, when known
    state_hi: np.ndarray | None = None
    wrap: StateMap | None = None  # wraps periodic state dimensions (a heading) into their period

    @property
    def dt(self) -> float:
        return float(self.model.dt)

    def actions(self, states: np.ndarray) -> np.ndarray:
        """The executed actions ``process(pi(s))``, checked: ``(M, n) -> (M, m)``."""
        a = policy_actions(self.policy, states)
        if self.process is not None:
            a = np.asarray(self.process(a), dtype=np.float64)
        return a

    def nominal_next(self, states: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        """``s + f_theta(s, a)`` before the clamp (no disturbance)."""
        states = np.asarray(states, dtype=np.float64)
        a = self.actions(states) if actions is None else actions
        return states + _checked("model.predict", self.model.predict(states, a), states.shape, states)

    def step(self, states: np.ndarray, disturbance: np.ndarray | None = None) -> np.ndarray:
        """One augmented step ``clamp(s + f_theta(s, a) + e)`` for ``(M, n)`` states and disturbances."""
        nxt = self.nominal_next(states)
        if disturbance is not None:
            nxt = nxt + disturbance
        return self.settle(nxt)

    def settle(self, states: np.ndarray) -> np.ndarray:
        """The env's state processing after a step: the hard-bound clamp, then the periodic wrap."""
        out = states if self.clamp is None else np.asarray(self.clamp(states), dtype=np.float64)
        return out if self.wrap is None else np.asarray(self.wrap(out), dtype=np.float64)

    def field(self, states: np.ndarray) -> np.ndarray:
        """F(s) = (clamp(s + f_theta(s, a)) - s) / dt: the executed step as a continuous-time field (the
        difference taken before any periodic wrap, so a heading crossing +-pi does not jump)."""
        states = np.asarray(states, dtype=np.float64)
        nxt = self.nominal_next(states)
        nxt = nxt if self.clamp is None else np.asarray(self.clamp(nxt), dtype=np.float64)
        return (nxt - states) / self.dt

    def bound_at(self, states: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
        """The error bound d at each ``(s, process(pi(s)))``, ``(M, n)``, checked finite and >= 0."""
        states = np.asarray(states, dtype=np.float64)
        a = self.actions(states) if actions is None else actions
        d = np.broadcast_to(np.asarray(self.bound(states, a), dtype=np.float64), states.shape)
        if np.any(~np.isfinite(d)) or np.any(d < 0):
            raise ValueError("the error bound must be finite and non-negative at every state")
        return np.array(d)


def periodic_difference(a: np.ndarray, b: np.ndarray, periodic_dims, lo, hi) -> np.ndarray:
    """``a - b`` with each periodic dimension wrapped into ``[-period/2, period/2)``."""
    d = np.array(a, dtype=np.float64) - b
    for i in periodic_dims:
        period = float(hi[i]) - float(lo[i])
        d[..., i] = np.mod(d[..., i] + period / 2, period) - period / 2
    return d
