"""SafeAerialNav-v0: a UAV flying past two tall cylinders in an urban block (numpy dynamics).

The true dynamics are module-level functions so that ground truth and the true-dynamics
reachability can use them without an env: :func:`wind`, :func:`drag_factor` and :func:`true_step`,
each with the default configuration or a given ``AerialNavConfig`` (a configured env's
``true_step`` is ``true_step(states, actions, env.nav_config)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from safe_nav_envs.base import NavEnv, check_actions, finite_states
from safe_nav_envs.config import PHYSICAL_RANGES, NavConfig
from safe_nav_envs.geometry import AERIAL_GEOMETRY, Ball, Box, Cylinder, NavGeometry

# ---------------------------------------------------------------- the true dynamics
# Horizontal wind growing with altitude (a boundary-layer profile):
# wind(z) = WIND_SPEED * (1 - exp(-z / WIND_SCALE_HEIGHT)) * WIND_DIRECTION, at most 8 cm/s.
WIND_SPEED = 0.08
WIND_SCALE_HEIGHT = 2.0
WIND_DIRECTION = (0.8, -0.6)
MAX_WIND_DIRECTION = 10.0  # the direction multiplies wind_speed: its norm is bounded as the speed is
# Quadratic drag: the achieved airspeed is v * (1 - DRAG * v), 0.9 m/s at the full 1 m/s.
DRAG = 0.1

ACTION_LOW = (0.0, -np.pi, -np.pi / 2)
ACTION_HIGH = (1.0, np.pi, np.pi / 2)


@dataclass(frozen=True)
class AerialNavConfig(NavConfig):
    """Configuration of SafeAerialNav-v0; every field is a ``gym.make`` keyword (see the env docstring).

    The defaults are the paper's task (:data:`~safe_nav_envs.geometry.AERIAL_GEOMETRY`).
    """

    env_id: ClassVar[str] = "SafeAerialNav-v0"

    obstacles: tuple[Cylinder, ...] = AERIAL_GEOMETRY.obstacles
    initial_set: Ball | Box = AERIAL_GEOMETRY.initial_set
    goal: Ball | Box = AERIAL_GEOMETRY.goal
    arena_lo: tuple[float, float, float] = AERIAL_GEOMETRY.arena_lo
    arena_hi: tuple[float, float, float] = AERIAL_GEOMETRY.arena_hi
    robot_radius: float = AERIAL_GEOMETRY.robot_radius
    max_episode_steps: int = AERIAL_GEOMETRY.max_episode_steps
    wind_speed: float = WIND_SPEED
    wind_scale_height: float = WIND_SCALE_HEIGHT
    wind_direction: tuple[float, float] = WIND_DIRECTION
    drag: float = DRAG

    def validate(self) -> None:
        if self.arena_lo[2:] != (0.0,):
            raise ValueError(
                f"arena_lo[2] must be 0.0: the arena's floor is the ground z = 0, got {self.arena_lo}"
            )
        self.check_common((Cylinder,), dim=3, margin=self.robot_radius)
        if not self.wind_speed >= 0.0:
            raise ValueError(f"wind_speed must be non-negative, got {self.wind_speed}")
        if not self.wind_scale_height > 0.0:
            raise ValueError(f"wind_scale_height must be positive (a size), got {self.wind_scale_height}")
        norm = math.hypot(*self.wind_direction)
        top = PHYSICAL_RANGES["wind_speed"][1]
        if not (norm <= MAX_WIND_DIRECTION and self.wind_speed * norm <= top):
            raise ValueError(
                f"wind_direction = {list(self.wind_direction)} (norm {norm:.3g}) is outside its physical "
                f"range: its norm must be at most {MAX_WIND_DIRECTION:g} and wind_speed x norm (the wind's "
                f"strength) at most {top:g} m/s, as wind_speed is bounded; a configuration error")
        if not 0.0 <= self.drag <= 0.5:
            raise ValueError(
                f"drag must lie in [0, 0.5] (the achieved speed v (1 - drag v) grows with v), got {self.drag}"
            )

    def geometry(self) -> NavGeometry:
        return self.geometry_from(AERIAL_GEOMETRY)


DEFAULT_CONFIG = AerialNavConfig()


def wind(z: np.ndarray, config: AerialNavConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Wind velocity (m/s) at altitudes ``z`` ``(...)`` -> ``(..., 3)`` (horizontal)."""
    z = np.maximum(np.asarray(z, dtype=np.float64), 0.0)
    strength = config.wind_speed * (1.0 - np.exp(-z / config.wind_scale_height))
    wx, wy = config.wind_direction
    return np.stack([wx * strength, wy * strength, np.zeros_like(strength)], axis=-1)


def drag_factor(v: np.ndarray, config: AerialNavConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Fraction of the commanded speed ``v`` that is achieved against drag."""
    return 1.0 - config.drag * np.asarray(v, dtype=np.float64)


def true_step(
    states: np.ndarray, actions: np.ndarray, config: AerialNavConfig = DEFAULT_CONFIG
) -> np.ndarray:
    """The true dynamics, batched and without side effects (exactly the env's step map).

    ``next = s + dt * (v (1 - drag v) [cos phi cos psi, cos phi sin psi, sin phi] + wind(z))``,
    then ``z`` is clamped at the ground (``z >= 0``).

    Args:
        states: ``(M, 3)`` (or ``(3,)``) positions ``[x, y, z]``.
        actions: ``(M, 3)`` (or ``(3,)``) actions ``[v, psi, phi]``, clipped into the action box as the
            env does.
        config: the env's configuration (wind and drag); default the paper's.

    Returns:
        ``(M, 3)`` next states (the shape of ``states``).
    """
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1:] != (3,):
        raise ValueError(f"states must have a last axis of size 3, got shape {s.shape}")
    a = check_actions(actions, np.asarray(ACTION_LOW), np.asarray(ACTION_HIGH))
    v, psi, phi = a[..., 0], a[..., 1], a[..., 2]
    speed = v * drag_factor(v, config)
    direction = np.stack([np.cos(phi) * np.cos(psi), np.cos(phi) * np.sin(psi), np.sin(phi)], axis=-1)
    nxt = s + AERIAL_GEOMETRY.dt * (speed[..., None] * direction + wind(s[..., 2], config))
    return AERIAL_GEOMETRY.clamp_states(nxt)


class SafeAerialNavEnv(NavEnv):
    """UAV navigating in 3-D to a goal box past two vertical cylinders (numpy simulation).

    The UAV (a sphere of radius 0.1 m) starts in the cuboid S0 (centre (0, 0, 0), half-extents 0.5,
    clipped at the ground: z in [0, 0.5]) and must reach the goal cuboid (centre (3.8, 4.5, 4.5),
    half-extents 0.5) without touching two cylinders of radius 0.5 and height 6 with base centres
    (2.0, 4.0, 0) and (4.0, 3.0, 0). These are the defaults (the paper's task,
    :data:`safe_nav_envs.geometry.AERIAL_GEOMETRY`); every number can be configured (see Arguments)
    and the configured ones are in ``env.unwrapped.geometry``. The ground is not an obstacle: z is
    clamped at 0.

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
    ``v (1 - drag v)``, drag 0.1 by default) and a horizontal wind growing with altitude
    (``wind_speed (1 - exp(-z / wind_scale_height)) wind_direction``, by default
    ``0.08 (1 - exp(-z / 2)) [0.8, -0.6]`` m/s); one explicit Euler step of length dt, then z is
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
    ``gym.make("SafeAerialNav-v0", render_mode=None, **parameters)``; every parameter is optional and
    defaults to the task above (``AerialNavConfig``; ``env.unwrapped.config`` is the full dict that
    rebuilds the env, ``env.unwrapped.geometry`` the configured geometry). Shapes are
    :mod:`safe_nav_envs.geometry` instances or dicts: ``{"type": "cylinder", "base_center":
    [x, y, z0], "radius": r, "height": h}``, ``{"type": "box", "center": [x, y, z], "half_extents":
    [hx, hy, hz]}``, ``{"type": "ball", "center": [x, y, z], "radius": r}``.

    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"``.
    - ``obstacles``: list of vertical cylinders (at least one); default radius 0.5, height 6, base
      centres (2.0, 4.0, 0) and (4.0, 3.0, 0).
    - ``initial_set``: S0, a 3-D box or ball inside the arena, clear of every obstacle inflated by
      the UAV radius; default the box centre (0, 0, 0.25), half-extents (0.5, 0.5, 0.25).
    - ``goal``: a 3-D box or ball inside the arena, clear of the inflated obstacles; default the box
      centre (3.8, 4.5, 4.5), half-extents 0.5.
    - ``arena_lo``, ``arena_hi``: ``[x, y, z]`` corners of the arena, ``arena_lo[2]`` = 0 (the
      ground); default (-1.5, -1.5, 0), (6.0, 6.0, 7.0).
    - ``robot_radius``: the UAV's radius in m (> 0); default 0.1.
    - ``max_episode_steps``: the time limit (gym.make's ``TimeLimit``, and
      ``geometry.max_episode_steps``); default 100.
    - ``wind_speed``: the wind's asymptotic strength in m/s (>= 0); default 0.08.
    - ``wind_scale_height``: altitude scale of its profile ``1 - exp(-z / h)`` in m (> 0); default 2.0.
    - ``wind_direction``: ``[wx, wy]`` multiplying the strength (not normalised); default (0.8, -0.6).
    - ``drag``: achieved speed ``v (1 - drag v)``, drag in [0, 0.5]; default 0.1.

    An unknown parameter or an invalid value (NaN, a negative size, S0 outside the arena, S0 or the
    goal overlapping an inflated obstacle, ...) raises ``ValueError`` naming it.

    ## Version history
    - v0: initial version; later without a version bump (the defaults are unchanged): every
      parameter configurable, the terminal state absorbing.
    """

    config_class = AerialNavConfig
    action_low = ACTION_LOW
    action_high = ACTION_HIGH
    action_names = ("v", "psi", "phi")
    angle_action_dims = (1, 2)

    def _simulate(self, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, bool | None]:
        return self.true_step(state, action), None  # the geometry decides collisions

    def true_step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The true dynamics, batched: ``(M, 3), (M, 3) -> (M, 3)``; see :func:`true_step`."""
        return true_step(finite_states(states, self.geometry.dim), actions, self.nav_config)
