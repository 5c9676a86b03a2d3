"""SafeLandNav-v0: a ground robot among two boxes, simulated with pymunk.

The true dynamics (unknown to the agent) are module-level functions so that ground truth and the
true-dynamics reachability can use them without an env: :func:`friction`, :func:`drift` and
:func:`true_step`, each with the default configuration or a given ``LandNavConfig`` (a configured
env's ``true_step`` is ``true_step(states, actions, env.nav_config)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pymunk

from safe_nav_envs.base import NavEnv, check_actions, finite_states
from safe_nav_envs.config import NavConfig
from safe_nav_envs.geometry import LAND_GEOMETRY, Ball, Box, NavGeometry

# ---------------------------------------------------------------- the true dynamics (free space)
# A low-grip patch of floor: the achieved speed is scaled by 1 - FRICTION_DEPTH * exp(-|s - c|^2 / 2w^2),
# down to 0.65 at its centre, which lies in the gap between the two obstacles on the way to the goal.
FRICTION_PATCH_CENTER = (3.0, 3.3)
FRICTION_PATCH_WIDTH = 0.7
FRICTION_DEPTH = 0.35
# A gentle drift field, at most DRIFT_SPEED (4 cm/s) per component:
# drift(x, y) = DRIFT_SPEED * [sin(0.7 y + 0.5), cos(0.6 x - 0.3)].
DRIFT_SPEED = 0.04

ACTION_LOW = (0.0, -np.pi)
ACTION_HIGH = (1.0, np.pi)

# ---------------------------------------------------------------- pymunk settings (metre scale)
SUBSTEPS = 5
COLLISION_SLOP = 1e-3  # metres of allowed overlap; pymunk's default 0.1 is pixel-scale
SOLVER_ITERATIONS = 10
SOLVER_MODE = pymunk.SolverMode.BASELINE  # set explicitly: pymunk may change its default
ROBOT_MASS = 1.0
_ROBOT, _OBSTACLE = 1, 2  # collision types


@dataclass(frozen=True)
class LandNavConfig(NavConfig):
    """Configuration of SafeLandNav-v0; every field is a ``gym.make`` keyword (see the env docstring).

    The defaults are the paper's task (:data:`~safe_nav_envs.geometry.LAND_GEOMETRY`).
    """

    env_id: ClassVar[str] = "SafeLandNav-v0"

    obstacles: tuple[Box, ...] = LAND_GEOMETRY.obstacles
    initial_set: Ball | Box = LAND_GEOMETRY.initial_set
    goal: Ball | Box = LAND_GEOMETRY.goal
    arena_lo: tuple[float, float] = LAND_GEOMETRY.arena_lo
    arena_hi: tuple[float, float] = LAND_GEOMETRY.arena_hi
    robot_radius: float = LAND_GEOMETRY.robot_radius
    max_episode_steps: int = LAND_GEOMETRY.max_episode_steps
    friction_patch_center: tuple[float, float] = FRICTION_PATCH_CENTER
    friction_patch_width: float = FRICTION_PATCH_WIDTH
    friction_depth: float = FRICTION_DEPTH
    drift_speed: float = DRIFT_SPEED

    def validate(self) -> None:
        self.check_common((Box,), dim=2, margin=self.robot_radius)
        if not self.friction_patch_width > 0.0:
            raise ValueError(
                f"friction_patch_width must be positive (a size), got {self.friction_patch_width}"
            )
        if not 0.0 <= self.friction_depth < 1.0:
            raise ValueError(
                "friction_depth must lie in [0, 1) (the speed scale 1 - depth stays positive), "
                f"got {self.friction_depth}"
            )
        if not self.drift_speed >= 0.0:
            raise ValueError(f"drift_speed must be non-negative, got {self.drift_speed}")

    def geometry(self) -> NavGeometry:
        return self.geometry_from(LAND_GEOMETRY)


DEFAULT_CONFIG = LandNavConfig()


def friction(states: np.ndarray, config: LandNavConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Speed scale of the floor at ``states`` ``(..., 2)`` -> ``(...)``, in [1 - depth, 1]
    ([0.65, 1] by default); ``states`` may carry further dimensions after (x, y) (a heading)."""
    s = np.asarray(states, dtype=np.float64)[..., :2]
    r2 = np.sum((s - np.asarray(config.friction_patch_center)) ** 2, axis=-1)
    return 1.0 - config.friction_depth * np.exp(-r2 / (2.0 * config.friction_patch_width**2))


def drift(states: np.ndarray, config: LandNavConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Drift velocity (m/s) at ``states`` ``(..., 2)`` -> ``(..., 2)``:
    ``drift_speed * [sin(0.7 y + 0.5), cos(0.6 x - 0.3)]``."""
    s = np.asarray(states, dtype=np.float64)
    return config.drift_speed * np.stack(
        [np.sin(0.7 * s[..., 1] + 0.5), np.cos(0.6 * s[..., 0] - 0.3)], axis=-1
    )


def planar_velocity(
    states: np.ndarray, speed: np.ndarray, heading: np.ndarray, config: LandNavConfig = DEFAULT_CONFIG
) -> np.ndarray:
    """``friction(s) * speed * [cos heading, sin heading] + drift(s)``: the floor's velocity map."""
    direction = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    return (friction(states, config) * speed)[..., None] * direction + drift(states, config)


def commanded_velocity(
    states: np.ndarray, actions: np.ndarray, config: LandNavConfig = DEFAULT_CONFIG
) -> np.ndarray:
    """The body velocity set for one step: ``friction(s) v [cos psi, sin psi] + drift(s)``.

    ``actions`` must already lie in the action box (see :func:`true_step`, which clips).
    """
    a = np.asarray(actions, dtype=np.float64)
    return planar_velocity(np.asarray(states, dtype=np.float64), a[..., 0], a[..., 1], config)


def true_step(states: np.ndarray, actions: np.ndarray, config: LandNavConfig = DEFAULT_CONFIG) -> np.ndarray:
    """The true dynamics in free space, batched and without side effects.

    ``next = s + dt * (friction(s) * v * [cos psi, sin psi] + drift(s))``: the velocity is evaluated at
    the start of the step and held, exactly as the simulator does; contacts are not modelled (a
    contact ends an episode; check the states against ``geometry.in_collision``).

    Args:
        states: ``(M, 2)`` (or ``(2,)``) positions.
        actions: ``(M, 2)`` (or ``(2,)``) actions ``[v, psi]``, clipped into the action box as the env does.
        config: the env's configuration (friction patch and drift); default the paper's.

    Returns:
        ``(M, 2)`` next states (the shape of ``states``).
    """
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1:] != (2,):
        raise ValueError(f"states must have a last axis of size 2, got shape {s.shape}")
    a = check_actions(actions, np.asarray(ACTION_LOW), np.asarray(ACTION_HIGH))
    return s + LAND_GEOMETRY.dt * commanded_velocity(s, a, config)


def _box_vertices(box: Box) -> list[tuple[float, float]]:
    (x0, y0), (x1, y1) = box.lo, box.hi
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


class PymunkFloor:
    """The pymunk world of the ground tasks: static boxes and a disc robot driven by its velocity.

    Built fresh for every episode (contact and constraint caches are hidden state). ``advance`` sets
    the body's velocity and turn rate, steps the space in ``SUBSTEPS`` sub-steps and stops at the
    first sub-step with a contact (the robot stops on impact).
    """

    def __init__(
        self, obstacles: tuple[Box, ...], robot_radius: float, position: np.ndarray, angle: float = 0.0
    ) -> None:
        space = pymunk.Space()
        space.solver_mode = SOLVER_MODE
        space.iterations = SOLVER_ITERATIONS
        space.collision_slop = COLLISION_SLOP
        space.gravity = (0.0, 0.0)
        space.damping = 1.0
        for box in obstacles:
            shape = pymunk.Poly(space.static_body, _box_vertices(box), radius=0.0)
            shape.collision_type = _OBSTACLE
            shape.friction = 0.0
            shape.elasticity = 0.0
            space.add(shape)
        body = pymunk.Body(ROBOT_MASS, pymunk.moment_for_circle(ROBOT_MASS, 0.0, robot_radius))
        body.position = (float(position[0]), float(position[1]))
        body.angle = float(angle)
        circle = pymunk.Circle(body, robot_radius)
        circle.collision_type = _ROBOT
        circle.friction = 0.0
        circle.elasticity = 0.0
        space.add(body, circle)
        space.on_collision(_ROBOT, _OBSTACLE, begin=self._on_contact, pre_solve=self._on_contact)
        self.space, self.body, self.contact = space, body, False

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self.contact = True

    def advance(self, velocity: np.ndarray, angular_velocity: float, dt: float) -> bool:
        """One time step ``dt`` at a held ``velocity`` and turn rate; returns the contact flag."""
        body = self.body
        body.velocity = (float(velocity[0]), float(velocity[1]))
        body.angular_velocity = float(angular_velocity)
        self.contact = False
        h = dt / SUBSTEPS
        for _ in range(SUBSTEPS):
            self.space.step(h)
            if self.contact:
                break
        return self.contact

    @property
    def position(self) -> np.ndarray:
        return np.array(self.body.position, dtype=np.float64)


class PymunkFloorEnv(NavEnv):
    """A ``NavEnv`` simulated on the pymunk floor of the ground tasks (not registered itself): one
    fresh :class:`PymunkFloor` per episode with the configured boxes and robot radius, the robot at
    the state's position (and heading, where the state has one, ``(x, y, theta)``)."""

    nav_config: LandNavConfig

    def __init__(self, render_mode: str | None = None, **config: Any) -> None:
        super().__init__(render_mode=render_mode, **config)
        self.floor: PymunkFloor | None = None

    @property
    def space(self) -> pymunk.Space | None:
        """The pymunk space of the current episode (a new one on every reset)."""
        return None if self.floor is None else self.floor.space

    def _reset_simulation(self, state: np.ndarray) -> None:
        cfg = self.nav_config
        angle = float(state[2]) if state.shape[0] > 2 else 0.0
        self.floor = PymunkFloor(cfg.obstacles, cfg.robot_radius, state[:2], angle=angle)


class SafeLandNavEnv(PymunkFloorEnv):
    """Ground robot navigating to a goal past two box obstacles (pymunk simulation).

    The robot (a disc of radius 0.1 m) starts in the disc S0 (centre (0, 0), radius 0.7) and must
    reach the goal disc (centre (6.0, 4.5), radius 0.5) without touching the obstacles, two
    axis-aligned boxes centred (1.5, 4.5), size 1.5 x 1.0, and (4.0, 1.5), size 2.0 x 2.0 (the
    straight line from S0 to the goal clips the second). These are the defaults (the paper's task,
    :data:`safe_nav_envs.geometry.LAND_GEOMETRY`); every number can be configured (see Arguments)
    and the configured ones are in ``env.unwrapped.geometry``.

    ## Observation space
    ``Box(float32, shape (2,))``: the state ``[x, y]`` (m). The arena is x in [-1.5, 7.5],
    y in [-1.5, 6.5]; the box is the arena widened by ``OBSERVATION_MARGIN`` (0.5 m) so that the
    state of the step that leaves the arena still lies in it.

    ## Action space
    ``Box(float32, shape (2,))``: ``[v, psi]``, speed v in [0, 1] m/s and heading psi in [-pi, pi].
    An action outside the box is clipped into it; a NaN or infinite action raises ``ValueError``.

    ## Dynamics
    Time step dt = 0.1 s. At the start of each step the body velocity is set to
    ``friction(s) * v * [cos psi, sin psi] + drift(s)`` and held, then pymunk advances the space in
    5 sub-steps and resolves contacts with the static boxes. ``friction`` is a smooth low-grip patch
    (by default speed scale down to 0.65 around (3.0, 3.3), Gaussian of width 0.7 m); ``drift`` is a
    smooth field of at most 4 cm/s per axis by default. The state stays Markov. A step ends at the
    first sub-step with a contact (the robot stops on impact), so the returned state then lies in the
    unsafe set C and the pymunk contact flag agrees with ``geometry.in_collision``. The free-space map is
    ``env.unwrapped.true_step`` (equal to the simulation to rounding).

    ## Reward
    From :func:`safe_nav_envs.task.step_outcome`: 10 per metre of progress towards the goal, +20 on
    reaching it, -20 on a collision, -20 on leaving the arena.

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
    ``gym.make("SafeLandNav-v0", render_mode=None, **parameters)``; every parameter is optional and
    defaults to the task above (``LandNavConfig``; ``env.unwrapped.config`` is the full dict that
    rebuilds the env, ``env.unwrapped.geometry`` the configured geometry). Shapes are
    :class:`~safe_nav_envs.geometry.Box` / :class:`~safe_nav_envs.geometry.Ball` instances or dicts
    ``{"type": "box", "center": [x, y], "half_extents": [hx, hy]}`` /
    ``{"type": "ball", "center": [x, y], "radius": r}``.

    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"``.
    - ``obstacles``: list of 2-D boxes (at least one); default centres (1.5, 4.5) and (4.0, 1.5),
      half-extents (0.75, 0.5) and (1.0, 1.0).
    - ``initial_set``: S0, a 2-D ball or box inside the arena, clear of every obstacle inflated by
      the robot radius; default the disc centre (0, 0), radius 0.7.
    - ``goal``: a 2-D ball or box inside the arena, clear of the inflated obstacles; default the
      disc centre (6.0, 4.5), radius 0.5.
    - ``arena_lo``, ``arena_hi``: ``[x, y]`` corners of the arena; default (-1.5, -1.5), (7.5, 6.5).
    - ``robot_radius``: the robot disc's radius in m (> 0); default 0.1.
    - ``max_episode_steps``: the time limit (gym.make's ``TimeLimit``, and
      ``geometry.max_episode_steps``); default 100.
    - ``friction_patch_center``: ``[x, y]`` of the low-grip patch; default (3.0, 3.3).
    - ``friction_patch_width``: its Gaussian width in m (> 0); default 0.7.
    - ``friction_depth``: speed lost at its centre, in [0, 1); default 0.35 (speed scale 0.65).
    - ``drift_speed``: amplitude of the drift field in m/s (>= 0); default 0.04, the field being
      ``drift_speed * [sin(0.7 y + 0.5), cos(0.6 x - 0.3)]``.

    An unknown parameter or an invalid value (NaN, a negative size, S0 outside the arena, S0 or the
    goal overlapping an inflated obstacle, ...) raises ``ValueError`` naming it.

    ## Version history
    - v0: initial version; later without a version bump (the defaults are unchanged): every
      parameter configurable, the terminal state absorbing.
    """

    config_class = LandNavConfig
    action_low = ACTION_LOW
    action_high = ACTION_HIGH
    action_names = ("v", "psi")
    angle_action_dims = (1,)

    def _simulate(self, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, bool | None]:
        assert self.floor is not None
        contact = self.floor.advance(commanded_velocity(state, action, self.nav_config), 0.0, self.dt)
        return self.floor.position, contact

    def true_step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The free-space dynamics, batched: ``(M, 2), (M, 2) -> (M, 2)``; see :func:`true_step`."""
        return true_step(finite_states(states, self.geometry.dim), actions, self.nav_config)
