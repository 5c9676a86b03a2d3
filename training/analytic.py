"""A nominal-kinematics ``DynamicsModel`` (no learning): for tests, baselines and sanity checks.

Land: ``Δs = Δt · v · [cos ψ, sin ψ]``; aerial: ``Δs = Δt · v · [cos φ cos ψ, cos φ sin ψ, sin φ]``. This is
not the true dynamics (no friction patch, drift or wind); it has the ``DynamicsModel`` shape and the
attributes of a ``LearnedModel`` (``env_id``, ``dt``, ``state_dim``, ``action_dim``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NominalModel:
    env_id: str = "SafeLandNav-v0"
    dt: float = 0.1
    speed_scale: float = 1.0

    @property
    def state_dim(self) -> int:
        return 3 if "Aerial" in self.env_id else 2

    @property
    def action_dim(self) -> int:
        return self.state_dim

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        a = np.asarray(actions, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != self.state_dim or a.shape != (len(s), self.action_dim):
            raise ValueError(f"expected (M, {self.state_dim}) states and (M, {self.action_dim}) actions")
        v, psi = a[:, 0] * self.speed_scale, a[:, 1]
        if self.state_dim == 2:
            vel = np.stack([np.cos(psi), np.sin(psi)], axis=1)
        else:
            phi = a[:, 2]
            vel = np.stack([np.cos(phi) * np.cos(psi), np.cos(phi) * np.sin(psi), np.sin(phi)], axis=1)
        return self.dt * v[:, None] * vel
