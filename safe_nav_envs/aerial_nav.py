"""SafeAerialNav-v0: a UAV flying past two tall cylinders in an urban block (numpy dynamics).

The true dynamics are module-level functions so that ground truth and the true-dynamics
reachability can use them without an env: :func:`wind`, :func:`drag_factor` and :func:`true_step`.
"""

from __future__ import annotations

import numpy as np

from safe_nav_envs.base import NavEnv, check_actions
from safe_nav_envs.geometry import AERIAL_GEOMETRY

# ---------------------------------------------------------------- the true dynamics
# Horizontal wind growing with altitude (a boundary-layer profile):
# wind(z) = WIND_SPEED * (1 - exp(-z / WIND_SCALE_HEIGHT)) * WIND_DIRECTION, at most 8 cm/s.
WIND_SPEED = 0.08
WIND_SCALE_HEIGHT = 2.0
WIND_DIRECTION = (0.8, -0.6)
# Quadratic drag: the achieved airspeed is v * (1 - DRAG * v), 0.9 m/s at the full 1 m/s.
DRAG = 0.1

ACTION_LOW = (0.0, -np.pi, -np.pi / 2)
ACTION_HIGH = (1.0, np.pi, np.pi / 2)


def wind(z: np.ndarray) -> np.ndarray:
    """Wind velocity (m/s) at altitudes ``z`` ``(...)`` -> ``(..., 3)`` (horizontal)."""
    z = np.maximum(np.asarray(z, dtype=np.float64), 0.0)
    strength = WIND_SPEED * (1.0 - np.exp(-z / WIND_SCALE_HEIGHT))
    wx, wy = WIND_DIRECTION
    return np.stack([wx * strength, wy * strength, np.zeros_like(strength)], axis=-1)


def drag_factor(v: np.ndarray) -> np.ndarray:
    """Fraction of the commanded speed ``v`` that is achieved against drag."""
    return 1.0 - DRAG * np.asarray(v, dtype=np.float64)


def true_step(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The true dynamics, batched and without side effects (exactly the env's step map).

    ``next = s + dt * (v (1 - DRAG v) [cos phi cos psi, cos phi sin psi, sin phi] + wind(z))``,
    then ``z`` is clamped at the ground (``z >= 0``).

    Args:
        states: ``(M, 3)`` (or ``(3,)``) positions ``[x, y, z]``.
        actions: ``(M, 3)`` (or ``(3,)``) actions ``[v, psi, phi]``, clipped into the action box as the
            env does.

    Returns:
        ``(M, 3)`` next states (the shape of ``states``).
    """
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1:] != (3,):
        raise ValueError(f"states must have a last axis of size 3, got shape {s.shape}")
    a = check_actions(actions, np.asarray(ACTION_LOW), np.asarray(ACTION_HIGH))
    v, psi, phi = a[..., 0], a[..., 1], a[..., 2]
    speed = v * drag_factor(v)
    direction = np.stack([np.cos(phi) * np.cos(psi), np.cos(phi) * np.sin(psi), np.sin(phi)], axis=-1)
    nxt = s + AERIAL_GEOMETRY.dt * (speed[..., None] * direction + wind(s[..., 2]))
    return AERIAL_GEOMETRY.clamp_states(nxt)


class SafeAerialNavEnv(NavEnv):
    """UAV navigating in 3-D to a goal box past two vertical cylinders (numpy simulation).

    The UAV (a sphere of radius 0.1 m) starts in the cuboid S0 (centre (0, 0, 0), half-extents 0.5,
    clipped at the ground: z in [0, 0.5]) and must reach the goal cuboid (centre (3.8, 4.5, 4.5),
    half-extents 0.5) without touching two cylinders of radius 0.5 and height 6 with base centres
    (2.0, 4.0, 0) and (4.0, 3.0, 0). All numbers are in ``env.unwrapped.geometry``
    (:data:`safe_nav_envs.geometry.AERIAL_GEOMETRY`). The ground is not an obstacle: z is clamped at 0.

    ## Observation space
    ``Box(float32, shape (3,))``: the state ``[x, y, z]`` (m). The arena is x in [-1.5, 6.0],
    y in [-1.5, 6.0], z in [0, 7.0]; the box is the arena widened by ``OBSERVATION_MARGIN`` (0.5 m)
    except at the ground, so that the state of the step that leaves the arena still lies in it.

    ## Action space
    ``Box(float32, shape (3,))``: ``[v, psi, phi]``, speed v in [0, 1] m/s, heading psi in
    [-pi, pi], pitch phi in [-pi/2, pi/2]. An action outside the box is clipped into it; a NaN or
    infinite action raises ``ValueError``.

    ## Dynamics
    Time step dt = 0.1 s. Nominal kinematics ``xdot = v cos phi cos psi``, ``ydot = v cos phi sin psi``,
    ``zdot = v sin phi``, plus effects a nominal model does not have: quadratic drag (achieved speed
    ``v (1 - 0.1 v)``) and a horizontal wind growing with altitude
    (``0.08 (1 - exp(-z / 2)) [0.8, -0.6]`` m/s); one explicit Euler step of length dt, then z is
    clamped at 0. The step map is exactly ``env.unwrapped.true_step``.

    ## Reward
    From :func:`safe_nav_envs.task.step_outcome`: 10 per metre of progress towards the goal, +20 on
    reaching it, -20 on a collision (the state inside a cylinder inflated by the UAV radius), -20 on
    leaving the arena.

    ## Episode end
    ``terminated`` on a collision, on reaching the goal or on leaving the arena; ``truncated`` only by
    the ``TimeLimit`` of ``gym.make`` (``max_episode_steps`` = 100).
    The terminal state is absorbing: a ``step`` after ``terminated=True`` without a ``reset`` returns
    the same observation, reward 0.0, ``terminated=True`` and the terminal step's info flags, with
    ``cost`` 0.0 and ``cost_episode`` unchanged (no new cost); the action is still validated.

    ## Info
    ``cost`` (1.0 on the collision step, else 0.0), ``cost_episode`` (cumulative), ``collision``,
    ``is_success``, ``out_of_arena``.

    ## Starting state
    Uniform in S0 (from ``self.np_random``), or exactly ``options["initial_state"]`` (validated).

    ## Arguments
    ``gym.make("SafeAerialNav-v0", render_mode=None | "rgb_array" | "human")``.

    ## Version history
    - v0: initial version.
    """

    geometry = AERIAL_GEOMETRY
    action_low = ACTION_LOW
    action_high = ACTION_HIGH
    action_names = ("v", "psi", "phi")

    def _simulate(self, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, bool | None]:
        return true_step(state, action), None  # the geometry decides collisions

    def true_step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The true dynamics, batched: ``(M, 3), (M, 3) -> (M, 3)``; see :func:`true_step`."""
        return true_step(states, actions)
