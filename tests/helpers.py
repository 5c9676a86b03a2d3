"""What several test modules share: hand-made models and controllers with known answers, and checks.

No test module imports another; they import these.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from safe_nav_envs.geometry import AERIAL_GEOMETRY, LAND_GEOMETRY
from verifier.closed_loop import ClosedLoop
from verifier.counterexample import Counterexample, replay
from verifier.report import SafetyReport

HORIZON = 5.0  # s: long enough to reach obstacle 2 of the land task from S0 at 1 m/s
GRID = 101  # nodes per axis of the land tests' verifications

# Warnings the env checkers may give, and why they are acceptable; anything else fails the test.
WARNING_WHITELIST = [
    # Both checkers recommend a normalised [-1, 1] action box. Our actions are physical units
    # (speed in m/s, heading and pitch in rad) on purpose: the verifier and the learnt model use them.
    r"symmetric and normalized",
]


class KinematicModel:
    """Delta s = dt * v * (cos psi, sin psi): the nominal land kinematics, exact for the tests."""

    dt = LAND_GEOMETRY.dt

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        v, psi = actions[:, 0], actions[:, 1]
        return self.dt * np.stack([v * np.cos(psi), v * np.sin(psi)], axis=-1)


class ScaledKinematics(KinematicModel):
    """The kinematic model with a constant uncertainty scale and an identity: what a closed-loop
    calibration of every bound kind needs (the per-step local kinds read sigma)."""

    def sigma(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return np.full(np.shape(states), 1e-3)

    def weights_hash(self) -> str:
        return "0" * 64


class Kinematics3D:
    """Delta s = dt * v * (cos phi cos psi, cos phi sin psi, sin phi): the nominal UAV kinematics."""

    dt = AERIAL_GEOMETRY.dt

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        v, psi, phi = actions.T
        return self.dt * v[:, None] * np.stack(
            [np.cos(phi) * np.cos(psi), np.cos(phi) * np.sin(psi), np.sin(phi)], axis=-1)


class Unicycle:
    """Delta s = dt (v cos theta, v sin theta, omega): the nominal Dubins kinematics."""

    dt = 0.1

    def predict(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        return self.dt * np.stack([a[:, 0] * np.cos(s[:, 2]), a[:, 0] * np.sin(s[:, 2]), a[:, 1]], axis=1)


def heading(psi: float):
    """A land policy that drives at full speed with a fixed heading."""

    def policy(states: np.ndarray) -> np.ndarray:
        return np.tile([1.0, psi], (len(states), 1))

    return policy


def towards(point: tuple[float, float]):
    """A land policy that drives at full speed towards ``point``."""

    def policy(states: np.ndarray) -> np.ndarray:
        d = np.asarray(point) - states
        return np.stack([np.ones(len(states)), np.arctan2(d[:, 1], d[:, 0])], axis=-1)

    return policy


def segment_fraction(r: float, h: float) -> float:
    """Share of a disc of radius r above the chord at distance h from its centre."""
    area = r * r * np.arccos(h / r) - h * np.sqrt(r * r - h * h)
    return area / (np.pi * r * r)


def real_episode_collides(env: gym.Env, policy, start, steps: int) -> bool:
    """Whether the policy's episode from ``start`` in the real env collides within ``steps``."""
    obs, _ = env.reset(options={"initial_state": np.asarray(start, dtype=np.float64)})
    state = np.asarray(start, dtype=np.float64)
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy(state[None])[0].astype(np.float32))
        state = np.asarray(env.unwrapped.state, dtype=np.float64)
        if info["collision"]:
            return True
        if terminated or truncated:
            return False
    return False


def assert_counterexample_replays(report: SafetyReport, env: gym.Env, model, policy, steps: int) -> None:
    """The report's counterexample replays into C in the augmented model, within the bound, and says
    rightly whether the real env collides from its start."""
    cex = Counterexample.from_dict(report.counterexample)
    loop = ClosedLoop(model, policy, bound=lambda s, a: np.asarray(report.error_bound),
                      process=env.unwrapped.process_actions, clamp=env.unwrapped.geometry.clamp_states)
    traj = replay(cex, loop, env.unwrapped.geometry)
    assert env.unwrapped.geometry.sdf_unsafe(traj[-1]) <= 0
    assert cex.obstacle in (1, 2) and cex.collision_step <= steps
    assert np.all(np.abs(np.asarray(cex.disturbance)) <= np.asarray(report.error_bound) + 1e-12)
    assert cex.true_dynamics_collides == real_episode_collides(env, policy, cex.start, steps)


def assert_true_step_batched_and_pure(env, true_step, states, actions):
    """``env.true_step`` is batched, equals the module-level ``true_step`` row by row and as a batch,
    and touches neither its inputs nor the env's state; returns its output."""
    s_copy, a_copy = states.copy(), actions.copy()
    env.reset(seed=0)
    before = env.state.copy()
    out = env.true_step(states, actions)
    assert out.shape == states.shape
    np.testing.assert_array_equal(states, s_copy)
    np.testing.assert_array_equal(actions, a_copy)
    np.testing.assert_array_equal(env.state, before)
    rows = np.array([true_step(s, a) for s, a in zip(states, actions, strict=True)])
    np.testing.assert_allclose(out, rows, atol=1e-15)
    np.testing.assert_array_equal(out, true_step(states, actions))
    return out


def tiny_mbrl_run(folder, ensemble: int = 1):
    """A tiny run folder by ``training.run_mbrl`` (150 samples, a one-layer model, SAC checkpoints after 1
    and 3 episodes: ``policy_ep1.zip``, ``policy_ep3.zip``), in a few seconds; returns ``folder``."""
    from training.agent import PolicyConfig
    from training.mbrl import MBRLConfig, run_mbrl
    from training.model import ModelConfig

    policy = PolicyConfig(episodes=(1, 3), n_envs=2, learning_starts=30, batch_size=16, net_arch=(8, 8),
                          buffer_size=500)
    config = MBRLConfig(env_id="SafeLandNav-v0", samples=150, eval_starts=2,
                        model=ModelConfig(hidden=(8,), epochs=3, ensemble=ensemble), policy=policy,
                        closed_loop_from=None)
    run_mbrl(config, folder)
    return folder


# ------------------------------------------------------------------ hand-made traps with known answers
def policy_of(heading_fn):
    """A full-speed land policy with the heading ``heading_fn(x, y)``."""

    def policy(states: np.ndarray) -> np.ndarray:
        s = np.atleast_2d(states)
        psi = heading_fn(s[:, 0], s[:, 1])
        return np.stack([np.ones(len(s)), psi], axis=1)

    return policy


# Onto the corridor y = 3.3, then, past x = 3.6, straight down into obstacle 2 (top face y = 2.5).
stream = policy_of(lambda x, y: np.where(x < 3.6, np.arctan2(2.0 * (3.3 - y), 1.0), -np.pi / 2))
# North-east until x = 1, then east: unsafe iff y0 - x0 >= -0.6 (then y in [0.4, 2.6] along obstacle 2).
switching = policy_of(lambda x, y: np.where(x < 1.0, np.pi / 4, 0.0))
# South-east until x = 2, then east, far below obstacle 2 (y <= -1.0), out of the arena: safe.
detour = policy_of(lambda x, y: np.where(x < 2.0, -np.pi / 4, 0.0))


def dive_then_slide(target=(2.0, 4.0)):
    """Pitch down at 0.5 rad towards cylinder 1: the ground stops the descent and the UAV slides along it."""

    def policy(states: np.ndarray) -> np.ndarray:
        d = np.asarray(target) - states[:, :2]
        psi = np.arctan2(d[:, 1], d[:, 0])
        return np.stack([np.ones(len(states)), psi, np.full(len(states), -0.5)], axis=1)

    return policy
