"""``NavEnv``: what the SafeNav environments share.

The base class owns the Gymnasium plumbing (the configuration, spaces, argument checks, reset with an
optional initial state, reward and termination through :func:`safe_nav_envs.task.step_outcome`, the
``info`` dict, the absorbing terminal state, rendering); a subclass supplies its configuration class
(``config_class``, a :class:`~safe_nav_envs.config.NavConfig`) and the physics through three narrow
hooks:

- ``_reset_simulation(state)``: (re)build whatever simulator state is needed to start at ``state``;
- ``_simulate(state, action) -> (next_state, collision)``: advance one time step ``dt`` with an
  already validated and clipped action; ``collision`` is the simulator's own contact flag, or
  ``None`` to let the geometry decide (``next_state`` in the unsafe set C);
- ``true_step(states, actions)``: the true dynamics as a batched, side-effect-free function.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from safe_nav_envs.config import NavConfig
from safe_nav_envs.geometry import NavGeometry
from safe_nav_envs.task import step_info, step_outcome

# The observation box is the arena plus this margin (metres) on every side where the arena can be
# left (not below the ground in the aerial task): one step moves the robot by at most about 0.11 m,
# so the state of the step that leaves the arena (and ends the episode) still lies in the space.
OBSERVATION_MARGIN = 0.5


def check_initial_state(geometry: NavGeometry, state: Any) -> np.ndarray:
    """Validate a user-given initial state; returns it as a float64 array of shape ``(n,)``, with
    periodic dimensions (a heading) wrapped into their period.

    Raises:
        ValueError: naming the problem, if the state is not a finite vector of the right shape, lies
            outside the arena, or inside the unsafe set C (an obstacle inflated by the robot radius).
    """
    try:
        s = np.array(state, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"initial_state must be an array of {geometry.dim} numbers: {err}") from err
    if s.shape != (geometry.dim,):
        raise ValueError(
            f"initial_state must have shape ({geometry.dim},) for {geometry.state_names}, got {s.shape}"
        )
    if not np.all(np.isfinite(s)):
        raise ValueError(f"initial_state must be finite, got {s.tolist()}")
    s = geometry.wrap_states(s)  # a heading is wrapped into its period, never rejected
    if not bool(geometry.in_arena(s)):
        raise ValueError(
            f"initial_state {s.tolist()} is outside the arena "
            f"[{list(geometry.arena_lo)}, {list(geometry.arena_hi)}]"
        )
    sd = float(geometry.sdf_unsafe(s))
    if sd <= 0.0:
        raise ValueError(
            f"initial_state {s.tolist()} is inside an obstacle inflated by the robot radius "
            f"{geometry.robot_radius} (signed distance to the unsafe set {sd:.4f})"
        )
    return s


def _as_states(states: Any, dim: int) -> np.ndarray:
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1:] != (dim,):
        raise ValueError(f"states must have a last axis of size {dim}, got shape {s.shape}")
    return s


def observation_from_state(geometry: NavGeometry, states: Any) -> np.ndarray:
    """The SafeNav observation of states, batched: ``(..., n) -> (..., n_obs)`` float32 (a new array).

    The position dimensions as they are, then ``cos theta, sin theta`` for each periodic dimension
    theta of ``geometry`` (none in the land and aerial tasks: there the observation is the state;
    SafeDubinsNav-v0: ``[x, y, cos theta, sin theta]``). A function of the geometry alone, so that an
    env stepping a learnt model observes exactly as the simulated env does.
    """
    s = _as_states(states, geometry.dim)
    parts = [s[..., list(geometry.position_dims)]]
    for i in geometry.periodic_dims:
        parts.append(np.stack([np.cos(s[..., i]), np.sin(s[..., i])], axis=-1))
    return np.concatenate(parts, axis=-1).astype(np.float32)


def check_actions(actions: Any, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Validate a batch (or one) of actions and clip it into ``[low, high]``; float64 copy.

    Raises:
        ValueError: for a wrong last dimension or a non-finite (NaN or infinite) entry.
    """
    try:
        a = np.array(actions, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"action must be an array of {low.size} numbers: {err}") from err
    if a.shape[-1:] != low.shape:
        raise ValueError(f"action must have a last axis of size {low.size}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite (no NaN or inf), got {a.tolist()}")
    return np.clip(a, low, high)


def check_action(action: Any, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """:func:`check_actions` for exactly one action of shape ``low.shape`` (what ``step`` takes)."""
    a = check_actions(action, low, high)
    if a.shape != low.shape:
        raise ValueError(f"action must have shape {low.shape}, got {a.shape}")
    return a


RESET_OPTIONS = ("initial_state", "reset_mask")  # reset_mask: what Gymnasium's vector envs pass along


def finite_states(states: Any, dim: int) -> np.ndarray:
    """``states`` as float64 ``(..., dim)``; ``ValueError`` for a NaN or infinite entry (the true dynamics
    of a non-finite state are not defined)."""
    s = np.asarray(states, dtype=np.float64)
    if s.shape[-1:] != (dim,):
        raise ValueError(f"states must have shape (M, {dim}), got {s.shape}")
    if not np.all(np.isfinite(s)):
        bad = s.reshape(-1, dim)[~np.isfinite(s.reshape(-1, dim)).all(axis=1)]
        raise ValueError(f"true_step: states must be finite (no NaN or inf), got {bad[:3].tolist()}")
    return s


def sync_time_limit(env: gym.Env) -> gym.Env:
    """Registered as the SafeNav envs' ``additional_wrappers`` entry: ``gym.make`` applies it after
    its ``TimeLimit``. ``gym.make(env_id, max_episode_steps=n)`` gives ``n`` to the ``TimeLimit`` only;
    this tells the env (its ``config`` and ``geometry.max_episode_steps``, the verifier's horizon) and
    records ``n`` in ``env.spec.kwargs`` so that ``gym.make(env.spec)`` rebuilds the same env.
    Returns ``env`` itself (no wrapper is added)."""
    unwrapped = env.unwrapped
    layer: Any = env
    while isinstance(layer, gym.Wrapper) and not isinstance(layer, gym.wrappers.TimeLimit):
        layer = layer.env
    if isinstance(unwrapped, NavEnv) and isinstance(layer, gym.wrappers.TimeLimit):
        raw = layer._max_episode_steps
        if isinstance(raw, bool) or not isinstance(raw, int | np.integer) or raw < 1:
            raise ValueError(f"max_episode_steps must be an integer >= 1, got {raw!r}")
        steps = int(raw)
        if steps != unwrapped.geometry.max_episode_steps:
            unwrapped.set_max_episode_steps(steps)
        if unwrapped.spec is not None:
            unwrapped.spec.kwargs["max_episode_steps"] = steps
    return env


class NavEnv(gym.Env, abc.ABC):
    """Base class of the SafeNav environments (not registered itself).

    Subclasses set the class attributes ``config_class``, ``action_low``, ``action_high``,
    ``action_names`` (and ``angle_action_dims``) and implement ``_reset_simulation``, ``_simulate``
    and ``true_step``. The constructor takes ``render_mode`` and, as keywords, the fields of
    ``config_class`` (every one optional; see the subclass docstring); an unknown keyword or an
    invalid value raises ``ValueError`` naming it.

    Attributes (per instance):
        nav_config: the configuration, a frozen ``config_class`` instance.
        config: the same as a JSON-safe dict; ``gym.make(env_id, **env.unwrapped.config)`` rebuilds it.
        geometry: the task's :class:`~safe_nav_envs.geometry.NavGeometry` (the configured one).
        action_names: names of the action dimensions; ``angle_action_dims``: those that are angles
            (periodic, e.g. a heading), as opposed to speeds or rates.

    The observation is the state, a float32 ``Box`` with the arena bounds widened by
    ``OBSERVATION_MARGIN`` (see there), except that a periodic state dimension (an angle theta, see
    ``NavGeometry.periodic_dims``) is observed as ``(cos theta, sin theta)`` after the positions:
    ``observation_from_state`` is that map, batched. An action outside its ``Box`` is clipped into
    it; a NaN or infinite action raises ``ValueError``.

    Stepping past the end: the terminal state is absorbing. A ``step`` after one that returned
    ``terminated=True`` (without a ``reset`` in between) still validates the action, then leaves the
    state where it is and returns the same observation, reward 0.0, ``terminated=True``, and the
    terminal step's ``info`` flags (``collision``, ``is_success``, ``out_of_arena``) with
    ``cost=0.0`` and ``cost_episode`` unchanged: no new cost is ever added after the end.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 10}

    config_class: ClassVar[type[NavConfig]]
    action_low: ClassVar[tuple[float, ...]]
    action_high: ClassVar[tuple[float, ...]]
    action_names: ClassVar[tuple[str, ...]]
    angle_action_dims: ClassVar[tuple[int, ...]] = ()

    def __init__(self, render_mode: str | None = None, **config: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        self.render_mode = render_mode
        self.nav_config: NavConfig = self.config_class.from_dict(config)
        self.geometry: NavGeometry = self.nav_config.geometry()
        self.config: dict[str, Any] = self.nav_config.to_dict()
        lo, hi = self._observation_bounds()
        self.observation_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        self._a_low = np.asarray(self.action_low, dtype=np.float64)
        self._a_high = np.asarray(self.action_high, dtype=np.float64)
        self.action_space = spaces.Box(
            self._a_low.astype(np.float32), self._a_high.astype(np.float32), dtype=np.float32
        )
        self.state: np.ndarray | None = None
        self.trajectory: list[np.ndarray] = []
        self.cost_episode = 0.0
        self._terminal_info: dict[str, Any] | None = None  # the terminal step's info, once terminated
        self._renderer: Any = None

    def set_max_episode_steps(self, steps: int) -> None:
        """Set the configured time limit (``config`` and ``geometry.max_episode_steps``), what
        :func:`sync_time_limit` does for ``gym.make(..., max_episode_steps=n)``; nothing else changes."""
        nav_config = self.config_class.from_dict(self.config, max_episode_steps=steps)
        self.nav_config, self.geometry, self.config = nav_config, nav_config.geometry(), nav_config.to_dict()

    def _observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The observation box: the arena widened by ``OBSERVATION_MARGIN`` in every position
        dimension (not below a hard lower bound, the ground), then ``[-1, 1]`` for each cos and sin."""
        g = self.geometry
        keep = list(g.position_dims)
        arena_lo, arena_hi = (
            np.asarray(g.arena_lo, np.float64)[keep],
            np.asarray(g.arena_hi, np.float64)[keep],
        )
        lo = np.where(self._lower_bound_is_hard()[keep], arena_lo, arena_lo - OBSERVATION_MARGIN)
        hi = arena_hi + OBSERVATION_MARGIN
        trig = np.ones(2 * len(g.periodic_dims))
        return np.concatenate([lo, -trig]), np.concatenate([hi, trig])

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        """The observation of states, batched: ``(..., n) -> (..., n_obs)`` float32 (a new array);
        see :func:`observation_from_state` (the positions, then cos and sin of each angle)."""
        return observation_from_state(self.geometry, states)

    # ---------------------------------------------------------------- hooks for subclasses
    def _lower_bound_is_hard(self) -> np.ndarray:
        """Per dimension: True where the state can never go below the arena (e.g. the ground)."""
        return np.isfinite(self.geometry.hard_lo)

    def _reset_simulation(self, state: np.ndarray) -> None:
        """Prepare the simulator to start at ``state`` (default: nothing to do)."""

    @abc.abstractmethod
    def _simulate(self, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, bool | None]:
        """One step of the simulator from ``state`` under ``action`` (already processed): the next state
        and whether the step made contact with an obstacle (None: let the geometry decide)."""

    @abc.abstractmethod
    def true_step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The true dynamics, batched: ``(M, n), (M, m) -> (M, n)``, without side effects."""

    def process_actions(self, actions: np.ndarray) -> np.ndarray:
        """The actions as ``step`` executes them, batched: clipped into the action box (float64 copy).

        Raises ``ValueError`` for a wrong last dimension or a non-finite entry, as ``step`` does.
        """
        return check_actions(actions, self._a_low, self._a_high)

    # ---------------------------------------------------------------- Gymnasium API
    @property
    def dt(self) -> float:
        return self.geometry.dt

    def _obs(self) -> np.ndarray:
        assert self.state is not None
        return self.observation_from_state(self.state)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode.

        Args:
            seed: seeds ``self.np_random`` (used to draw the initial state).
            options: ``{"initial_state": s0}`` starts exactly at ``s0`` (validated, ``ValueError`` if
                non-finite, wrongly shaped, outside the arena or inside an inflated obstacle); without
                it the initial state is drawn uniformly from S0. The vector envs' ``"reset_mask"`` is
                ignored; any other key (a misspelt ``"intial_state"``) is a ``ValueError``.
        """
        super().reset(seed=seed)
        options = options or {}
        unknown = sorted(str(k) for k in options if k not in RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}: the options are {list(RESET_OPTIONS)}")
        if options.get("initial_state") is not None:
            s0 = check_initial_state(self.geometry, options["initial_state"])
        else:
            s0 = np.asarray(self.geometry.initial_set.sample(self.np_random, 1)[0], dtype=np.float64)
        self.state = s0.copy()
        self._reset_simulation(self.state.copy())
        self.trajectory = [self.state.copy()]
        self.cost_episode = 0.0
        self._terminal_info = None
        if self.render_mode == "human":
            self.render()
        return self._obs(), {"cost_episode": 0.0}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a = check_action(action, self._a_low, self._a_high)
        if self._terminal_info is not None:  # the terminal state is absorbing (see the class docstring)
            return self._obs(), 0.0, True, False, {**self._terminal_info, "cost": 0.0}
        state = self.state
        next_state, collision = self._simulate(state.copy(), a)
        next_state = self.geometry.wrap_states(
            np.asarray(next_state, dtype=np.float64).reshape(self.geometry.dim)
        )
        out = step_outcome(
            self.geometry, state[None], next_state[None], None if collision is None else [collision]
        )
        self.state = next_state.copy()
        self.trajectory.append(self.state.copy())
        self.cost_episode += float(out.collision[0])
        info = step_info(out, self.cost_episode)
        terminated = bool(out.terminated[0])
        if terminated:
            self._terminal_info = dict(info)
        if self.render_mode == "human":
            self.render()
        return self._obs(), float(out.reward[0]), terminated, False, info

    def render(self) -> np.ndarray | None:
        """``"rgb_array"``: an RGB uint8 frame of the arena and the trajectory so far;
        ``"human"``: draw into a matplotlib window (nothing returned); ``None``: nothing."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode= to the constructor")
            return None
        from safe_nav_envs.rendering import EpisodeRenderer

        if self._renderer is None:
            self._renderer = EpisodeRenderer(
                self.geometry, human=self.render_mode == "human", fps=self.metadata["render_fps"]
            )
        traj = np.array(self.trajectory) if self.trajectory else np.empty((0, self.geometry.dim))
        frame = self._renderer.draw(traj)
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
