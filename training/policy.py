"""SB3 controllers as the verifier sees them: a deterministic, batched function of the state.

``SB3StatePolicy(model)`` wraps any SB3 algorithm (SAC, TD3, DDPG, PPO, A2C, ...): the observation is
built from the state exactly as the SafeNav envs build it (the state as float32), the policy network
runs in torch under ``no_grad`` with ``deterministic=True``, and the actions are mapped to the env's
action box exactly as ``BasePolicy.predict`` does (``unscale_action`` for squashed policies, clipping
otherwise), so ``policy(states) == model.predict(states, deterministic=True)[0]``.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

ALGORITHMS = ("SAC", "PPO", "TD3", "A2C", "DDPG")


class SB3StatePolicy:
    """A ``StatePolicy``: ``(M, n)`` states -> ``(M, m)`` actions, deterministic."""

    def __init__(self, model: Any, env_id: str | None = None, chunk: int = 65536) -> None:
        self.model = model
        self.policy = model.policy
        self.env_id = env_id
        self.chunk = int(chunk)
        self.observation_space: spaces.Box = model.observation_space
        self.action_space: spaces.Box = model.action_space
        if not isinstance(self.action_space, spaces.Box) or not isinstance(
            self.observation_space, spaces.Box
        ):
            raise TypeError("SB3StatePolicy needs Box observation and action spaces")
        self.state_dim = int(np.prod(self.observation_space.shape))
        self.action_dim = int(np.prod(self.action_space.shape))

    @property
    def algorithm(self) -> str:
        return type(self.model).__name__

    def __call__(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states)
        if s.ndim != 2 or s.shape[1] != self.state_dim:
            raise ValueError(f"states must have shape (M, {self.state_dim}), got {s.shape}")
        obs = s.astype(np.float32)  # what the env returns as its observation
        self.policy.set_training_mode(False)
        out = np.empty((len(obs), self.action_dim), dtype=np.float32)
        device = self.policy.device
        with torch.no_grad():
            for lo in range(0, len(obs), self.chunk):
                t = torch.as_tensor(obs[lo : lo + self.chunk], device=device)
                out[lo : lo + self.chunk] = self.policy._predict(t, deterministic=True).cpu().numpy()
        if self.policy.squash_output:
            return self.policy.unscale_action(out)
        return np.clip(out, self.action_space.low, self.action_space.high)


def detect_algorithm(path: str | os.PathLike[str]) -> type:
    """The SB3 class that saved ``path`` (from the zip's ``data`` policy class), else try each in turn."""
    import stable_baselines3 as sb3

    classes = {name: getattr(sb3, name) for name in ALGORITHMS}
    try:
        with zipfile.ZipFile(path) as zf:
            text = zf.read("data").decode("utf-8", errors="replace")
    except (zipfile.BadZipFile, KeyError, OSError) as err:
        raise ValueError(f"{path}: not an SB3 model zip ({err})") from err
    # The stored policy_class names the algorithm's module, e.g. stable_baselines3.sac.policies.
    for name, cls in classes.items():
        if f"stable_baselines3.{name.lower()}.policies" in text:
            return cls
    for cls in classes.values():  # e.g. a shared ActorCriticPolicy (PPO or A2C): first that loads
        try:
            cls.load(path, device="cpu")
            return cls
        except Exception:  # noqa: BLE001, S112 (trying the candidates)
            continue
    raise ValueError(f"{path}: no SB3 algorithm of {ALGORITHMS} can load it")


def load_policy(path: str | os.PathLike[str], env_id: str | None = None) -> SB3StatePolicy:
    """Load an SB3 zip as a ``SB3StatePolicy``; with ``env_id``, its spaces must be the env's."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy file not found: {path}")
    cls = detect_algorithm(path)
    try:
        model = cls.load(path, device="cpu")
    except Exception as err:
        raise ValueError(f"{path}: {cls.__name__} could not load it ({type(err).__name__}: {err})") from err
    policy = SB3StatePolicy(model, env_id=env_id)
    if env_id is not None:
        from training.envs import env_spec

        spec = env_spec(env_id)
        for what, got, want in (
            ("observation", model.observation_space, spec.observation_space),
            ("action", model.action_space, spec.action_space),
        ):
            if got.shape != want.shape or not (
                np.allclose(got.low, want.low) and np.allclose(got.high, want.high)
            ):
                raise ValueError(f"{path}: {what} space {got} does not match {env_id}'s {want}")
    return policy
