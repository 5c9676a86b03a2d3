"""A nominal-kinematics ``DynamicsModel`` (no learning): for tests, baselines and sanity checks.

The kinematics follow from the env's geometry, not from its id:

- no periodic state dimension, action ``[v, psi]`` (land) or ``[v, psi, phi]`` (aerial):
  ``Δs = Δt · v · [cos ψ, sin ψ]`` or ``Δt · v · [cos φ cos ψ, cos φ sin ψ, sin φ]``;
- a periodic state dimension theta (the heading of SafeDubinsNav-v0), state ``[x, y, theta]``, action
  ``[v, omega]`` (a unicycle): ``Δ(x, y) = Δt · v · [cos θ, sin θ]``, ``Δθ = Δt · ω``.

This is not the true dynamics (no friction patch, drift or wind); it has the ``DynamicsModel`` shape and the
attributes of a ``LearnedModel`` (``env_id``, ``env_config``, ``dt``, ``state_dim``, ``action_dim``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from safe_nav_envs.geometry import NavGeometry


@dataclass(frozen=True)
class NominalModel:
    """Nominal kinematics of ``env_id`` (with the configuration ``env_config``; None: the defaults).

    ``geometry``: the env's ``NavGeometry`` (None: read from the env, made once);
    ``NominalModel.for_env(env)`` takes everything from a made env.
    """

    env_id: str = "SafeLandNav-v0"
    dt: float = 0.1
    speed_scale: float = 1.0
    env_config: dict[str, Any] | None = field(default=None, compare=False)
    geometry: NavGeometry | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.geometry is None:
            from training.envs import env_spec

            object.__setattr__(self, "geometry", env_spec(self.env_id, self.env_config).geometry)
        g = self.geometry
        assert g is not None
        if len(g.periodic_dims) > 1 or (g.periodic_dims and g.periodic_dims[-1] != g.dim - 1):
            raise ValueError(f"{g.name}: nominal kinematics need at most one heading, the last state")

    @classmethod
    def for_env(cls, env: Any, speed_scale: float = 1.0) -> NominalModel:
        """The nominal model of a made env (wrapped or not): its id, dt, configuration and geometry."""
        unwrapped = getattr(env, "unwrapped", env)
        geometry = unwrapped.geometry
        config = getattr(unwrapped, "config", None)
        return cls(geometry.name, float(geometry.dt), speed_scale, config, geometry)

    @property
    def unicycle(self) -> bool:
        """A heading in the state, driven by a turn rate (state ``[x, y, theta]``, action ``[v, omega]``)."""
        assert self.geometry is not None
        return bool(self.geometry.periodic_dims)

    @property
    def state_dim(self) -> int:
        assert self.geometry is not None
        return self.geometry.dim

    @property
    def action_dim(self) -> int:
        return 2 if self.unicycle else self.state_dim

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        a = np.asarray(actions, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != self.state_dim or a.shape != (len(s), self.action_dim):
            raise ValueError(f"expected (M, {self.state_dim}) states and (M, {self.action_dim}) actions")
        v = a[:, 0] * self.speed_scale
        if self.unicycle:
            theta = s[:, -1]
            planar = v[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
            return self.dt * np.concatenate([planar, a[:, 1:2]], axis=1)
        psi = a[:, 1]
        if self.state_dim == 2:
            vel = np.stack([np.cos(psi), np.sin(psi)], axis=1)
        else:
            phi = a[:, 2]
            vel = np.stack([np.cos(phi) * np.cos(psi), np.cos(phi) * np.sin(psi), np.sin(phi)], axis=1)
        return self.dt * v[:, None] * vel


@dataclass(frozen=True)
class GoToGoal:
    """A plain controller, no learning: full speed straight at the goal's centre, batched (a ``StatePolicy``).

    Action ``[v, psi]`` on land, ``[v, psi, phi]`` in the air (heading and pitch of the line to the goal;
    the env clips the pitch into its range). On SafeLandNav-v0 the line from S0 to the goal clips the
    corner of obstacle 2, so the ground truth of this controller is partly unsafe: a test of the
    verifier's S_safe on a non-trivial set. Not defined for a heading state (a unicycle steers by its turn
    rate, not by choosing a heading).
    """

    geometry: NavGeometry = field(repr=False)
    speed: float = 1.0

    def __post_init__(self) -> None:
        if self.geometry.periodic_dims:
            raise ValueError(f"{self.geometry.name}: GoToGoal needs a position state and a heading action")

    def __call__(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        d = np.asarray(self.geometry.goal.center, dtype=np.float64) - s
        v = np.full(len(s), float(self.speed))
        psi = np.arctan2(d[:, 1], d[:, 0])
        if s.shape[1] == 2:
            return np.stack([v, psi], axis=1)
        phi = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
        return np.stack([v, psi, phi], axis=1)
