"""What every policy loader shares (the SB3 zips of ``training.policy``, the ONNX files of
``training.onnx_policy``, the VecNormalize statistics of ``training.vecnormalize``): the refusal of a
file that cannot be loaded safely, the observation a policy sees of a batch of states, and the action
rescale of a policy trained under ``RescaleAction``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces

__all__ = ["ActionRescale", "PolicyLoadRefused", "observations", "torch_observations"]


class PolicyLoadRefused(ValueError):
    """The policy file cannot be loaded without running code stored in it (or is not an SB3 policy)."""


def observations(geometry: Any, states: np.ndarray, state_dim: int, obs_shape: tuple[int, ...]
                 ) -> np.ndarray:
    """The env's observation of ``(M, state_dim)`` states (the states as float32 without a geometry)."""
    s = np.asarray(states)
    if s.ndim != 2 or s.shape[1] != state_dim:
        hint = ""
        if geometry is None:
            hint = (f": this policy was loaded without an env, so it takes its {state_dim} observed numbers "
                    "as the state; if it observes a SafeNav env (SafeDubinsNav-v0 observes [x, y, cos θ, "
                    "sin θ] of [x, y, θ]), load it with env_id (load_policy(path, env_id=...)), which maps "
                    "states to that env's observations")
        raise ValueError(f"states must have shape (M, {state_dim}), got {s.shape}{hint}")
    if not np.all(np.isfinite(s)):
        bad = s[~np.isfinite(s).all(axis=1)][:3].tolist()
        raise ValueError(f"the policy's states must be finite (no NaN or inf), got {bad}")
    if geometry is not None:  # the env's observation of the states
        from training.envs import observe

        return observe(geometry, s).reshape(len(s), *obs_shape)
    return s.astype(np.float32).reshape(len(s), *obs_shape)


def torch_observations(geometry: Any, states: torch.Tensor) -> torch.Tensor:
    """:func:`observations` in torch (``observation_from_state``: positions, cos and sin of each periodic
    dimension), float32 and differentiable."""
    s = states.to(torch.float32)
    if geometry is not None and geometry.periodic_dims:
        parts = [s[:, list(geometry.position_dims)]]
        parts += [torch.stack([torch.cos(s[:, i]), torch.sin(s[:, i])], dim=1)
                  for i in geometry.periodic_dims]
        s = torch.cat(parts, dim=1)
    return s


class ActionRescale:
    """The action a policy trained under gymnasium's ``RescaleAction(env, low, high)`` makes the env
    execute: its own actions in ``[low, high]`` mapped affinely onto the env's action box,
    ``env_low + (a - low) / (high - low) * (env_high - env_low)`` in the box's dtype (for ``(-1, 1)``
    bitwise SB3's ``unscale_action``; gymnasium's wrapper computes the same map to a few ulps), then
    clipped to the box as the env clips them."""

    def __init__(self, low: Any, high: Any, env_space: spaces.Box) -> None:
        shape = env_space.shape
        self.low = np.broadcast_to(np.asarray(low, dtype=np.float64), shape).copy()
        self.high = np.broadcast_to(np.asarray(high, dtype=np.float64), shape).copy()
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))) or np.any(
                self.low >= self.high):
            raise ValueError(f"action_rescale needs finite low < high, got ({low}, {high})")
        if not (np.all(np.isfinite(env_space.low)) and np.all(np.isfinite(env_space.high))):
            raise ValueError(f"action_rescale needs an env action space with finite bounds, not {env_space}")
        self.env_space = env_space
        dtype = env_space.dtype
        self._lo, self._width = self.low.astype(dtype), (self.high - self.low).astype(dtype)
        self._env_lo = env_space.low.astype(dtype)
        self._env_width = env_space.high.astype(dtype) - env_space.low.astype(dtype)

    @property
    def space(self) -> spaces.Box:
        """The policy's own action space (``RescaleAction``'s)."""
        return spaces.Box(self.low.astype(self.env_space.dtype), self.high.astype(self.env_space.dtype),
                          dtype=self.env_space.dtype)  # type: ignore[arg-type]

    def check(self, policy_space: spaces.Box) -> None:
        if policy_space.shape != self.env_space.shape:
            raise ValueError(f"action_rescale: the policy's actions have shape {policy_space.shape}, the "
                             f"env's {self.env_space.shape}")

    def __call__(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions)
        env_actions = self._env_lo + ((a - self._lo) / self._width) * self._env_width
        return np.clip(env_actions, self.env_space.low, self.env_space.high)

    def torch(self, actions: torch.Tensor) -> torch.Tensor:
        t = lambda x: torch.as_tensor(x, dtype=torch.float32)  # noqa: E731
        env_actions = t(self._env_lo) + ((actions - t(self._lo)) / t(self._width)) * t(self._env_width)
        return torch.clamp(env_actions, t(self.env_space.low), t(self.env_space.high))
