"""``safe-nav envs``: list the registered SafeNav environments, or roll out a random policy in one.

safe-nav envs                                   # ids, spaces, time limits
safe-nav envs --rollout SafeLandNav-v0 [--seed 0] [--out runs/envs/rollout.png] [--env-config FILE.json]
safe-nav envs --rollout SafeLandNav-v0 --env-config FILE.json --show-config   # print the full configuration

FILE.json holds the env parameters (any subset, the rest keep their defaults), either as a plain
object ``{"robot_radius": 0.15, "obstacles": [{"type": "box", ...}]}`` or as a run folder's record
``{"env_id": ..., "config": {...}}`` (see :mod:`safe_nav_envs.config`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from safe_nav.options import add_parser, add_seed


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``envs`` subcommand to the ``safe-nav`` parser."""
    parser = add_parser(
        subparsers,
        "envs",
        help="list the SafeNav environments, or roll out a random policy in one",
        description="Without options: list the registered SafeNav environments with their spaces. "
        "With --rollout ENV_ID: run one episode of a uniformly random policy and save a PNG of it.",
    )
    parser.add_argument("--rollout", metavar="ENV_ID", help="environment to roll a random policy out in")
    add_seed(parser, "seed of the reset and the actions")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="PNG of the episode (none: runs/envs/<ENV_ID>-seed<N>.png)",
    )
    parser.add_argument(
        "--env-config",
        type=Path,
        default=None,
        metavar="FILE.json",
        help="env parameters (JSON object; missing ones keep their defaults) for --rollout",
    )
    parser.add_argument(
        "--show-config", action="store_true", help="print the env's full configuration (JSON) and stop"
    )
    parser.set_defaults(func=run_envs)


def _check_env_id(env_id: str) -> None:
    import safe_nav_envs

    if env_id not in safe_nav_envs.ENV_IDS:
        raise ValueError(f"unknown environment {env_id!r}; choose one of {', '.join(safe_nav_envs.ENV_IDS)}")


def run_envs(args: argparse.Namespace) -> int:
    from safe_nav_envs.config import env_config, load_env_config

    env_id = args.rollout
    if env_id:
        _check_env_id(env_id)
    config: dict = {}
    if args.env_config is not None:
        if not env_id:
            raise ValueError("--env-config needs --rollout ENV_ID")
        try:
            _, config = load_env_config(args.env_config, env_id)
        except (OSError, ValueError) as err:
            raise ValueError(f"invalid --env-config: {err}") from err
    if args.show_config:
        if not env_id:
            raise ValueError("--show-config needs --rollout ENV_ID")
        print(json.dumps(env_config(env_id, config), indent=2))
        return 0
    if env_id:
        return rollout(env_id, seed=args.seed, out=args.out, config=config)
    return list_envs()


def list_envs() -> int:
    import gymnasium as gym

    import safe_nav_envs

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


def rollout(env_id: str, *, seed: int = 0, out: Path | None = None, config: dict | None = None) -> int:
    """One episode of a uniformly random policy in ``env_id`` configured by ``config`` (env
    parameters); writes a PNG of it and prints a summary."""
    import numpy as np
    from matplotlib.image import imsave

    from safe_nav_core.io import atomic_write
    from safe_nav_envs.config import make_env

    _check_env_id(env_id)
    out = Path(out) if out is not None else Path("runs") / "envs" / f"{env_id}-seed{seed}.png"
    env = make_env(env_id, config, render_mode="rgb_array")
    try:
        env.action_space.seed(seed)
        env.reset(seed=seed)
        start = np.array(env.unwrapped.state)  # the state (the observation of a heading is cos, sin)
        steps, ret, info = 0, 0.0, {}
        terminated = truncated = False
        while not (terminated or truncated):
            _, reward, terminated, truncated, info = env.step(env.action_space.sample())
            steps += 1
            ret += float(reward)
        frame = env.render()
        end = np.array(env.unwrapped.state)
    finally:
        env.close()
    atomic_write(out, lambda tmp: imsave(tmp, frame, format="png"))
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
    last = np.round(end.astype(float), 3).tolist()
    print(
        f"{env_id} seed {seed}: {steps} steps, return {ret:.2f}, cost {info.get('cost_episode', 0.0):.0f}, "
        f"ended by {ending}; start {first} end {last}"
    )
    return 0
