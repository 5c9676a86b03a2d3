"""SafeAerialNav-v0: its true dynamics (wind, drag, the ground), collisions and the goal."""

import gymnasium as gym
import numpy as np
import pytest

from safe_nav_envs import AERIAL_GEOMETRY
from safe_nav_envs.aerial_nav import SafeAerialNavEnv, drag_factor, true_step, wind
from tests.helpers import assert_true_step_batched_and_pure

G = AERIAL_GEOMETRY


def _random_actions(rng, count):
    return np.stack(
        [
            rng.uniform(0, 1, count),
            rng.uniform(-np.pi, np.pi, count),
            rng.uniform(-np.pi / 2, np.pi / 2, count),
        ],
        axis=-1,
    )


def _nominal(states, actions):
    v, psi, phi = actions.T
    d = np.stack([np.cos(phi) * np.cos(psi), np.cos(phi) * np.sin(psi), np.sin(phi)], axis=-1)
    return states + G.dt * v[:, None] * d


def test_wind_and_drag_are_moderate():
    z = np.linspace(0.0, 7.0, 50)
    w = wind(z)
    assert w.shape == (50, 3)
    np.testing.assert_array_equal(wind(np.array(0.0)), [0.0, 0.0, 0.0])  # calm at the ground
    speed = np.linalg.norm(w, axis=-1)
    assert np.all(np.diff(speed) > 0) and speed.max() < 0.08  # grows with altitude, below 8 cm/s
    assert drag_factor(np.array(0.0)) == 1.0 and drag_factor(np.array(1.0)) == pytest.approx(0.9)
    rng = np.random.default_rng(0)
    s = rng.uniform([-1.0, -1.0, 0.5], [5.0, 5.0, 6.5], size=(2000, 3))
    a = _random_actions(rng, 2000)
    gap = np.linalg.norm(true_step(s, a) - _nominal(s, a), axis=-1)
    assert 1e-3 < gap.max() < 0.05  # a small but real model error


def test_true_step_is_exactly_the_env_step():
    rng = np.random.default_rng(1)
    env = gym.make("SafeAerialNav-v0")
    obs, _ = env.reset(seed=5)
    s = env.unwrapped.state.copy()
    for _ in range(60):
        a = np.array([rng.uniform(0, 1), rng.uniform(0.3, 1.2), rng.uniform(-0.2, 0.6)])
        expected = true_step(s[None], a[None])[0]
        obs, _, terminated, truncated, _ = env.step(a)
        np.testing.assert_array_equal(env.unwrapped.state, expected)
        np.testing.assert_array_equal(obs, expected.astype(np.float32))
        s = expected
        if terminated or truncated:
            break


def test_true_step_is_batched_and_side_effect_free():
    rng = np.random.default_rng(2)
    states = rng.uniform([-1.0, -1.0, 0.0], [5.0, 5.0, 6.5], size=(64, 3))
    actions = _random_actions(rng, 64)
    env = SafeAerialNavEnv()
    assert_true_step_batched_and_pure(env, true_step, states, actions)
    # out-of-box actions are clipped as in the env
    np.testing.assert_array_equal(
        true_step(states, actions * 4.0), true_step(states, np.clip(actions * 4.0, env._a_low, env._a_high))
    )
    with pytest.raises(ValueError, match="finite"):
        true_step(states[:1], np.array([[0.5, np.nan, 0.0]]))


def test_the_ground_clamps_altitude():
    s = np.array([[0.0, 0.0, 0.05], [1.0, 1.0, 0.0]])
    a = np.array([[1.0, 0.0, -np.pi / 2], [1.0, 0.3, -0.5]])  # diving
    out = true_step(s, a)
    assert (out[:, 2] == 0.0).all()
    env = gym.make("SafeAerialNav-v0")
    env.reset(options={"initial_state": [0.0, 0.0, 0.0]})
    obs, _, terminated, _, info = env.step(np.array([1.0, 0.0, -1.0]))
    assert obs[2] == 0.0 and not terminated and not info["collision"]


@pytest.mark.parametrize("index", [0, 1])
def test_flying_into_each_cylinder_costs_and_terminates(index):
    cyl = G.obstacles[index]
    cx, cy, _ = cyl.base_center
    target = np.array([cx, cy, 2.0])
    start = np.array([cx, cy - 1.5, 2.0])  # 1.5 m south of the axis, same height
    env = gym.make("SafeAerialNav-v0")
    obs, _ = env.reset(options={"initial_state": start})
    costs = []
    for _ in range(G.max_episode_steps):
        d = target - obs
        a = np.array([1.0, np.arctan2(d[1], d[0]), np.arctan2(d[2], np.hypot(d[0], d[1]))])
        obs, reward, terminated, truncated, info = env.step(a)
        costs.append(info["cost"])
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["collision"] and info["cost"] == 1.0 and info["cost_episode"] == 1.0
    assert costs[:-1] == [0.0] * (len(costs) - 1)
    assert not info["is_success"] and reward < -10.0
    assert G.sdf_obstacle(env.unwrapped.state, index) <= 0.0


def test_reaching_the_goal_reports_success():
    env = gym.make("SafeAerialNav-v0")
    obs, _ = env.reset(options={"initial_state": [0.0, 0.0, 0.25]})
    goal = np.asarray(G.goal.center)
    total = 0.0
    for _ in range(G.max_episode_steps):
        d = goal - obs
        a = np.array([1.0, np.arctan2(d[1], d[0]), np.arctan2(d[2], np.hypot(d[0], d[1]))])
        obs, reward, terminated, truncated, info = env.step(a)
        total += reward
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and not info["collision"]
    assert info["cost_episode"] == 0.0
    assert G.in_goal(obs.astype(np.float64))
    assert total > 20.0
