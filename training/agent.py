"""Policy training on the learnt model: SAC, with episode-count checkpoints saved as SB3 zips.

``train_policy`` trains SAC (Haarnoja et al. 2018) on a learnt model with ``PolicyConfig``:

- **the default** (``trainer="torch"``, ``training.sac.train_sac``): SB3's SAC losses in plain torch on
  the networks of an SB3 ``SAC`` object, 16 learnt-model envs stepped together with one batched model
  call, 1 update per vector step, gamma 0.9, the entropy coefficient starting at 0.05, and the
  progress term of the reward measured along the geodesic to the goal (``training.shaping``). Every
  checkpoint is an ordinary SB3 zip (``SAC.load``, ``training.policy.load_policy``) whose
  deterministic action is the trained actor's.
- **the paper's** (``PolicyConfig.paper()``, ``trainer="sb3"``): SB3's own ``SAC.learn`` on 4 envs, 2
  gradient steps per vector step, gamma 0.98, the env's reward. ``safe-nav reproduce`` trains with it,
  so the README's Results tables stay what they were (its policies are bitwise those of before).

Why the default changed (measured on SafeLandNav-v0, 1000-sample models, one torch thread, success =
reaching the goal in the real env from 100 S0 starts; README, Training): with the paper's settings the
5-member model's controller, and some seeds of the single model's, reach none of the starts. Two causes:
(1) the Euclidean progress reward makes "straight at the goal, then along obstacle 2's face" a local
optimum; (2) with gamma 0.98-0.99 a state's value is mostly progress still to come, which waiting only
discounts, so driving at full speed beats slowing down by about (1 - gamma) of the value: SAC's critic
errors are larger, and its controllers slow down and run out of the 100 steps. The geodesic progress
removes (1) and makes the greedy route the right one, so a short horizon (gamma 0.9) loses nothing and
widens the gap between hurrying and waiting (2); with the entropy coefficient starting at 0.05 instead
of SB3's 1.0 the policy stops acting at random within the first 100 episodes instead of after 300.
PPO was tried before SAC and needed settings that made it fragile (600 episodes with 8 envs x 256
steps per rollout; 0 % after 2000 episodes with 4 envs x 128 steps).

``policy_ep{N}.zip`` is saved atomically as soon as ``N`` episodes have ended in the learnt model (the
paper samples policies after 100, 300 and 600 episodes). Ctrl-C stops training and keeps every
checkpoint already written. The reward, termination and ``info`` of the learnt-model envs are those of
the real env (``step_outcome``); the shaping changes only what the critics learn from. Any SB3
algorithm can still be trained on ``LearnedModelVecEnv`` by hand and verified through
``training.policy.load_policy``.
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
from training.checkpoints import checkpoint_name, save_sb3_atomic
from training.envs import EnvSpec, config_of, make_env
from training.model_env import LearnedModelVecEnv, StartSampler, resolve_spec
from training.networks import DEFAULT_NET_ARCH, HEADING_NET_ARCH, net_arch_for  # noqa: F401
from training.policy import SB3StatePolicy

log = logging.getLogger(__name__)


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
    """SAC on ``n_envs`` learnt-model envs stepped together (the module docstring says why these).

    ``trainer``: ``"torch"`` (``training.sac.train_sac``: SB3's SAC losses in plain torch, the default)
    or ``"sb3"`` (SB3's own ``SAC.learn``; what :meth:`paper` sets). Both make ``gradient_steps`` updates
    after each step of all ``n_envs`` envs, once ``learning_starts`` transitions of uniform random
    actions are in the buffer. The torch trainer's own options: ``shaping`` (``"geodesic"``: the
    progress term measured along the geodesic, ``training.shaping``, in the transitions SAC learns
    from; None: the env's reward), ``target_entropy`` (None: SB3's ``-dim(A)``), ``initial_alpha`` (the
    entropy coefficient's start; SB3's is 1.0) and ``explore_starts`` (the share of learnt-model
    episodes that start anywhere in the free arena instead of in S0; ``training.sac.exploring_starts``).
    ``net_arch`` None: :func:`net_arch_for` the env (64 x 64, or 256 x 256 for a robot with a heading)."""

    episodes: tuple[int, ...] = (100, 300, 600)
    n_envs: int = 16
    learning_rate: float = 1e-3
    buffer_size: int = 100_000
    learning_starts: int = 1000
    batch_size: int = 256
    gamma: float = 0.9
    tau: float = 0.02
    train_freq: int = 1
    gradient_steps: int = 1
    net_arch: tuple[int, ...] | None = None
    threads: int | None = 1
    trainer: str = "torch"
    shaping: str | None = "geodesic"
    target_entropy: float | None = None
    explore_starts: float = 0.0
    initial_alpha: float = 0.05

    def __post_init__(self) -> None:
        if self.trainer not in TRAINERS:
            raise ValueError(f"PolicyConfig.trainer must be one of {TRAINERS}, got {self.trainer!r}")
        torch_only = {"shaping": None, "target_entropy": None, "initial_alpha": 1.0, "explore_starts": 0.0}
        changed = [k for k, v in torch_only.items() if getattr(self, k) != v]
        if self.trainer == "sb3" and changed:
            raise ValueError(f"PolicyConfig.{', '.join(changed)} need trainer='torch' (SB3's learn takes "
                             "SB3's defaults and the env's reward): start from PolicyConfig.paper()")
        if self.trainer == "torch" and self.train_freq != 1:
            raise ValueError("the torch trainer updates after every vector step: train_freq must be 1")

    @classmethod
    def paper(cls, **overrides: Any) -> PolicyConfig:
        """The configuration every controller of the README's Results tables was trained with (SB3's own
        SAC loop, 4 envs, 2 updates per vector step, gamma 0.98, the env's rewards); ``safe-nav
        reproduce`` uses it, so its policies stay bitwise what they were. ``overrides``: fields to set."""
        return cls(**{**PAPER_POLICY, **overrides})


TRAINERS = ("torch", "sb3")
# the paper's (the reproduction's) SAC settings: PolicyConfig's defaults before the torch trainer
PAPER_POLICY: dict[str, Any] = {
    "n_envs": 4, "learning_rate": 1e-3, "buffer_size": 100_000, "learning_starts": 1000, "batch_size": 256,
    "gamma": 0.98, "tau": 0.02, "train_freq": 1, "gradient_steps": 2, "net_arch": (64, 64), "threads": 1,
    "trainer": "sb3", "shaping": None, "target_entropy": None, "explore_starts": 0.0, "initial_alpha": 1.0,
}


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
        policy_kwargs={"net_arch": list(net_arch_for(config, vec_env.geometry))},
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

    ``config.trainer`` picks the loop (``training.sac.train_sac``, or SB3's ``learn`` for
    ``PolicyConfig.paper()``). ``spec`` None: the env the model was trained on
    (``env_spec(model.env_id, model.env_config)``)."""
    config = config or PolicyConfig()
    from training.threads import set_torch_threads

    set_torch_threads(config.threads)
    spec = resolve_spec(model, spec)
    if config.trainer == "torch":
        from training.sac import train_sac

        agent, run = train_sac(model, out_dir, config, seed, spec, start_sampler, progress)
        saved, returns, costs, successes = run["saved"], run["returns"], run["costs"], run["successes"]
        episodes, timesteps, seconds, interrupted = (run["episodes"], run["timesteps"], run["seconds"],
                                                     run["interrupted"])
    else:
        agent, saved, returns, costs, successes, seconds, interrupted = _train_sb3(
            model, out_dir, config, seed, spec, start_sampler, progress)
        episodes, timesteps = len(returns), int(agent.num_timesteps)
    last = slice(-100, None)
    report = PolicyReport(
        checkpoints={k: str(v) for k, v in sorted(saved.items())},
        episodes=episodes,
        timesteps=timesteps,
        seconds=seconds,
        interrupted=interrupted,
        mean_return_last100=float(np.mean(returns[last])) if returns else float("nan"),
        collisions_per_episode_last100=float(np.mean(costs[last])) if costs else float("nan"),
        success_rate_last100=float(np.mean(successes[last])) if successes else float("nan"),
        config=asdict(config),
    )
    log.info("train-policy: %d episodes, %d steps in %.0f s%s; checkpoints %s", report.episodes,
             report.timesteps, report.seconds, " (interrupted)" if interrupted else "",
             sorted(report.checkpoints))
    return agent, report


def _train_sb3(model: DynamicsModel, out_dir: str | os.PathLike[str], config: PolicyConfig, seed: int,
               spec: EnvSpec, start_sampler: StartSampler | None, progress: bool) -> tuple[Any, ...]:
    """SB3's own ``SAC.learn`` (``trainer="sb3"``, the paper's path, unchanged)."""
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
    return (agent, callback.saved, callback.returns, callback.costs, callback.successes,
            time.perf_counter() - start, interrupted)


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
