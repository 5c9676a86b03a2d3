"""Policy training with stable-baselines3 on the learnt model, with episode-count checkpoints.

Algorithm: SAC, chosen by measurement (SafeLandNav-v0, a 1000-sample model, 64x64 networks, one torch
thread, success = reaching the goal in the real env from 50 random S0 starts):

- SAC, 4 learnt-model envs, 2 gradient steps per vector step, gamma 0.98 (the defaults below): 0% at
  100 episodes, 100% at 300 and at 600 episodes for seeds 0 and 1; seed 2 stalls in front of obstacle 2
  (0% at 600; with gamma 0.99 seed 2 reaches 100% but seed 0 stalls: the task sits on a local optimum
  of the progress reward, and which seeds escape it varies). About 3.5 min for 600 episodes on 2 idle
  cores. With 1 gradient step per vector step (4 or 8 envs) seed 0 stalled too (0% at 600).
- PPO (64x64, batch 256): 100% at 600 episodes with 8 envs x 256 steps per rollout, but 0% even after
  2000 episodes with 4 envs x 128 steps; and with on-policy rollouts of thousands of steps, its
  checkpoints after 100 and 300 episodes have had only a handful of updates.

SAC, off-policy, reuses every transition and learns the task within the paper's 600 episodes with one
setting for most seeds, so it is the default; any SB3 algorithm can still be trained on
``LearnedModelVecEnv`` by hand and verified through ``training.policy.load_policy``.

``train_policy`` runs SAC on a ``LearnedModelVecEnv`` (one batched model call per step for all its
envs) and saves ``policy_ep{N}.zip`` atomically as soon as ``N`` episodes have ended in the learnt model
(the paper samples policies after 100, 300 and 600 episodes). Ctrl-C stops training and keeps every
checkpoint already written. Reward and termination are those of the real env (``step_outcome``); they
are not changed here.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

from safe_nav_core.interfaces import DynamicsModel, StatePolicy
from safe_nav_core.io import atomic_write
from training.envs import EnvSpec, config_of, make_env
from training.model_env import LearnedModelVecEnv, StartSampler, resolve_spec
from training.policy import SB3StatePolicy

log = logging.getLogger(__name__)


def checkpoint_name(episodes: int) -> str:
    return f"policy_ep{episodes}.zip"


def save_sb3_atomic(model: Any, path: str | os.PathLike[str]) -> Path:
    """``model.save`` to a temporary ``.zip`` next to ``path``, then rename onto ``path``."""
    return atomic_write(path, lambda tmp: model.save(tmp), suffix=".zip")


class EpisodeCheckpointCallback(BaseCallback):
    """Save the model after given numbers of finished episodes; stop after the last one."""

    def __init__(self, episodes: tuple[int, ...], out_dir: str | os.PathLike[str], progress: bool = False):
        super().__init__(verbose=0)
        if not episodes or any(e < 1 for e in episodes):
            raise ValueError(f"checkpoint episode counts must be >= 1, got {episodes}")
        self.targets = sorted(set(int(e) for e in episodes))
        self.out_dir = Path(out_dir)
        self.episodes = 0
        self.saved: dict[int, Path] = {}
        self.returns: list[float] = []
        self.costs: list[float] = []
        self.successes: list[bool] = []
        self._progress = progress
        self._bar: Any = None

    def _on_training_start(self) -> None:
        if self._progress:  # a bar in a terminal, else a line every tenth of the episodes
            from safe_nav_core.progress import progress_bar

            self._bar = progress_bar(self.targets[-1], "SAC in the learnt model", "episode", leave=False)

    def _on_step(self) -> bool:
        dones = self.locals["dones"]
        infos = self.locals["infos"]
        for done, info in zip(dones, infos, strict=True):
            if not done:
                continue
            self.episodes += 1
            ep = info.get("episode", {})
            self.returns.append(float(ep.get("r", np.nan)))
            self.costs.append(float(info.get("cost_episode", 0.0)))
            self.successes.append(bool(info.get("is_success", False)))
            if self._bar is not None:
                recent = self.returns[-20:]
                self._bar.set_postfix_str(f"mean return of the last {len(recent)} {np.nanmean(recent):.1f}",
                                          refresh=False)
                self._bar.update(1)
            for target in self.targets:
                if target not in self.saved and self.episodes >= target:
                    self.saved[target] = save_sb3_atomic(self.model, self.out_dir / checkpoint_name(target))
        return len(self.saved) < len(self.targets)

    def _on_training_end(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


@dataclass(frozen=True)
class PolicyConfig:
    """SAC on ``n_envs`` learnt-model envs; sizes picked for a few CPU minutes per 600 episodes."""

    episodes: tuple[int, ...] = (100, 300, 600)
    n_envs: int = 4
    learning_rate: float = 1e-3
    buffer_size: int = 100_000
    learning_starts: int = 1000
    batch_size: int = 256
    gamma: float = 0.98
    tau: float = 0.02
    train_freq: int = 1
    gradient_steps: int = 2
    net_arch: tuple[int, ...] = (64, 64)
    threads: int | None = 1


@dataclass
class PolicyReport:
    checkpoints: dict[int, str]
    episodes: int
    timesteps: int
    seconds: float
    interrupted: bool
    mean_return_last100: float
    collisions_per_episode_last100: float
    success_rate_last100: float
    config: dict[str, Any] = field(default_factory=dict)


def make_agent(vec_env: LearnedModelVecEnv, config: PolicyConfig, seed: int) -> SAC:
    return SAC(
        "MlpPolicy",
        vec_env,
        learning_rate=config.learning_rate,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        gamma=config.gamma,
        tau=config.tau,
        train_freq=config.train_freq,
        gradient_steps=config.gradient_steps,
        policy_kwargs={"net_arch": list(config.net_arch)},
        seed=seed,
        device="cpu",
        verbose=0,
    )


def train_policy(
    model: DynamicsModel,
    out_dir: str | os.PathLike[str],
    config: PolicyConfig | None = None,
    seed: int = 0,
    spec: EnvSpec | None = None,
    start_sampler: StartSampler | None = None,
    progress: bool = False,
) -> tuple[SAC, PolicyReport]:
    """Train SAC on the learnt model; checkpoints ``out_dir/policy_ep{N}.zip`` for N in config.episodes.

    ``spec`` None: the env the model was trained on (``env_spec(model.env_id, model.env_config)``)."""
    config = config or PolicyConfig()
    from training.threads import set_torch_threads

    set_torch_threads(config.threads)
    spec = resolve_spec(model, spec)
    vec = LearnedModelVecEnv(model, config.n_envs, spec=spec, start_sampler=start_sampler, seed=seed)
    agent = make_agent(vec, config, seed)
    callback = EpisodeCheckpointCallback(config.episodes, out_dir, progress=progress)
    # enough steps for the last checkpoint even if every episode runs to the time limit
    budget = (max(config.episodes) + config.n_envs) * spec.max_episode_steps + config.learning_starts
    start = time.perf_counter()
    interrupted = False
    try:
        agent.learn(total_timesteps=budget, callback=callback)
    except KeyboardInterrupt:
        interrupted = True
    last = slice(-100, None)
    report = PolicyReport(
        checkpoints={k: str(v) for k, v in sorted(callback.saved.items())},
        episodes=callback.episodes,
        timesteps=int(agent.num_timesteps),
        seconds=time.perf_counter() - start,
        interrupted=interrupted,
        mean_return_last100=float(np.mean(callback.returns[last])) if callback.returns else float("nan"),
        collisions_per_episode_last100=float(np.mean(callback.costs[last]))
        if callback.costs
        else float("nan"),
        success_rate_last100=float(np.mean(callback.successes[last])) if callback.successes else float("nan"),
        config=asdict(config),
    )
    log.info("train-policy: %d episodes, %d steps in %.0f s%s; checkpoints %s", report.episodes,
             report.timesteps, report.seconds, " (interrupted)" if interrupted else "",
             sorted(report.checkpoints))
    return agent, report


# -------------------------------------------------------------------- evaluation
@dataclass
class EvalReport:
    """Closed-loop episodes of a policy: from ``starts``, until termination or the time limit."""

    episodes: int
    mean_return: float
    success_rate: float
    collision_rate: float
    out_of_arena_rate: float
    mean_length: float

    def line(self) -> str:
        return (
            f"return {self.mean_return:.2f}, success {self.success_rate:.0%}, "
            f"collisions/episode {self.collision_rate:.2f}, out of arena {self.out_of_arena_rate:.0%}"
        )


def evaluate_real(
    policy: StatePolicy, env_id: str, starts: np.ndarray, env_config: Any = None
) -> EvalReport:
    """Run ``policy`` (a function of the env's state) in the real env ``env_id`` with the configuration
    ``env_config`` (an env, an ``EnvSpec`` or a dict; None: the defaults) from every start (one env per
    start, stepped in lockstep)."""
    config = config_of(env_config)
    envs = [make_env(env_id, config) for _ in range(len(starts))]
    try:
        for e, s in zip(envs, starts, strict=True):
            e.reset(options={"initial_state": s})
        active = np.ones(len(envs), dtype=bool)
        ret = np.zeros(len(envs))
        length = np.zeros(len(envs), dtype=int)
        success = np.zeros(len(envs), dtype=bool)
        collision = np.zeros(len(envs), dtype=bool)
        out = np.zeros(len(envs), dtype=bool)
        while active.any():
            idx = np.flatnonzero(active)
            actions = policy(np.array([envs[i].unwrapped.state for i in idx]))
            for i, a in zip(idx, actions, strict=True):
                _, r, term, trunc, info = envs[i].step(a)
                ret[i] += r
                length[i] += 1
                if term or trunc:
                    active[i] = False
                    success[i] = info["is_success"]
                    collision[i] = info["collision"]
                    out[i] = info["out_of_arena"]
    finally:
        for e in envs:
            e.close()
    return _eval_report(ret, length, success, collision, out)


def evaluate_model(
    policy: StatePolicy, model: DynamicsModel, starts: np.ndarray, spec: EnvSpec | None = None
) -> EvalReport:
    """Run ``policy`` in the learnt model from every start (batched); ``spec`` None: the model's env."""
    spec = resolve_spec(model, spec)
    vec = LearnedModelVecEnv(model, len(starts), spec=spec)
    vec.set_options([{"initial_state": s} for s in starts])
    obs = vec.reset()
    n = len(starts)
    active = np.ones(n, dtype=bool)
    ret = np.zeros(n)
    length = np.zeros(n, dtype=int)
    success = np.zeros(n, dtype=bool)
    collision = np.zeros(n, dtype=bool)
    out = np.zeros(n, dtype=bool)
    while active.any():
        obs, rewards, dones, infos = vec.step(policy(vec.states.copy()))
        ret[active] += rewards[active]
        length[active] += 1
        for i in np.flatnonzero(dones & active):
            success[i] = infos[i]["is_success"]
            collision[i] = infos[i]["collision"]
            out[i] = infos[i]["out_of_arena"]
            active[i] = False
    return _eval_report(ret, length, success, collision, out)


def _eval_report(ret, length, success, collision, out) -> EvalReport:  # noqa: ANN001
    return EvalReport(
        episodes=len(ret),
        mean_return=float(np.mean(ret)),
        success_rate=float(np.mean(success)),
        collision_rate=float(np.mean(collision)),
        out_of_arena_rate=float(np.mean(out)),
        mean_length=float(np.mean(length)),
    )


def initial_states(spec_or_geometry: Any, count: int, seed: int) -> np.ndarray:
    """``count`` starts drawn uniformly from S0 (seeded)."""
    from safe_nav_envs.starts import sample_starts

    geometry = getattr(spec_or_geometry, "geometry", spec_or_geometry)
    return sample_starts(geometry, count, np.random.default_rng(seed))


__all__ = [
    "EpisodeCheckpointCallback",
    "EvalReport",
    "PolicyConfig",
    "PolicyReport",
    "SB3StatePolicy",
    "checkpoint_name",
    "evaluate_model",
    "evaluate_real",
    "initial_states",
    "save_sb3_atomic",
    "train_policy",
]
