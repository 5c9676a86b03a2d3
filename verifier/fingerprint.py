"""Fingerprints that bind a safety report to what it verified: the policy, the model, the bound, the env.

A report is evidence about one closed loop. Its fingerprints let :class:`~verifier.wrapper.VerifiedPolicy`
refuse a policy or an env the report was not made for (a policy of another checkpoint, another
obstacle layout). The policy and model fingerprints are *behavioural*: a SHA-256 of their outputs
(float32-rounded) on a fixed probe set of states (and actions) drawn with a fixed seed over the arena.
So they work for any callable, trained with SB3 or written by hand, without reading its internals, and
two controllers share a fingerprint only if they act identically on every probe state.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np

from safe_nav_envs.geometry import NavGeometry

PROBE_SEED = 20261214
PROBE_STATES = 512


def _digest(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=np.float32))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def probe_states(geometry: NavGeometry) -> np.ndarray:
    """The fixed probe states: uniform over the arena plus samples of S0, ``(PROBE_STATES, n)``."""
    rng = np.random.default_rng(PROBE_SEED)
    lo, hi = np.asarray(geometry.arena_lo, float), np.asarray(geometry.arena_hi, float)
    box = lo + (hi - lo) * rng.random((PROBE_STATES // 2, geometry.dim))
    s0 = geometry.initial_set.sample(rng, PROBE_STATES - len(box))
    return geometry.wrap_states(geometry.clamp_states(np.concatenate([box, s0])))


def policy_fingerprint(policy: Any, geometry: NavGeometry) -> str:
    """SHA-256 (16 hex digits) of the policy's raw actions on the probe states."""
    if policy is None or not callable(policy):
        raise TypeError(f"a policy must be a callable (M, n) -> (M, m), got {type(policy).__name__}")
    return _digest(np.asarray(policy(probe_states(geometry)), dtype=np.float64))


def model_fingerprint(model: Any, geometry: NavGeometry, actions: np.ndarray) -> str:
    """SHA-256 of ``dt`` and the model's predictions on the probe states and the given probe actions."""
    states = probe_states(geometry)
    a = np.asarray(actions, dtype=np.float64)
    return _digest(np.array([float(model.dt)]), np.asarray(model.predict(states, a), dtype=np.float64))


def probe_actions(low: np.ndarray, high: np.ndarray, count: int = PROBE_STATES) -> np.ndarray:
    """Fixed probe actions uniform in the action box ``[low, high]``."""
    rng = np.random.default_rng(PROBE_SEED + 1)
    low, high = np.asarray(low, float), np.asarray(high, float)
    return low + (high - low) * rng.random((count, low.size))


def bound_fingerprint(values: Any, kind: str) -> str:
    """SHA-256 of the bound's kind and values (constant ``d`` or ``d`` at the probe pairs)."""
    payload = kind + json.dumps(np.asarray(values, float).round(12).tolist())
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def env_fingerprint(geometry: NavGeometry) -> str:
    """SHA-256 of the geometry, every field (S0, goal, obstacles, arena, radius, dt, bounds)."""
    return hashlib.sha256(repr(geometry).encode()).hexdigest()[:16]


def env_config_fingerprint(action_low: Any, action_high: Any, config: Any) -> str:
    """SHA-256 of what the geometry does not hold: the action box and the env's configuration."""
    payload = repr(np.asarray(action_low, float).tolist()) + repr(np.asarray(action_high, float).tolist())
    payload += json.dumps(config, sort_keys=True, default=repr)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]
