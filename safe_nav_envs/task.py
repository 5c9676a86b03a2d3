"""Task logic shared by the simulated envs and any learnt-model env: reward, termination, cost.

Everything here is a pure, vectorised function of states and the task's ``NavGeometry``, so that an
env that steps a learnt model instead of the simulator gives exactly the same reward and termination.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from safe_nav_envs.geometry import NavGeometry

PROGRESS_SCALE = 10.0  # reward per metre of progress towards the goal (<= 1 per step at full speed)
GOAL_BONUS = 20.0  # reward on the step that reaches the goal
COLLISION_PENALTY = 20.0  # subtracted on the step that touches an obstacle
OUT_OF_ARENA_PENALTY = 20.0  # subtracted on the step that leaves the arena


@dataclass(frozen=True)
class StepOutcome:
    """Per-transition outcome, arrays of shape ``(M,)``."""

    reward: np.ndarray
    terminated: np.ndarray
    collision: np.ndarray
    success: np.ndarray
    out_of_arena: np.ndarray


def step_outcome(
    geometry: NavGeometry,
    states: np.ndarray,
    next_states: np.ndarray,
    collision: np.ndarray | None = None,
) -> StepOutcome:
    """Reward and termination of the transitions ``states -> next_states``.

    reward = PROGRESS_SCALE * (d_goal(s) - d_goal(s')) + GOAL_BONUS [s' in goal]
             - COLLISION_PENALTY [collision] - OUT_OF_ARENA_PENALTY [s' outside the arena]

    ``collision`` defaults to ``next_state in C`` (the inflated obstacles); a simulator that detects
    contacts itself may pass its own flags. A collision takes precedence over reaching the goal.
    """
    s = np.atleast_2d(np.asarray(states, dtype=np.float64))
    s_next = np.atleast_2d(np.asarray(next_states, dtype=np.float64))
    if collision is None:
        collision = geometry.in_collision(s_next)
    collision = np.asarray(collision, dtype=bool).reshape(-1)
    out = ~geometry.in_arena(s_next)
    success = geometry.in_goal(s_next) & ~collision & ~out
    progress = np.maximum(geometry.sdf_goal(s), 0.0) - np.maximum(geometry.sdf_goal(s_next), 0.0)
    reward = (
        PROGRESS_SCALE * progress
        + GOAL_BONUS * success
        - COLLISION_PENALTY * collision
        - OUT_OF_ARENA_PENALTY * (out & ~collision)
    )
    return StepOutcome(
        reward=reward,
        terminated=collision | success | out,
        collision=collision,
        success=success,
        out_of_arena=out,
    )


def step_info(outcome: StepOutcome, cost_episode: float, index: int = 0) -> dict[str, Any]:
    """The ``info`` dict of transition ``index`` of ``outcome``, in plain Python types.

    ``cost`` is 1.0 on the step that touches an obstacle, else 0.0 (the Safety-Gymnasium convention);
    ``cost_episode`` is the episode's cost so far, this step included (the caller keeps the sum).
    """
    hit = bool(outcome.collision[index])
    return {
        "cost": 1.0 if hit else 0.0,
        "cost_episode": float(cost_episode),
        "collision": hit,
        "is_success": bool(outcome.success[index]),
        "out_of_arena": bool(outcome.out_of_arena[index]),
    }
