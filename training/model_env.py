"""The learnt model as an environment: ``LearnedModelEnv`` (Gymnasium) and ``LearnedModelVecEnv`` (SB3).

Dyna-style: reset draws a start (S0 by default, or any ``start_sampler(rng, count)``), step moves
``s' = s + f̂θ(s, a)``, and the reward, termination and ``info`` (``cost``, ``cost_episode``,
``collision``, ``is_success``, ``out_of_arena``) come from ``safe_nav_envs.task.step_outcome`` with the real
env's geometry, exactly as the real env computes them; the spaces and the time limit (truncation after
``max_episode_steps``) are the real env's (the configured env the model was trained on: ``spec`` defaults to
``env_spec(model.env_id, model.env_config)``). The observation is the real env's,
``observation_from_state(geometry, s)`` (``[x, y, cos theta, sin theta]`` for SafeDubinsNav-v0); the state
``s`` (``geometry.dim`` numbers) is what the model steps. The next state is wrapped into the period of a
periodic dimension (``geometry.wrap_states``) and clamped into the hard state bounds
(``geometry.clamp_states``: the aerial env's ground, z >= 0), as the real env does. The terminal state is
absorbing, as in the real envs: a ``step`` after one that returned ``terminated=True`` (no reset between)
returns the same observation, reward 0.0, ``terminated=True`` and the terminal step's info with ``cost``
0.0 and ``cost_episode`` unchanged.

``LearnedModelVecEnv`` steps ``num_envs`` of these with ONE batched model call per step and auto-resets
like SB3's ``DummyVecEnv`` (``terminal_observation`` in the infos) with Monitor-like ``info["episode"]``
stats ``{"r", "l", "t"}``, so SB3 logs returns and episode counts without a Monitor wrapper. Sub-env
``i`` seeded with ``seed`` behaves exactly like ``LearnedModelEnv`` reset with ``seed + i``.
``get_attr``/``set_attr``/``env_method`` honour ``indices``: ``state``, ``steps``, ``cost_episode`` and
``np_random`` are per sub-env, and ``env_method("reset", seed=, options=, indices=...)`` resets only those
sub-envs; every other attribute or method is shared by all of them and can be set or called only for all.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from safe_nav_core.interfaces import DynamicsModel
from safe_nav_envs.base import check_action, check_actions, check_initial_state
from safe_nav_envs.task import StepOutcome, step_info, step_outcome
from training.envs import EnvSpec, check_config_hash, env_spec, observe

StartSampler = Callable[[np.random.Generator, int], np.ndarray]


def resolve_spec(model: DynamicsModel, spec: EnvSpec | None) -> EnvSpec:
    """``spec``, checked against the model's env configuration, or the spec of the model's env."""
    if spec is not None:
        check_config_hash(
            getattr(model, "env_config_hash", None), spec.config_hash, "the model (given with an EnvSpec)"
        )
        return spec
    env_id = getattr(model, "env_id", None)
    if env_id is None:
        raise ValueError("model has no env_id: pass spec=EnvSpec(...) explicitly")
    return env_spec(env_id, getattr(model, "env_config", None))


def next_states(spec: EnvSpec, states: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """``s + Δs`` as the real env ends a step: periodic dimensions wrapped, hard bounds clamped."""
    g = spec.geometry
    return g.clamp_states(g.wrap_states(states + deltas))


class LearnedModelEnv(gym.Env):
    """One episode at a time in the learnt model (for ``check_env`` and single-env SB3 use)."""

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        model: DynamicsModel,
        spec: EnvSpec | None = None,
        start_sampler: StartSampler | None = None,
    ) -> None:
        self.model = model
        self.spec_ = resolve_spec(model, spec)
        self.geometry = self.spec_.geometry
        self.observation_space = self.spec_.observation_space
        self.action_space = self.spec_.action_space
        self.max_episode_steps = self.spec_.max_episode_steps
        self.start_sampler = start_sampler
        self._a_low = np.asarray(self.action_space.low, dtype=np.float64)
        self._a_high = np.asarray(self.action_space.high, dtype=np.float64)
        self.state: np.ndarray | None = None
        self.steps = 0
        self.cost_episode = 0.0
        self._terminal_info: dict[str, Any] | None = None  # the terminal step's info, once terminated

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        """The real env's observation of states, batched (``safe_nav_envs.base.observation_from_state``)."""
        return observe(self.geometry, states)

    @property
    def dt(self) -> float:
        return float(self.model.dt)

    def _sample_start(self) -> np.ndarray:
        if self.start_sampler is not None:
            s0 = np.asarray(self.start_sampler(self.np_random, 1), dtype=np.float64).reshape(-1)
        else:
            s0 = np.asarray(self.geometry.initial_set.sample(self.np_random, 1)[0], dtype=np.float64)
        return s0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        if options.get("initial_state") is not None:
            s0 = check_initial_state(self.geometry, options["initial_state"])
        else:
            s0 = self._sample_start()
        self.state = s0.copy()
        self.steps = 0
        self.cost_episode = 0.0
        self._terminal_info = None
        return self.observation_from_state(self.state), {"cost_episode": 0.0}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a = check_action(action, self._a_low, self._a_high)
        s = self.state
        if self._terminal_info is not None:  # the terminal state is absorbing (see the module docstring)
            return self.observation_from_state(s), 0.0, True, False, {**self._terminal_info, "cost": 0.0}
        delta = np.asarray(self.model.predict(s[None], a[None]), dtype=np.float64).reshape(s.shape)
        s_next = next_states(self.spec_, s[None], delta[None])[0]
        out = step_outcome(self.geometry, s[None], s_next[None])
        self.state = s_next
        self.steps += 1
        self.cost_episode += float(out.collision[0])
        terminated = bool(out.terminated[0])
        truncated = (not terminated) and self.steps >= self.max_episode_steps
        info = step_info(out, self.cost_episode)
        if terminated:
            self._terminal_info = dict(info)
        return self.observation_from_state(s_next), float(out.reward[0]), terminated, truncated, info


@dataclass(frozen=True)
class BatchStep:
    """One step of all the sub-envs of a ``LearnedModelVecEnv`` (``step_arrays``): the states and
    observations the step ended in (before any auto-reset: the terminal ones for finished episodes), the
    ``StepOutcome`` (the env's reward, collision, success, ...), the termination and time-limit flags,
    and for each sub-env its episode's return, cost and length so far (this step included)."""

    next_states: np.ndarray
    next_obs: np.ndarray
    outcome: StepOutcome
    terminated: np.ndarray
    truncated: np.ndarray
    episode_return: np.ndarray
    episode_cost: np.ndarray
    episode_length: np.ndarray

    @property
    def dones(self) -> np.ndarray:
        return self.terminated | self.truncated


class LearnedModelVecEnv(VecEnv):
    """``num_envs`` learnt-model envs stepped together: one ``model.predict`` call per step."""

    def __init__(
        self,
        model: DynamicsModel,
        num_envs: int,
        spec: EnvSpec | None = None,
        start_sampler: StartSampler | None = None,
        seed: int | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.model = model
        self.spec_ = resolve_spec(model, spec)
        self.geometry = self.spec_.geometry
        self.max_episode_steps = self.spec_.max_episode_steps
        self.start_sampler = start_sampler
        self.render_mode = None
        super().__init__(num_envs, self.spec_.observation_space, self.spec_.action_space)
        self._a_low = np.asarray(self.action_space.low, dtype=np.float64)
        self._a_high = np.asarray(self.action_space.high, dtype=np.float64)
        n = self.geometry.dim
        self.states = np.zeros((num_envs, n), dtype=np.float64)
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self.ep_return = np.zeros(num_envs, dtype=np.float64)
        self.ep_cost = np.zeros(num_envs, dtype=np.float64)
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(num_envs)]
        self._actions: np.ndarray | None = None
        self._t0 = time.perf_counter()
        self.episodes_done = 0
        if seed is not None:
            self.seed(seed)

    # ---------------------------------------------------------------- resets
    def _start(self, i: int) -> np.ndarray:
        rng = self._rngs[i]
        if self.start_sampler is not None:
            return np.asarray(self.start_sampler(rng, 1), dtype=np.float64).reshape(-1)
        return np.asarray(self.geometry.initial_set.sample(rng, 1)[0], dtype=np.float64)

    def _reset_one(self, i: int, options: dict[str, Any] | None = None) -> None:
        if options and options.get("initial_state") is not None:
            self.states[i] = check_initial_state(self.geometry, options["initial_state"])
        else:
            self.states[i] = self._start(i)
        self.steps[i] = 0
        self.ep_return[i] = 0.0
        self.ep_cost[i] = 0.0

    def reset(self) -> np.ndarray:
        for i in range(self.num_envs):
            if self._seeds[i] is not None:
                self._rngs[i] = seeding.np_random(self._seeds[i])[0]
            self._reset_one(i, self._options[i])
            self.reset_infos[i] = {"cost_episode": 0.0}
        self._reset_seeds()
        self._reset_options()
        return self.observation_from_state(self.states)

    def observation_from_state(self, states: np.ndarray) -> np.ndarray:
        """The real env's observation of states, batched (``safe_nav_envs.base.observation_from_state``)."""
        return observe(self.geometry, states)

    # ---------------------------------------------------------------- steps
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_arrays(self, actions: np.ndarray) -> BatchStep:
        """One step of every sub-env, as arrays (no info dicts), then the auto-reset of the finished ones:
        what ``step_wait`` computes, for a training loop that needs none of SB3's plumbing."""
        a = check_actions(actions, self._a_low, self._a_high).reshape(self.num_envs, -1)
        s = self.states
        delta = np.asarray(self.model.predict(s, a), dtype=np.float64).reshape(s.shape)
        s_next = next_states(self.spec_, s, delta)
        out = step_outcome(self.geometry, s, s_next)
        self.steps += 1
        self.ep_cost += out.collision
        self.ep_return += out.reward
        terminated = out.terminated
        truncated = ~terminated & (self.steps >= self.max_episode_steps)
        dones = terminated | truncated
        step = BatchStep(s_next, self.observation_from_state(s_next), out, terminated, truncated,
                         self.ep_return.copy(), self.ep_cost.copy(), self.steps.copy())
        self.states = s_next.copy()
        for i in np.flatnonzero(dones):
            self.episodes_done += 1
            self._reset_one(int(i))
        return step

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_async() must be called before step_wait()")
        a = check_actions(self._actions, self._a_low, self._a_high).reshape(self.num_envs, -1)
        self._actions = None
        s = self.states
        delta = np.asarray(self.model.predict(s, a), dtype=np.float64).reshape(s.shape)
        s_next = next_states(self.spec_, s, delta)
        out = step_outcome(self.geometry, s, s_next)
        self.steps += 1
        cost = out.collision.astype(np.float64)
        self.ep_cost += cost
        self.ep_return += out.reward
        terminated = out.terminated
        truncated = ~terminated & (self.steps >= self.max_episode_steps)
        dones = terminated | truncated
        obs_next = self.observation_from_state(s_next)
        infos: list[dict[str, Any]] = []
        for i in range(self.num_envs):
            info = step_info(out, self.ep_cost[i], i)
            info["TimeLimit.truncated"] = bool(truncated[i])
            if dones[i]:
                info["terminal_observation"] = obs_next[i].copy()
                info["episode"] = {
                    "r": round(float(self.ep_return[i]), 6),
                    "l": int(self.steps[i]),
                    "t": round(time.perf_counter() - self._t0, 6),
                    "c": float(self.ep_cost[i]),
                }
            infos.append(info)
        self.states = s_next
        for i in np.flatnonzero(dones):
            self.episodes_done += 1
            self._reset_one(int(i))
        return self.observation_from_state(self.states), out.reward.astype(np.float32), dones.copy(), infos

    # ---------------------------------------------------------------- VecEnv plumbing
    def close(self) -> None:
        pass

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        return list(self._get_indices(indices))

    # Sub-env ``i`` as ``LearnedModelEnv`` names its attributes: the row ``i`` of these per-env arrays. Every
    # other attribute (model, geometry, spaces, ...) is one object shared by all the sub-envs.
    PER_ENV_ATTRIBUTES: ClassVar[dict[str, str]] = {
        "state": "states",
        "steps": "steps",
        "cost_episode": "ep_cost",
        "np_random": "_rngs",
    }

    def _all_or_refuse(self, idx: list[int], what: str) -> None:
        if sorted(set(idx)) != list(range(self.num_envs)):
            raise ValueError(
                f"{what} is shared by all {self.num_envs} sub-envs of LearnedModelVecEnv: use indices=None "
                f"(per sub-env: the attributes {sorted(self.PER_ENV_ATTRIBUTES)} and the method 'reset')"
            )

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Sub-env ``i``'s value for each index: its row of a per-env array, else the shared attribute."""
        idx = self._indices(indices)
        if attr_name in self.PER_ENV_ATTRIBUTES:
            values = getattr(self, self.PER_ENV_ATTRIBUTES[attr_name])
            if attr_name == "np_random":
                return [values[i] for i in idx]
            return [values[i].copy() if values.ndim > 1 else values[i].item() for i in idx]
        value = getattr(self, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set a per-env attribute for the given sub-envs only; a shared one only for all of them."""
        idx = self._indices(indices)
        if attr_name == "np_random":
            if not isinstance(value, np.random.Generator):
                raise TypeError(f"np_random must be a numpy Generator, got {type(value).__name__}")
            for i in idx:
                self._rngs[i] = value
        elif attr_name in self.PER_ENV_ATTRIBUTES:
            values = getattr(self, self.PER_ENV_ATTRIBUTES[attr_name])
            for i in idx:
                values[i] = value
        else:
            self._all_or_refuse(idx, f"attribute {attr_name!r}")
            setattr(self, attr_name, value)

    def _reset_sub_env(
        self, i: int, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset sub-env ``i`` alone, as ``LearnedModelEnv.reset(seed=, options=)`` does."""
        if seed is not None:
            self._rngs[i] = seeding.np_random(seed)[0]
        self._reset_one(i, options)
        self.reset_infos[i] = {"cost_episode": 0.0}
        return self.observation_from_state(self.states[i]), {"cost_episode": 0.0}

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """``reset`` runs per sub-env (only those in ``indices``); another method, shared by all the
        sub-envs, runs once and only for ``indices=None`` (or all of them), its result given for each."""
        idx = self._indices(indices)
        if method_name == "reset":
            return [self._reset_sub_env(i, *method_args, **method_kwargs) for i in idx]
        self._all_or_refuse(idx, f"method {method_name!r}")
        result = getattr(self, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]
