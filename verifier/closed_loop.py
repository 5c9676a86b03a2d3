"""The closed-loop vector field F(s) = f(s, pi(s)) / dt and its disturbance box, on grid points.

A learnt model ``f_theta`` predicts one env step, ``Delta s = f_theta(s, a)``, so the continuous-time field
whose reachable tubes the solver computes is ``F(s) = f_theta(s, pi(s)) / dt``; a per-step modelling-error
bound ``d`` (|true Delta s - f_theta| <= d per dimension) becomes the disturbance box ``delta = d / dt``.
The policy and the model do not change with time, so F is evaluated ONCE per grid point, with one batched
pass of both networks; nothing of the networks runs inside the solver's time loop.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from training.interfaces import DynamicsModel, StatePolicy

TrueStep = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _checked(name: str, array: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    out = np.asarray(array, dtype=np.float64)
    if out.shape != shape:
        raise ValueError(f"{name} returned shape {out.shape}, expected {shape}")
    bad = ~np.isfinite(out)
    if bad.any():
        first = np.argwhere(bad)[0]
        raise ValueError(f"{name} returned {int(bad.sum())} non-finite values (first at row {first[0]})")
    return out


def policy_actions(policy: StatePolicy, states: np.ndarray, action_dim: int | None = None) -> np.ndarray:
    """``pi(states)`` as a checked float64 array of shape (M, m)."""
    actions = np.asarray(policy(states), dtype=np.float64)
    m = actions.shape[-1] if action_dim is None else action_dim
    return _checked("policy", actions, (len(states), m))


def learnt_field(states: np.ndarray, model: DynamicsModel, policy: StatePolicy) -> np.ndarray:
    """F(s) = f_theta(s, pi(s)) / dt for an (M, n) batch of states."""
    states = np.asarray(states, dtype=np.float64)
    actions = policy_actions(policy, states)
    delta = _checked("model.predict", model.predict(states, actions), states.shape)
    return delta / float(model.dt)


def true_field(states: np.ndarray, true_step: TrueStep, policy: StatePolicy, dt: float) -> np.ndarray:
    """F_true(s) = (true_step(s, pi(s)) - s) / dt: the simulator's one-step map as a field."""
    states = np.asarray(states, dtype=np.float64)
    actions = policy_actions(policy, states)
    nxt = _checked("true_step", true_step(states, actions), states.shape)
    return (nxt - states) / float(dt)


def disturbance_from_bound(bound: np.ndarray, dt: float) -> np.ndarray:
    """delta = d / dt: a per-step error bound as a continuous-time disturbance box half-width."""
    d = np.asarray(bound, dtype=np.float64).reshape(-1)
    if np.any(~np.isfinite(d)) or np.any(d < 0):
        raise ValueError(f"error bound must be finite and non-negative, got {d}")
    return d / float(dt)
