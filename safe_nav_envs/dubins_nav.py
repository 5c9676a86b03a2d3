"""SafeDubinsNav-v0: the land task for a unicycle (Dubins-like) robot, simulated with pymunk.

The state gains the heading theta: ``(x, y, theta)``; the robot is driven by its speed and turn
rate. The floor (friction patch, drift) and the obstacles are those of SafeLandNav-v0
(:mod:`safe_nav_envs.land_nav`). The true dynamics are the module-level :func:`true_step`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from safe_nav_envs.base import check_actions, finite_states
from safe_nav_envs.geometry import DUBINS_GEOMETRY, NavGeometry, PoseSet, wrap_angle
from safe_nav_envs.land_nav import LandNavConfig, PymunkFloorEnv, planar_velocity

ACTION_LOW = (0.0, -1.0)  # v (m/s), omega (rad/s)
ACTION_HIGH = (1.0, 1.0)
INITIAL_HEADING = (-np.pi / 4, np.pi / 4)


@dataclass(frozen=True)
class DubinsNavConfig(LandNavConfig):
    """Configuration of SafeDubinsNav-v0: every SafeLandNav-v0 parameter (the same defaults) and
    ``initial_heading``, the arc ``[lo, hi]`` of headings of S0 (rad). See the env docstring."""

    env_id: ClassVar[str] = "SafeDubinsNav-v0"

    initial_heading: tuple[float, float] = INITIAL_HEADING

    def validate(self) -> None:
        super().validate()
        lo, hi = self.initial_heading
        if not lo <= hi:
            raise ValueError(f"initial_heading must be [lo, hi] with lo <= hi (a size >= 0), got {[lo, hi]}")
        if hi - lo > 2.0 * np.pi:
            raise ValueError(f"initial_heading must span at most 2 pi, got {[lo, hi]}")

    def geometry(self) -> NavGeometry:
        g = replace(
            self.geometry_from(DUBINS_GEOMETRY),
            arena_lo=(*self.arena_lo, -np.pi),
            arena_hi=(*self.arena_hi, np.pi),
            initial_set=PoseSet(self.initial_set, *self.initial_heading),
            goal=PoseSet(self.goal),
            obstacles=tuple(PoseSet(box) for box in self.obstacles),
        )
        return DUBINS_GEOMETRY if g == DUBINS_GEOMETRY else g


DEFAULT_CONFIG = DubinsNavConfig()


def true_step(
    states: np.ndarray, actions: np.ndarray, config: DubinsNavConfig = DEFAULT_CONFIG
) -> np.ndarray:
    """The true dynamics in free space, batched and without side effects.

    ``(x, y) += dt * (friction(x, y) * v * [cos theta, sin theta] + drift(x, y))`` and
    ``theta += dt * omega``, wrapped into ``[-pi, pi)``: the velocity and the turn rate are set at the
    start of the step and held, exactly as the simulator does; contacts are not modelled.

    Args:
        states: ``(M, 3)`` (or ``(3,)``) poses ``[x, y, theta]``.
        actions: ``(M, 2)`` (or ``(2,)``) actions ``[v, omega]``, clipped into the action box as the env does.
        config: the env's configuration (friction patch and drift); default the paper's floor.

    Returns:
        ``(M, 3)`` next poses (the shape of ``states``).
    """
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1:] != (3,):
        raise ValueError(f"states must have a last axis of size 3, got shape {s.shape}")
    a = check_actions(actions, np.asarray(ACTION_LOW), np.asarray(ACTION_HIGH))
    dt = DUBINS_GEOMETRY.dt
    xy = s[..., :2] + dt * planar_velocity(s[..., :2], a[..., 0], s[..., 2], config)
    theta = wrap_angle(s[..., 2] + dt * a[..., 1])
    return np.concatenate([xy, theta[..., None]], axis=-1)


class SafeDubinsNavEnv(PymunkFloorEnv):
    """A unicycle robot navigating past the two boxes of SafeLandNav-v0 (pymunk simulation).

    The land task with a heading: the robot (a disc of radius 0.1 m) has the pose
    ``(x, y, theta)`` and is driven by its speed and turn rate. S0 is the land disc (centre (0, 0),
    radius 0.7) times the headings theta in [-pi/4, pi/4]; the goal (the disc centre (6.0, 4.5),
    radius 0.5) and the obstacles (boxes centred (1.5, 4.5), size 1.5 x 1.0, and (4.0, 1.5), size
    2.0 x 2.0) hold for every heading. These are the defaults
    (:data:`safe_nav_envs.geometry.DUBINS_GEOMETRY`); the configured numbers are in
    ``env.unwrapped.geometry``, whose sets are :class:`~safe_nav_envs.geometry.PoseSet` s (signed
    distances in (x, y, theta) with theta periodic; the obstacles' and the goal's in (x, y) only) and
    whose ``periodic_dims`` is ``(2,)``.

    ## State and observation space
    The state is ``[x, y, theta]`` (m, m, rad), theta wrapped into [-pi, pi) after every step; the
    verifier works on the state. The observation is ``[x, y, cos theta, sin theta]``,
    ``Box(float32, shape (4,))``: x in [-2, 8], y in [-2, 7] (the arena x in [-1.5, 7.5],
    y in [-1.5, 6.5] widened by ``OBSERVATION_MARGIN``, 0.5 m), cos and sin in [-1, 1].
    ``env.unwrapped.observation_from_state(states)`` is that map, batched ``(..., 3) -> (..., 4)``
    (what a state-feedback controller trained on observations must apply first).

    ## Action space
    ``Box(float32, shape (2,))``: ``[v, omega]``, speed v in [0, 1] m/s and turn rate omega in
    [-1, 1] rad/s (a rate, not an angle: ``angle_action_dims`` is empty). An action outside the box
    is clipped into it; a NaN or infinite action raises ``ValueError``.

    ## Dynamics
    Time step dt = 0.1 s. At the start of each step the body velocity is set to
    ``friction(x, y) * v * [cos theta, sin theta] + drift(x, y)`` (the floor of SafeLandNav-v0) and
    its angular velocity to omega, both held, then pymunk advances the space in 5 sub-steps and
    resolves contacts with the static boxes; a step ends at the first sub-step with a contact (the
    robot stops on impact), the returned state then lying in the unsafe set C. In free space the step
    map is ``env.unwrapped.true_step`` (batched, equal to the simulation to rounding):
    ``(x, y) += dt * (friction v [cos theta, sin theta] + drift)``, ``theta += dt * omega``.

    ## Reward
    From :func:`safe_nav_envs.task.step_outcome`: 10 per metre of progress towards the goal (in
    (x, y)), +20 on reaching it, -20 on a collision, -20 on leaving the arena (in x or y; the
    heading is never out of bounds).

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
    Uniform in S0 (from ``self.np_random``), or exactly ``options["initial_state"]`` ``[x, y, theta]``
    (validated like the land env's; theta is wrapped into [-pi, pi)).

    ## Arguments
    ``gym.make("SafeDubinsNav-v0", render_mode=None, **parameters)``: every parameter of
    SafeLandNav-v0 (``obstacles``, ``initial_set``, ``goal``, ``arena_lo``, ``arena_hi`` as 2-D
    shapes and corners in (x, y), ``robot_radius``, ``max_episode_steps``,
    ``friction_patch_center``, ``friction_patch_width``, ``friction_depth``, ``drift_speed``; the
    same meaning, checks and defaults, see :class:`~safe_nav_envs.land_nav.SafeLandNavEnv`), and

    - ``initial_heading``: ``[lo, hi]``, the headings of S0 in rad (lo <= hi, at most 2 pi wide);
      default [-pi/4, pi/4].

    ``DubinsNavConfig``; ``env.unwrapped.config`` is the full dict that rebuilds the env. An unknown
    parameter or an invalid value raises ``ValueError`` naming it.

    ## Version history
    - v0: initial version.
    """

    config_class = DubinsNavConfig
    action_low = ACTION_LOW
    action_high = ACTION_HIGH
    action_names = ("v", "omega")
    angle_action_dims = ()

    def _simulate(self, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, bool | None]:
        assert self.floor is not None
        velocity = planar_velocity(state[:2], action[0], state[2], self.nav_config)
        contact = self.floor.advance(velocity, float(action[1]), self.dt)
        theta = wrap_angle(self.floor.body.angle)
        return np.array([*self.floor.position, theta], dtype=np.float64), contact

    def true_step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The free-space dynamics, batched: ``(M, 3), (M, 2) -> (M, 3)``; see :func:`true_step`."""
        return true_step(finite_states(states, self.geometry.dim), actions, self.nav_config)
