"""What the two safe-start wrappers (``VerifiedPolicy`` and ``SafetyShield``) share: seeding the env's
generator at reset, drawing a start from the verified part of S0, and checking that a report was made
for this env (and policy or model).
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

REJECTION_TRIES = 256  # S0 samples tried per reset before falling back to the grid nodes of the safe set

__all__ = ["REJECTION_TRIES", "draw_start", "first_mismatch", "seed_env"]


def seed_env(env: gym.Env, seed: int | None) -> None:
    """Seed the env's generator as ``Env.reset(seed=...)`` does, without a reset (None: leave it)."""
    if seed is not None:
        env.unwrapped.np_random, _ = gym.utils.seeding.np_random(seed)


def draw_start(rng: np.random.Generator, geometry, accept: Callable[[np.ndarray], np.ndarray],
               nodes: Callable[[], np.ndarray], empty: Callable[[], Exception]) -> np.ndarray:
    """A start in S0 that ``accept`` holds safe: the first of ``REJECTION_TRIES`` S0 samples it accepts,
    else a uniform pick among ``nodes()`` (the safe set's grid nodes); ``empty()`` is raised when there
    are none."""
    candidates = geometry.initial_set.sample(rng, REJECTION_TRIES)
    ok = np.flatnonzero(np.asarray(accept(candidates)))
    if ok.size:
        return np.asarray(candidates[ok[0]], dtype=np.float64)
    fallback = nodes()
    if len(fallback) == 0:
        raise empty()
    return fallback[rng.integers(len(fallback))].copy()


def first_mismatch(stored: dict[str, str], mine: dict[str, str], keys: tuple[str, ...],
                   missing_differs: bool = False) -> str | None:
    """The first of ``keys`` whose fingerprint the report stores and that differs from this env's,
    policy's or model's (``verifier.fingerprint``); one this side lacks differs when ``missing_differs``.
    None when they agree."""
    for key in keys:
        if key in stored and (key in mine or missing_differs) and stored[key] != mine.get(key):
            return key
    return None
