"""The counterexample search: rollouts within the bound, the gradient attack (torch and central
differences agree), and counterexamples that replay and refuse to replay when tampered with."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from safe_nav_envs.geometry import LAND_GEOMETRY
from verifier.closed_loop import ClosedLoop
from verifier.counterexample import (
    Counterexample,
    _attack,
    _disturbance_gradient,
    _disturbance_gradient_torch,
    replay,
    search,
)
from verifier.rollouts import rollout

GEOM = LAND_GEOMETRY
D = np.array([0.01, 0.01])


class TorchKinematics:
    """Delta s = dt v (cos psi, sin psi), in numpy and in torch."""

    dt = 0.1

    def predict(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self.dt * a[:, :1] * np.stack([np.cos(a[:, 1]), np.sin(a[:, 1])], axis=1)

    def predict_torch(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.dt * a[:, :1] * torch.stack([torch.cos(a[:, 1]), torch.sin(a[:, 1])], dim=1)


class TowardsPoint:
    """A smooth policy heading for a point just below obstacle 2, in numpy and in torch."""

    target = (3.8, 0.25)

    def __call__(self, s: np.ndarray) -> np.ndarray:
        d = np.asarray(self.target) - s
        return np.stack([np.full(len(s), 0.8), np.arctan2(d[:, 1], d[:, 0])], axis=1)

    def torch_actions(self, s: torch.Tensor) -> torch.Tensor:
        d = torch.as_tensor(self.target, dtype=s.dtype) - s
        return torch.stack([torch.full((len(s),), 0.8, dtype=s.dtype), torch.atan2(d[:, 1], d[:, 0])], dim=1)


def loop() -> ClosedLoop:
    return ClosedLoop(TorchKinematics(), TowardsPoint(), bound=lambda s, a: D,
                      action_low=np.array([0.0, -np.pi]), action_high=np.array([1.0, np.pi]),
                      process=lambda a: np.clip(a, [0.0, -np.pi], [1.0, np.pi]))


def test_torch_and_central_difference_gradients_agree() -> None:
    rng = np.random.default_rng(0)
    starts = GEOM.initial_set.sample(rng, 6)
    u = rng.uniform(-1, 1, size=(6, 40, 2))
    ro = rollout(loop(), GEOM, starts, u, 40)
    g_torch = _disturbance_gradient_torch(loop(), GEOM, ro, u)
    g_fd = _disturbance_gradient(loop(), GEOM, ro, u)
    assert np.abs(g_torch).max() > 0
    np.testing.assert_allclose(g_torch, g_fd, atol=2e-4 * np.abs(g_fd).max())


def test_the_attack_drives_the_closest_approach_down() -> None:
    rng = np.random.default_rng(1)
    starts = GEOM.initial_set.sample(rng, 4)
    zero = np.zeros((4, 50, 2))
    before = rollout(loop(), GEOM, starts, zero, 50).min_distance.min()
    found, stats = _attack(loop(), GEOM, starts, zero, 50)
    assert stats["attack_best_distance"] < before
    if found is not None:  # it reached C: the rollout is a counterexample within the bound
        assert np.all(np.abs(found.disturbance) <= D + 1e-12)


def test_search_finds_the_collision_and_the_counterexample_replays() -> None:
    rng = np.random.default_rng(2)
    starts = GEOM.initial_set.sample(rng, 16)
    res = search(loop(), GEOM, starts, 60, rng)
    cex = res.counterexample
    assert cex is not None and cex.obstacle == 2
    traj = replay(cex, loop(), GEOM)
    assert GEOM.sdf_unsafe(traj[-1]) <= 0 and len(traj) == cex.collision_step + 1
    # a disturbance beyond the bound is refused on replay
    too_big = (np.asarray(cex.disturbance) * 3 + 0.02).tolist()
    bad = Counterexample(**{**cex.to_dict(), "disturbance": too_big})
    with pytest.raises(ValueError, match="exceeds the bound"):
        replay(bad, loop(), GEOM)
    # a counterexample whose last state is not in C is refused
    short = Counterexample(**{**cex.to_dict(), "collision_step": 1, "disturbance": cex.disturbance[:1]})
    with pytest.raises(ValueError, match="outside the unsafe set"):
        replay(short, loop(), GEOM)
    assert Counterexample.from_dict(cex.to_dict()) == cex
