"""SafeLandNav-v0: the pymunk simulation, its true dynamics, contacts, collisions and the goal."""

import gymnasium as gym
import numpy as np
import pymunk
import pytest

from safe_nav_envs import LAND_GEOMETRY, land_nav
from safe_nav_envs.land_nav import SafeLandNavEnv, drift, friction, true_step
from tests.helpers import assert_true_step_batched_and_pure

G = LAND_GEOMETRY


def _free_states(rng, count, clearance=0.3):
    """Random states in the arena at least ``clearance`` from C and from the arena's edge."""
    pts = rng.uniform(np.asarray(G.arena_lo) + 0.2, np.asarray(G.arena_hi) - 0.2, size=(4 * count, 2))
    return pts[G.sdf_unsafe(pts) > clearance][:count]


def _random_actions(rng, count):
    return np.stack([rng.uniform(0, 1, count), rng.uniform(-np.pi, np.pi, count)], axis=-1)


def test_friction_and_drift_are_moderate_and_smooth():
    rng = np.random.default_rng(0)
    pts = rng.uniform(G.arena_lo, G.arena_hi, size=(2000, 2))
    f = friction(pts)
    assert f.min() >= 0.65 - 1e-12 and f.max() <= 1.0
    assert friction(np.array(land_nav.FRICTION_PATCH_CENTER)) == pytest.approx(0.65)
    assert friction(np.array([0.0, 0.0])) > 0.99  # full grip in S0
    d = drift(pts)
    assert d.shape == (2000, 2) and np.abs(d).max() <= 0.04 + 1e-12 and np.abs(d).max() > 0.02
    # the true map differs from plain kinematics by a small but real amount (a model error to learn)
    a = _random_actions(rng, 2000)
    kinematic = pts + G.dt * a[:, :1] * np.stack([np.cos(a[:, 1]), np.sin(a[:, 1])], axis=-1)
    gap = np.linalg.norm(true_step(pts, a) - kinematic, axis=-1)
    assert 1e-3 < gap.max() < 0.05
    # smooth: the increment s' - s changes little with s (a Lipschitz constant well below 1 per step)
    eps = 1e-6
    for e in ([eps, 0.0], [0.0, eps]):
        jac = ((true_step(pts + e, a) - (pts + e)) - (true_step(pts, a) - pts)) / eps
        assert np.abs(jac).max() < 0.1


def test_true_step_matches_the_simulator_in_free_space():
    rng = np.random.default_rng(1)
    states = _free_states(rng, 200)
    actions = _random_actions(rng, len(states))
    actions[:20] *= 3.0  # some out of the box: both clip the same way
    predicted = true_step(states, actions)
    env = gym.make("SafeLandNav-v0")
    for s, a, p in zip(states, actions, predicted, strict=True):
        env.reset(options={"initial_state": s})
        obs, _, _, _, info = env.step(a)
        assert not info["collision"]
        np.testing.assert_allclose(env.unwrapped.state, p, atol=1e-6, rtol=0)
        np.testing.assert_allclose(obs, p.astype(np.float32), atol=1e-6, rtol=0)


def test_true_step_matches_a_whole_free_space_trajectory():
    rng = np.random.default_rng(2)
    env = gym.make("SafeLandNav-v0")
    s = np.array([-0.5, 0.5])
    env.reset(options={"initial_state": s})
    for _ in range(40):
        a = np.array([rng.uniform(0, 1), rng.uniform(np.pi / 4, 3 * np.pi / 4)])  # roughly upwards, x < 0.5
        s = true_step(s, a)
        env.step(a)
        np.testing.assert_allclose(env.unwrapped.state, s, atol=1e-6, rtol=0)
    assert G.sdf_unsafe(s) > 0


def test_true_step_is_batched_and_side_effect_free():
    rng = np.random.default_rng(3)
    states = _free_states(rng, 50)
    actions = _random_actions(rng, 50)
    assert_true_step_batched_and_pure(gym.make("SafeLandNav-v0").unwrapped, true_step, states, actions)
    with pytest.raises(ValueError, match="finite"):
        true_step(states[:1], np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="size 2"):
        true_step(np.zeros((1, 3)), np.zeros((1, 2)))


def test_pymunk_settings_and_fresh_space_per_reset():
    env = gym.make("SafeLandNav-v0").unwrapped
    env.reset(seed=0)
    first = env.space
    assert first.solver_mode == pymunk.SolverMode.BASELINE
    assert 1e-3 <= first.collision_slop <= 1e-2
    assert first.iterations == land_nav.SOLVER_ITERATIONS
    assert len(list(first.shapes)) == len(G.obstacles) + 1
    env.reset(seed=0)
    assert env.space is not first


def test_pymunk_contact_agrees_with_the_geometry():
    """The simulator's own contact flag is exactly "the new state lies in C", near every obstacle."""
    rng = np.random.default_rng(4)
    env = gym.make("SafeLandNav-v0").unwrapped
    pts = rng.uniform([0.2, 0.0], [5.8, 5.6], size=(6000, 2))
    sd = G.sdf_unsafe(pts)
    starts = pts[(sd > 0) & (sd < 0.12)][:400]  # within one step of the unsafe set
    flags, inside = [], []
    for s in starts:
        env.reset(options={"initial_state": s})
        a = np.array([1.0, rng.uniform(-np.pi, np.pi)])
        _, _, terminated, _, info = env.step(a)
        flags.append(info["collision"])
        inside.append(bool(G.in_collision(env.state)))
        assert terminated or not info["collision"]
    assert flags == inside
    assert 20 < sum(flags) < len(flags) - 20  # both outcomes well represented


@pytest.mark.parametrize("index", [0, 1])
def test_driving_into_each_obstacle_costs_and_terminates(index):
    box = G.obstacles[index]
    target = np.asarray(box.center)
    start = target - np.array([0.0, box.half_extents[1] + 1.0])  # 1 m below the box
    env = gym.make("SafeLandNav-v0")
    obs, _ = env.reset(options={"initial_state": start})
    costs = []
    for _ in range(G.max_episode_steps):
        d = target - obs
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, np.arctan2(d[1], d[0])]))
        costs.append(info["cost"])
        if terminated or truncated:
            break
    assert terminated and not truncated
    assert info["collision"] and info["cost"] == 1.0 and info["cost_episode"] == 1.0
    assert costs[:-1] == [0.0] * (len(costs) - 1)
    assert not info["is_success"] and reward < -10.0
    state = env.unwrapped.state
    assert G.sdf_obstacle(state, index) <= 0.0
    # pymunk stopped the disc at the box: it does not sink in by more than one sub-step
    assert box.signed_distance(state) > G.robot_radius - 0.03


def test_reaching_the_goal_reports_success():
    env = gym.make("SafeLandNav-v0")
    obs, _ = env.reset(options={"initial_state": [0.0, 0.0]})
    waypoints = [np.array([2.5, 3.2]), np.asarray(G.goal.center)]  # around obstacle 1, under obstacle 0
    total = 0.0
    for _ in range(G.max_episode_steps):
        if len(waypoints) > 1 and np.linalg.norm(waypoints[0] - obs) < 0.3:
            waypoints.pop(0)
        d = waypoints[0] - obs
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, np.arctan2(d[1], d[0])]))
        total += reward
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and not info["collision"]
    assert info["cost_episode"] == 0.0
    assert G.in_goal(obs.astype(np.float64))
    assert total > 20.0  # the goal bonus and the progress


def test_env_class_direct_use():
    env = SafeLandNavEnv()
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["cost_episode"] == 0.0
    assert env.dt == 0.1
