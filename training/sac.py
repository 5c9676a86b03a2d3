"""SAC in plain torch on batched learnt-model envs, trained on the networks of an SB3 ``SAC`` object.

``train_sac`` is the default trainer of ``training.agent.train_policy`` (``PolicyConfig.trainer =
"torch"``). It steps ``n_envs`` learnt-model envs together (``LearnedModelVecEnv.step_arrays``: one
batched model call, no info dicts) and after each vector step makes ``gradient_steps`` SAC updates
(:class:`SACUpdater`: SB3's losses, fused twin critics) on minibatches of its replay buffer. The networks
are those of an SB3 ``SAC("MlpPolicy", ...)`` object, so every checkpoint is an ordinary SB3 zip
(``SAC.load``, ``training.policy.load_policy``) whose deterministic action is this actor's
``tanh(mu(latent_pi(obs)))``, scaled to the action box. SB3's own ``learn`` spends more time on its
per-step bookkeeping than on the arithmetic of these small networks (``benchmarks/sac.py`` measures
both side by side).

The rewards the critics learn from are the env's, with the Euclidean progress term replaced by the
potential-based shaping of ``training.shaping`` (``PolicyConfig.shaping = "geodesic"``; None: the env's
rewards as they are). A time-limit truncation bootstraps from the state it ended in; a termination
(collision, goal, out of the arena) does not. The env's reward, termination and every report (returns,
success, evaluations) are the env's own.
"""

from __future__ import annotations

import logging
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3 import SAC

from safe_nav_core.interfaces import DynamicsModel
from training.checkpoints import checkpoint_name, save_sb3_atomic
from training.envs import EnvSpec
from training.model_env import LearnedModelVecEnv, StartSampler, resolve_spec
from training.networks import net_arch_for

log = logging.getLogger(__name__)

SHAPINGS = (None, "geodesic")
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SB3's clamp of the actor's log std
SQUASH_EPS = 1e-6  # SB3's epsilon in the tanh correction of the log density


class ReplayBuffer:
    """A ring buffer of float32 transitions ``(obs, action in [-1, 1], reward, next obs, discount)``: the
    target of a transition is ``reward + discount * V(next obs)`` (``discount`` 0 after a termination)."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int) -> None:
        self.capacity = int(capacity)
        self.obs = torch.zeros(self.capacity, obs_dim)
        self.next_obs = torch.zeros(self.capacity, obs_dim)
        self.actions = torch.zeros(self.capacity, action_dim)
        self.rewards = torch.zeros(self.capacity, 1)
        self.discounts = torch.zeros(self.capacity, 1)
        self.pos = 0
        self.size = 0

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_obs: np.ndarray,
            discounts: np.ndarray) -> None:
        n = len(obs)
        if n == 0:
            return
        idx = torch.from_numpy((self.pos + np.arange(n)) % self.capacity)
        t = torch.from_numpy
        self.obs[idx] = t(np.asarray(obs, dtype=np.float32))
        self.actions[idx] = t(np.asarray(actions, dtype=np.float32))
        self.rewards[idx, 0] = t(np.asarray(rewards, dtype=np.float32))
        self.next_obs[idx] = t(np.asarray(next_obs, dtype=np.float32))
        self.discounts[idx, 0] = t(np.asarray(discounts, dtype=np.float32))
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        idx = torch.randint(0, self.size, (batch,), generator=generator)
        return self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx], self.discounts[idx]


class TwinQ(torch.nn.Module):
    """SB3's twin critics (``critic.q_networks``: two ReLU MLPs of ``cat(obs, action)``) as one stack of
    batched matrix products: ``forward`` gives both Q values, ``(2, B, 1)``, in one pass. ``store_to``
    copies the weights back into an SB3 ``ContinuousCritic`` (``Linear`` keeps ``(out, in)``; here each
    layer is ``(2, in, out)``), so that a checkpoint holds them as SB3 does."""

    def __init__(self, critic: torch.nn.Module) -> None:
        super().__init__()
        nets = list(critic.q_networks)
        if len(nets) != 2:
            raise ValueError(f"TwinQ needs SB3's two critics, got {len(nets)}")
        kinds = {type(m) for net in nets for m in net}
        if kinds - {torch.nn.Linear, torch.nn.ReLU}:
            names = sorted(k.__name__ for k in kinds)
            raise ValueError(f"TwinQ fuses ReLU MLP critics only, got layers {names}")
        layers = [[m for m in net if isinstance(m, torch.nn.Linear)] for net in nets]
        self.weights = torch.nn.ParameterList(
            torch.nn.Parameter(torch.stack([q[i].weight.detach().T for q in layers]).contiguous())
            for i in range(len(layers[0])))
        self.biases = torch.nn.ParameterList(
            torch.nn.Parameter(torch.stack([q[i].bias.detach()[None] for q in layers]).contiguous())
            for i in range(len(layers[0])))

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, actions], dim=1).expand(2, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x

    def min_q(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        q = self(obs, actions)
        return torch.minimum(q[0], q[1])

    @torch.no_grad()
    def store_to(self, critic: torch.nn.Module) -> None:
        for k, net in enumerate(critic.q_networks):
            linears = [m for m in net if isinstance(m, torch.nn.Linear)]
            for lin, w, b in zip(linears, self.weights, self.biases, strict=True):
                lin.weight.copy_(w[k].T)
                lin.bias.copy_(b[k, 0])


class SACUpdater:
    """SAC's update (Haarnoja et al. 2018, with SB3's choices: twin critics and their Polyak-averaged
    targets, the squashed Gaussian actor, the learnt entropy coefficient) on the networks of an SB3
    ``SAC`` object, in plain torch. The actor loss back-propagates into the actor's weights only, and
    the target update is one fused ``lerp``. ``target_entropy`` None: SB3's ``-dim(A)``."""

    def __init__(self, agent: SAC, learning_rate: float, gamma: float, tau: float,
                 generator: torch.Generator, target_entropy: float | None = None) -> None:
        self.agent = agent
        self.actor = agent.actor
        self.critic = TwinQ(agent.critic)
        self.critic_target = TwinQ(agent.critic_target)
        self.log_alpha = agent.log_ent_coef
        if target_entropy is not None:
            agent.target_entropy = float(target_entropy)
        self.target_entropy = float(agent.target_entropy)
        self.gamma, self.tau, self.gen = float(gamma), float(tau), generator
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.target_params = list(self.critic_target.parameters())
        # the SB3 object's optimizers are replaced, so that a saved zip holds the state actually used
        self.actor.optimizer = torch.optim.Adam(self.actor_params, lr=learning_rate, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic_params, lr=learning_rate, fused=True)
        agent.ent_coef_optimizer = torch.optim.Adam([self.log_alpha], lr=learning_rate, fused=True)
        self.alpha_optimizer = agent.ent_coef_optimizer
        self.updates = 0
        self.last_losses: dict[str, float] = {}

    def sync(self) -> None:
        """Write the fused critics' weights into the SB3 object's critic and target (before a save)."""
        self.critic.store_to(self.agent.critic)
        self.critic_target.store_to(self.agent.critic_target)

    def sample_actions(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Squashed-Gaussian actions in [-1, 1] and their log densities (the tanh change of variables)."""
        latent = self.actor.latent_pi(obs)
        mean = self.actor.mu(latent)
        log_std = self.actor.log_std(latent).clamp(LOG_STD_MIN, LOG_STD_MAX)
        noise = torch.randn(mean.shape, generator=self.gen)
        a = torch.tanh(mean + log_std.exp() * noise)
        log_prob = (-0.5 * noise.square() - log_std - 0.5 * math.log(2.0 * math.pi)).sum(dim=1, keepdim=True)
        log_prob = log_prob - torch.log(1.0 - a.square() + SQUASH_EPS).sum(dim=1, keepdim=True)
        return a, log_prob

    def deterministic_actions(self, obs: torch.Tensor) -> torch.Tensor:
        """The actor's deterministic action in [-1, 1], ``tanh(mu(latent_pi(obs)))`` (SB3's)."""
        return torch.tanh(self.actor.mu(self.actor.latent_pi(obs)))

    def critic_loss(self, batch: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """The critics' TD loss on ``batch`` with the current networks (no update)."""
        obs, actions, rewards, next_obs, discounts = batch
        with torch.no_grad():
            next_a, next_log_prob = self.sample_actions(next_obs)
            alpha = self.log_alpha.exp()
            q_next = self.critic_target.min_q(next_obs, next_a) - alpha * next_log_prob
            target = rewards + discounts * q_next
        return F.mse_loss(self.critic(obs, actions), target.expand(2, -1, -1))

    def update(self, batch: tuple[torch.Tensor, ...]) -> None:
        obs, actions, rewards, next_obs, discounts = batch
        n = len(obs)
        # the actor on obs and next obs in one pass (the next-obs half only feeds the detached target)
        a_both, logp_both = self.sample_actions(torch.cat([obs, next_obs]))
        a_pi, log_prob = a_both[:n], logp_both[:n]
        # entropy coefficient first, as SB3 does (its loss sees log_prob detached)
        alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_optimizer.step()
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            next_a, next_log_prob = a_both[n:].detach(), logp_both[n:].detach()
            q_next = self.critic_target.min_q(next_obs, next_a) - alpha * next_log_prob
            target = rewards + discounts * q_next
        critic_loss = F.mse_loss(self.critic(obs, actions), target.expand(2, -1, -1))  # 0.5 (mse1 + mse2)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()
        # actor: the critics after their step, gradients into the actor's weights only
        actor_loss = (alpha * log_prob - self.critic.min_q(obs, a_pi)).mean()
        self.actor.optimizer.zero_grad(set_to_none=True)
        actor_loss.backward(inputs=self.actor_params)
        self.actor.optimizer.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.target_params, self.critic_params, self.tau)
        self.updates += 1


def exploring_starts(geometry: Any, share: float, base: StartSampler | None = None,
                     clearance: float = 0.1) -> StartSampler:
    """A start sampler: with probability ``share`` a state uniform over the arena box (over every
    dimension, a periodic one included) at least ``clearance`` from C and outside the goal, else
    ``base(rng, 1)`` (None: uniform in S0)."""
    lo, hi = np.asarray(geometry.arena_lo, float), np.asarray(geometry.arena_hi, float)
    lo, hi = np.maximum(lo, geometry.hard_lo), np.minimum(hi, geometry.hard_hi)

    def sample(rng: np.random.Generator, count: int) -> np.ndarray:
        out = []
        for _ in range(count):
            if rng.random() >= share:
                s0 = base(rng, 1) if base is not None else geometry.initial_set.sample(rng, 1)
                out.append(np.asarray(s0, dtype=np.float64).reshape(-1))
                continue
            while True:
                s = rng.uniform(lo, hi)[None]
                if geometry.sdf_unsafe(s)[0] > clearance and not geometry.in_goal(s)[0]:
                    out.append(s[0])
                    break
        return np.asarray(out)

    return sample


def make_sb3_sac(env: Any, config: Any, seed: int) -> SAC:
    """The SB3 ``SAC`` object whose networks :func:`train_sac` trains and saves (its own replay buffer
    is not used: one slot)."""
    return SAC("MlpPolicy", env, learning_rate=config.learning_rate, buffer_size=1,
               learning_starts=config.learning_starts, batch_size=config.batch_size, gamma=config.gamma,
               tau=config.tau, train_freq=1, gradient_steps=config.gradient_steps,
               ent_coef=f"auto_{float(config.initial_alpha)!r}",
               policy_kwargs={"net_arch": list(net_arch_for(config, env.geometry))}, seed=seed, device="cpu",
               verbose=0)


def train_sac(
    model: DynamicsModel,
    out_dir: str | os.PathLike[str],
    config: Any,
    seed: int = 0,
    spec: EnvSpec | None = None,
    start_sampler: StartSampler | None = None,
    progress: bool = False,
    save: Any = None,
) -> tuple[SAC, dict[str, Any]]:
    """SAC with ``config`` (a ``training.agent.PolicyConfig``) on ``model``; ``out_dir/policy_ep{N}.zip``
    saved (with ``save(agent, path)``) as soon as N episodes of all the envs have ended, for N in
    ``config.episodes``; training stops at the last one (or on Ctrl-C, keeping what was saved).
    Returns the SB3 object and the figures of ``training.agent.PolicyReport``."""
    from training.shaping import geodesic_potential

    save = save or save_sb3_atomic
    spec = resolve_spec(model, spec)
    geometry = spec.geometry
    if config.explore_starts > 0.0:
        start_sampler = exploring_starts(geometry, config.explore_starts, start_sampler)
    vec = LearnedModelVecEnv(model, config.n_envs, spec=spec, start_sampler=start_sampler, seed=seed)
    agent = make_sb3_sac(vec, config, seed)
    targets = sorted(set(int(e) for e in config.episodes))
    if not targets or targets[0] < 1:
        raise ValueError(f"checkpoint episode counts must be >= 1, got {config.episodes}")
    if config.shaping not in SHAPINGS:
        raise ValueError(f"PolicyConfig.shaping must be one of {SHAPINGS}, got {config.shaping!r}")
    potential = geodesic_potential(geometry) if config.shaping is not None else None
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    sac = SACUpdater(agent, config.learning_rate, config.gamma, config.tau, gen, config.target_entropy)
    low, high = vec.action_space.low.astype(np.float64), vec.action_space.high.astype(np.float64)
    buffer = ReplayBuffer(config.buffer_size, int(np.prod(vec.observation_space.shape)), len(low))
    # enough steps for the last checkpoint even if every episode runs to the time limit
    budget = (targets[-1] + config.n_envs) * spec.max_episode_steps + config.learning_starts
    out = Path(out_dir)
    saved: dict[int, Path] = {}
    returns: list[float] = []
    costs: list[float] = []
    successes: list[bool] = []
    episodes = steps = 0
    bar = None
    if progress:
        from safe_nav_core.progress import progress_bar

        bar = progress_bar(targets[-1], "SAC in the learnt model", "episode", leave=False)
    start = time.perf_counter()
    interrupted = False
    vec.reset()
    try:
        while len(saved) < len(targets) and steps < budget:
            states = vec.states.copy()
            obs = vec.observation_from_state(states)
            if steps < config.learning_starts:
                scaled = rng.uniform(-1.0, 1.0, size=(config.n_envs, len(low)))
            else:
                with torch.no_grad():
                    scaled = sac.sample_actions(torch.from_numpy(obs))[0].numpy().astype(np.float64)
            step = vec.step_arrays(np.clip(low + 0.5 * (scaled + 1.0) * (high - low), low, high))
            reward = step.outcome.reward
            if potential is not None:
                reward = potential.shaped_rewards(geometry, 1.0, states, step.next_states, reward)
            buffer.add(obs, scaled, reward, step.next_obs, config.gamma * ~step.terminated)
            steps += config.n_envs
            for i in np.flatnonzero(step.dones):
                episodes += 1
                returns.append(float(step.episode_return[i]))
                costs.append(float(step.episode_cost[i]))
                successes.append(bool(step.outcome.success[i]))
                if bar is not None:
                    recent = returns[-20:]
                    bar.set_postfix_str(f"mean return of the last {len(recent)} {np.mean(recent):.1f}",
                                        refresh=False)
                    bar.update(1)
            agent.num_timesteps = steps
            for target in targets:
                if target not in saved and episodes >= target:
                    sac.sync()
                    agent._n_updates = sac.updates
                    saved[target] = save(agent, out / checkpoint_name(target))
            if steps >= config.learning_starts and len(saved) < len(targets):
                for _ in range(config.gradient_steps):
                    sac.update(buffer.sample(config.batch_size, gen))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if bar is not None:
            bar.close()
    sac.sync()
    agent._n_updates = sac.updates
    return agent, {"saved": saved, "episodes": episodes, "timesteps": steps, "updates": sac.updates,
                   "seconds": time.perf_counter() - start, "interrupted": interrupted, "returns": returns,
                   "costs": costs, "successes": successes}


__all__ = ["ReplayBuffer", "SACUpdater", "TwinQ", "make_sb3_sac", "train_sac"]
