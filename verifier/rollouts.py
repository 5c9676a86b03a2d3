"""Batched rollouts of the augmented learnt closed loop, ``s_{k+1} = clamp(s_k + f(s_k, a_k) + e_k)``.

The disturbance is parametrised by ``u_k`` in ``[-1, 1]^n`` scaled by the local bound,
``e_k = u_k * d(s_k, a_k)``, so that every rollout stays within the bound by construction, whatever
the search does with ``u``. One :class:`Rollouts` holds whole trajectories over the horizon; episode
ends (goal reached, arena left) are applied afterwards, so the same trajectories serve the
counterexample search (which respects episode ends, as the real env does) and the FRT self-check
(which follows the tube for the whole horizon inside the arena).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from safe_nav_envs.geometry import NavGeometry
from verifier.closed_loop import ClosedLoop


@dataclass
class Rollouts:
    """Trajectories of B rollouts over K steps: ``states (B, K+1, n)``, ``disturbance (B, K, n)``.

    ``collision_step[b]`` is the first step k >= 1 with ``s_k`` in C while the episode still runs (it
    ends at the goal or on leaving the arena, as an env episode does), else -1; ``obstacle[b]`` the
    obstacle hit (numbered from 1), else 0; ``min_distance[b]`` the smallest signed distance to C over
    the episode (negative: inside C).
    """

    states: np.ndarray
    disturbance: np.ndarray
    collision_step: np.ndarray
    obstacle: np.ndarray
    min_distance: np.ndarray
    in_arena_until: np.ndarray  # first step outside the arena (K + 1 if never)
    episode_end: np.ndarray  # the step that ends the episode (collision, goal, arena left), else K
    horizon_distance: np.ndarray  # the smallest signed distance to C over the whole horizon in the arena

    @property
    def collides(self) -> np.ndarray:
        return self.collision_step >= 0

    def __len__(self) -> int:
        return len(self.states)

    def take(self, rows: np.ndarray) -> Rollouts:
        """The rollouts ``rows`` (an index array or a boolean mask)."""
        return Rollouts(*(getattr(self, f)[rows] for f in self.__dataclass_fields__))

    @staticmethod
    def concatenate(parts: list[Rollouts]) -> Rollouts:
        """One ``Rollouts`` of the rows of ``parts``, in order (all over the same number of steps)."""
        return Rollouts(*(np.concatenate([getattr(p, f) for p in parts], axis=0)
                          for f in Rollouts.__dataclass_fields__))


# The disturbance signs of step k as a function of the states and the executed actions: (k, s, a) -> u_k.
SignPolicy = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


def rollout(
    loop: ClosedLoop,
    geometry: NavGeometry,
    starts: np.ndarray,
    signs: np.ndarray | SignPolicy | None,
    steps: int,
) -> Rollouts:
    """Roll the closed loop out from ``starts (B, n)`` with disturbance signs ``(B, steps, n)``, a feedback
    ``signs(k, s_k, a_k) -> (B, n)`` (the value function's own adversary) or none;
    ``e_k = u_k d(s_k, a_k)``."""
    starts = np.asarray(starts, dtype=np.float64)
    b, n = starts.shape
    states = np.empty((b, steps + 1, n))
    dist = np.zeros((b, steps, n))
    states[:, 0] = starts
    s = starts
    for k in range(steps):
        a = loop.actions(s)
        if signs is not None:
            u = signs(k, s, a) if callable(signs) else signs[:, k]
            dist[:, k] = np.clip(u, -1.0, 1.0) * loop.bound_at(s, a)
        s = loop.settle(loop.nominal_next(s, a) + dist[:, k])
        states[:, k + 1] = s
    return label(geometry, states, dist)


def label(geometry: NavGeometry, states: np.ndarray, dist: np.ndarray) -> Rollouts:
    """Episode ends, collisions and closest approach of trajectories ``states (B, K+1, n)``."""
    b, k1, n = states.shape
    flat = states.reshape(-1, n)
    sd = np.stack([geometry.sdf_obstacle(flat, i).reshape(b, k1) for i in range(len(geometry.obstacles))])
    sd_c = sd.min(axis=0)
    hit = sd_c <= 0.0
    hit[:, 0] = False  # S0 does not meet C; a start inside C is not a rollout's collision
    goal = geometry.in_goal(flat).reshape(b, k1)
    out = ~geometry.in_arena(flat).reshape(b, k1)
    ended = (goal | out) & ~hit  # a step that ends the episode without touching C
    big = k1 + 1
    first_hit = np.where(hit.any(axis=1), hit.argmax(axis=1), big)
    first_end = np.where(ended.any(axis=1), ended.argmax(axis=1), big)
    collides = first_hit < first_end
    collision_step = np.where(collides, first_hit, -1)
    rows = np.arange(b)
    obstacle = np.where(collides, sd[:, rows, np.minimum(first_hit, k1 - 1)].argmin(axis=0) + 1, 0)
    last = np.minimum(first_end, k1 - 1)  # closest approach up to the episode's last step
    mask = np.arange(k1)[None, :] <= last[:, None]
    min_distance = np.where(mask, sd_c, np.inf).min(axis=1)
    in_arena_until = np.where(out.any(axis=1), out.argmax(axis=1), k1)
    episode_end = np.minimum(np.minimum(first_hit, first_end), k1 - 1)
    in_arena = np.arange(k1)[None, :] < in_arena_until[:, None]
    horizon_distance = np.where(in_arena, sd_c, np.inf).min(axis=1)
    return Rollouts(states, dist, collision_step, obstacle, min_distance, in_arena_until, episode_end,
                    horizon_distance)


def corner_signs(n: int, steps: int, rng: np.random.Generator, random: int = 2, switching: int = 2) -> list:
    """Named disturbance sign sequences ``(steps, n)``: nominal (zero), every constant corner of the box,
    ``random`` corner-per-step sequences and ``switching`` bang-bang ones (a corner held, switched at
    three random times)."""
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T
    out: list[tuple[str, np.ndarray]] = [("nominal", np.zeros((steps, n)))]
    out += [("corner-constant", np.repeat(c[None], steps, axis=0)) for c in corners]
    out += [("corner-random", rng.choice([-1.0, 1.0], size=(steps, n))) for _ in range(random)]
    for _ in range(switching):
        seq = np.empty((steps, n))
        cuts = np.sort(rng.choice(np.arange(1, steps), size=min(3, steps - 1), replace=False))
        for piece in np.split(np.arange(steps), cuts):
            seq[piece] = corners[rng.integers(len(corners))]
        out.append(("switching", seq))
    return out
