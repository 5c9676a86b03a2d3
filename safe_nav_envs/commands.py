"""``safe-nav envs``: list the registered SafeNav environments, or roll out a random policy in one.

safe-nav envs                                   # ids, spaces, time limits
safe-nav envs --rollout SafeLandNav-v0 [--seed 0] [--out runs/envs/rollout.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import safe_nav_envs


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``envs`` subcommand to the ``safe-nav`` parser."""
    parser = subparsers.add_parser(
        "envs",
        help="list the SafeNav environments, or roll out a random policy in one",
        description="Without options: list the registered SafeNav environments with their spaces. "
        "With --rollout ENV_ID: run one episode of a uniformly random policy and save a PNG of it.",
    )
    parser.add_argument("--rollout", metavar="ENV_ID", help="environment to roll a random policy out in")
    parser.add_argument("--seed", type=int, default=0, help="seed of the reset and the actions (default 0)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="PNG of the episode (default runs/envs/<ENV_ID>-seed<N>.png)",
    )
    parser.set_defaults(func=run_envs)


def run_envs(args: argparse.Namespace) -> int:
    if args.rollout:
        return rollout(args.rollout, seed=args.seed, out=args.out)
    return list_envs()


def list_envs() -> int:
    for env_id in safe_nav_envs.ENV_IDS:
        spec = gym.spec(env_id)
        env = gym.make(env_id)
        try:
            print(f"{env_id}  (max_episode_steps={spec.max_episode_steps}, entry point {spec.entry_point})")
            print(f"  observation: {env.observation_space}")
            print(f"  action:      {env.action_space}")
        finally:
            env.close()
    return 0


def rollout(env_id: str, *, seed: int = 0, out: Path | None = None) -> int:
    """One episode of a uniformly random policy; writes a PNG of it and prints a summary."""
    if env_id not in safe_nav_envs.ENV_IDS:
        print(f"unknown environment {env_id!r}; choose one of {', '.join(safe_nav_envs.ENV_IDS)}")
        return 2
    from matplotlib.image import imsave

    out = Path(out) if out is not None else Path("runs") / "envs" / f"{env_id}-seed{seed}.png"
    env = gym.make(env_id, render_mode="rgb_array")
    try:
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        start = np.asarray(obs)
        steps, ret, info = 0, 0.0, {}
        terminated = truncated = False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            steps += 1
            ret += float(reward)
        frame = env.render()
    finally:
        env.close()
    out.parent.mkdir(parents=True, exist_ok=True)
    imsave(out, frame)
    if info.get("collision"):
        ending = "collision"
    elif info.get("is_success"):
        ending = "goal reached"
    elif info.get("out_of_arena"):
        ending = "left the arena"
    else:
        ending = "time limit"
    print(f"wrote {out}")
    first = np.round(start.astype(float), 3).tolist()
    last = np.round(np.asarray(obs, dtype=float), 3).tolist()
    print(
        f"{env_id} seed {seed}: {steps} steps, return {ret:.2f}, cost {info.get('cost_episode', 0.0):.0f}, "
        f"ended by {ending}; start {first} end {last}"
    )
    return 0
