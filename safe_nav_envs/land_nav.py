"""SafeLandNav-v0: a ground robot among two boxes, simulated with pymunk.

The true dynamics (unknown to the agent) are module-level functions so that ground truth and the
true-dynamics reachability can use them without an env: :func:`friction`, :func:`drift` and
:func:`true_step`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pymunk

from safe_nav_envs.base import NavEnv, check_actions
from safe_nav_envs.geometry import LAND_GEOMETRY, Box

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


def friction(states: np.ndarray) -> np.ndarray:
    """Speed scale of the floor at ``states`` ``(..., 2)`` -> ``(...)``, in [0.65, 1]."""
    s = np.asarray(states, dtype=np.float64)
    r2 = np.sum((s - np.asarray(FRICTION_PATCH_CENTER)) ** 2, axis=-1)
    return 1.0 - FRICTION_DEPTH * np.exp(-r2 / (2.0 * FRICTION_PATCH_WIDTH**2))


def drift(states: np.ndarray) -> np.ndarray:
    """Drift velocity (m/s) at ``states`` ``(..., 2)`` -> ``(..., 2)``."""
    s = np.asarray(states, dtype=np.float64)
    return DRIFT_SPEED * np.stack([np.sin(0.7 * s[..., 1] + 0.5), np.cos(0.6 * s[..., 0] - 0.3)], axis=-1)


def commanded_velocity(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The body velocity set for one step: ``friction(s) v [cos psi, sin psi] + drift(s)``.

    ``actions`` must already lie in the action box (see :func:`true_step`, which clips).
    """
    s = np.asarray(states, dtype=np.float64)
    a = np.asarray(actions, dtype=np.float64)
    speed = friction(s) * a[..., 0]
    heading = np.stack([np.cos(a[..., 1]), np.sin(a[..., 1])], axis=-1)
    return speed[..., None] * heading + drift(s)


def true_step(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """The true dynamics in free space, batched and without side effects.

    ``next = s + dt * (friction(s) * v * [cos psi, sin psi] + drift(s))``: the velocity is evaluated at
    the start of the step and held, exactly as the simulator does; contacts are not modelled (a
    contact ends an episode; check the states against ``LAND_GEOMETRY.in_collision``).

    Args:
        states: ``(M, 2)`` (or ``(2,)``) positions.
        actions: ``(M, 2)`` (or ``(2,)``) actions ``[v, psi]``, clipped into the action box as the env does.

    Returns:
        ``(M, 2)`` next states (the shape of ``states``).
    """
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1:] != (2,):
        raise ValueError(f"states must have a last axis of size 2, got shape {s.shape}")
    a = check_actions(actions, np.asarray(ACTION_LOW), np.asarray(ACTION_HIGH))
    return s + LAND_GEOMETRY.dt * commanded_velocity(s, a)


def _box_vertices(box: Box) -> list[tuple[float, float]]:
    (x0, y0), (x1, y1) = box.lo, box.hi
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


class SafeLandNavEnv(NavEnv):
    """Ground robot navigating to a goal past two box obstacles (pymunk simulation).

    The robot (a disc of radius 0.1 m) starts in the disc S0 (centre (0, 0), radius 0.7) and must
    reach the goal disc (centre (6.0, 4.5), radius 0.5) without touching the obstacles, two
    axis-aligned boxes centred (1.5, 4.5), size 1.5 x 1.0, and (4.0, 1.5), size 2.0 x 2.0 (the
    straight line from S0 to the goal clips the second). All numbers are in
    ``env.unwrapped.geometry`` (:data:`safe_nav_envs.geometry.LAND_GEOMETRY`).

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
    (speed scale down to 0.65 around (3.0, 3.3), Gaussian of width 0.7 m); ``drift`` is a smooth field
    of at most 4 cm/s per axis. The state stays Markov. A step ends at the first sub-step with a
    contact (the robot stops on impact), so the returned state then lies in the unsafe set C and the
    pymunk contact flag agrees with ``geometry.in_collision``. The free-space map is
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
    ``gym.make("SafeLandNav-v0", render_mode=None | "rgb_array" | "human")``.

    ## Version history
    - v0: initial version.
    """

    geometry = LAND_GEOMETRY
    action_low = ACTION_LOW
    action_high = ACTION_HIGH
    action_names = ("v", "psi")

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode=render_mode)
        self.space: pymunk.Space | None = None
        self._body: pymunk.Body | None = None
        self._contact = False

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        self._contact = True

    def _reset_simulation(self, state: np.ndarray) -> None:
        # A fresh space on every reset: contact and constraint caches are hidden state.
        space = pymunk.Space()
        space.solver_mode = SOLVER_MODE
        space.iterations = SOLVER_ITERATIONS
        space.collision_slop = COLLISION_SLOP
        space.gravity = (0.0, 0.0)
        space.damping = 1.0
        for box in self.geometry.obstacles:
            shape = pymunk.Poly(space.static_body, _box_vertices(box), radius=0.0)
            shape.collision_type = _OBSTACLE
            shape.friction = 0.0
            shape.elasticity = 0.0
            space.add(shape)
        r = self.geometry.robot_radius
        body = pymunk.Body(ROBOT_MASS, pymunk.moment_for_circle(ROBOT_MASS, 0.0, r))
        body.position = (float(state[0]), float(state[1]))
        circle = pymunk.Circle(body, r)
        circle.collision_type = _ROBOT
        circle.friction = 0.0
        circle.elasticity = 0.0
        space.add(body, circle)
        space.on_collision(_ROBOT, _OBSTACLE, begin=self._on_contact, pre_solve=self._on_contact)
        self.space, self._body, self._contact = space, body, False

    def _simulate(self, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, bool | None]:
        assert self.space is not None and self._body is not None
        body = self._body
        u = commanded_velocity(state, action)
        body.velocity = (float(u[0]), float(u[1]))
        body.angular_velocity = 0.0
        self._contact = False
        h = self.dt / SUBSTEPS
        for _ in range(SUBSTEPS):
            self.space.step(h)
            if self._contact:
                break
        return np.array(body.position, dtype=np.float64), self._contact

    def true_step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The free-space dynamics, batched: ``(M, 2), (M, 2) -> (M, 2)``; see :func:`true_step`."""
        return true_step(states, actions)
