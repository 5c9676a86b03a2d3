"""The SAC phase of ``safe-nav run`` / ``train-policy`` against plain stable-baselines3 SAC with its defaults.

Side by side in one process, on the same learnt model and one torch thread:

1. ours: ``training.agent.train_policy`` with the default ``PolicyConfig`` (``training.sac``: 16
   learnt-model envs stepped together, SB3's SAC losses in plain torch, the geodesic shaping) until the
   last checkpoint (600 episodes in the learnt model): its wall time and its number of env steps N;
2. SB3: ``SAC("MlpPolicy", LearnedModelEnv(model))`` with every default (256x256 networks, one env, one
   gradient step per env step, batch 256, learning starts at 100 steps), trained in chunks of
   ``--chunk`` steps for ``--sb3-fraction`` of N steps (all N take the better part of an hour on 2
   cores). Its time for N steps is its first chunk plus the median seconds per step of the later chunks
   times the remaining steps: the median keeps other load on the machine out of the figure;
3. the ratio of the two, and the real-env success of our last checkpoint from ``--starts`` S0 starts.

    python benchmarks/sac.py --run runs/SafeLandNav-v0/n1000   # that folder's model.pt (Training section)
    python benchmarks/sac.py --ensemble 1                      # a fresh model of 1000 samples, seed 0

Goals (issue 21, item 4; issue 18, item 2): ratio >= 15 and real-env success >= 95 %.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from training.agent import PolicyConfig, evaluate_real, initial_states, net_arch_for, train_policy
from training.data import collect_random
from training.envs import env_spec
from training.model import LearnedModel, ModelConfig, train_model
from training.model_env import LearnedModelEnv
from training.policy import load_policy


def sb3_default_seconds(model: LearnedModel, steps: int, chunk: int, seed: int) -> tuple[float, float, int]:
    """SB3 SAC with its defaults on one ``LearnedModelEnv`` for ``steps`` steps, in chunks: (its first
    chunk's seconds, the median seconds per step of the other chunks, steps run)."""
    from stable_baselines3 import SAC

    agent = SAC("MlpPolicy", LearnedModelEnv(model), seed=seed, device="cpu", verbose=0)
    times: list[float] = []
    done = 0
    while done < steps:
        n = min(chunk, steps - done)
        t0 = time.perf_counter()
        agent.learn(total_timesteps=n, reset_num_timesteps=done == 0)
        times.append(time.perf_counter() - t0)
        done += n
    per_step = [t / chunk for t in times[1:]] or [times[0] / done]
    return times[0], float(np.median(per_step)), done


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="SafeLandNav-v0")
    p.add_argument("--run", type=Path, default=None, help="run folder whose model.pt to use")
    p.add_argument("--samples", type=int, default=1000, help="random transitions of a fresh model")
    p.add_argument("--ensemble", type=int, default=5, help="members of a fresh model")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--starts", type=int, default=200, help="S0 starts for the real-env success")
    p.add_argument("--sb3-fraction", type=float, default=0.05, help="share of N steps SB3 runs")
    p.add_argument("--chunk", type=int, default=250, help="SB3 steps per timed chunk")
    args = p.parse_args()
    if not 0.0 < args.sb3_fraction <= 1.0:
        raise SystemExit(f"--sb3-fraction must lie in (0, 1], got {args.sb3_fraction}")
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    if args.run is not None:
        model = LearnedModel.load(args.run / "model.pt", env_id=args.env)
    else:
        data = collect_random(args.env, args.samples, args.seed)
        model, _ = train_model(data, ModelConfig(ensemble=args.ensemble), seed=args.seed)
    spec = env_spec(args.env, model.env_config)
    config = PolicyConfig()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        _, ours = train_policy(model, tmp, config, seed=args.seed, spec=spec)
        final = load_policy(ours.checkpoints[max(config.episodes)], args.env, env_config=spec)
        real = evaluate_real(final, args.env, initial_states(spec, args.starts, args.seed + 54321), spec)
    n = ours.timesteps
    sb3_steps = max(2 * args.chunk, int(round(args.sb3_fraction * n)))
    first, per_step, ran = sb3_default_seconds(model, sb3_steps, args.chunk, args.seed)
    sb3_total = first + per_step * (n - min(args.chunk, ran))
    load1 = os.getloadavg()[0]
    print(f"model: {model.ensemble_size} member(s), seed {args.seed}; one torch thread; load average "
          f"{load0:.1f} before, {load1:.1f} after, on {os.cpu_count()} cores")
    print(f"ours  : SAC {config.n_envs} envs, {config.gradient_steps} updates per vector step, "
          f"{net_arch_for(config, spec.geometry)} networks, batch {config.batch_size}, gamma {config.gamma}, "
          f"shaping "
          f"{config.shaping}: {ours.episodes} episodes, {n} steps in {ours.seconds:.1f} s "
          f"({ours.seconds / n * 1e3:.2f} ms per step)")
    print(f"SB3   : SAC defaults on one LearnedModelEnv, {ran} steps run ({ran / n:.1%} of N): "
          f"{per_step * 1e3:.2f} ms per step (median of {args.chunk}-step chunks); for N = {n} steps "
          f"{sb3_total:.0f} s")
    print(f"ratio : {sb3_total / ours.seconds:.1f}x (goal >= 15x)")
    print(f"real-env success of policy_ep{max(config.episodes)}: {real.success_rate:.1%} of {args.starts} S0 "
          f"starts (goal >= 95 %), collisions/episode {real.collision_rate:.3f}, mean length "
          f"{real.mean_length:.1f} steps")


if __name__ == "__main__":
    main()
