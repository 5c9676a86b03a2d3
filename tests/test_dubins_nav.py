"""SafeDubinsNav-v0: the unicycle in pymunk, its true dynamics, heading, observation and geometry."""

import gymnasium as gym
import numpy as np
import pytest

from safe_nav_envs import DUBINS_GEOMETRY, LAND_GEOMETRY, DubinsNavConfig, PoseSet, dubins_nav, land_nav
from safe_nav_envs.base import observation_from_state
from safe_nav_envs.dubins_nav import SafeDubinsNavEnv, true_step
from tests.helpers import assert_true_step_batched_and_pure

G = DUBINS_GEOMETRY


def _free_states(rng, count, clearance=0.3):
    """Random poses in the arena at least ``clearance`` from C and from the arena's edge."""
    xy = rng.uniform(
        np.asarray(LAND_GEOMETRY.arena_lo) + 0.2, np.asarray(LAND_GEOMETRY.arena_hi) - 0.2, (4 * count, 2)
    )
    poses = np.concatenate([xy, rng.uniform(-np.pi, np.pi, (4 * count, 1))], axis=-1)
    return poses[G.sdf_unsafe(poses) > clearance][:count]


def _random_actions(rng, count):
    return np.stack([rng.uniform(0, 1, count), rng.uniform(-1, 1, count)], axis=-1)


def test_geometry_is_the_land_task_times_a_heading():
    assert G.name == "SafeDubinsNav-v0" and G.state_names == ("x", "y", "theta")
    assert G.periodic_dims == (2,) and G.position_dims == (0, 1) and G.state_lo is None
    assert G.arena_lo == (-1.5, -1.5, -np.pi) and G.arena_hi == (7.5, 6.5, np.pi)
    assert G.initial_set == PoseSet(LAND_GEOMETRY.initial_set, -np.pi / 4, np.pi / 4)
    assert G.goal.position == LAND_GEOMETRY.goal and G.goal.all_headings
    assert [ob.position for ob in G.obstacles] == list(LAND_GEOMETRY.obstacles)
    assert G.robot_radius == 0.1 and G.dt == 0.1 and G.max_episode_steps == 100
    assert G.workspace() == LAND_GEOMETRY.__class__(**{**LAND_GEOMETRY.__dict__, "name": G.name})
    rng = np.random.default_rng(0)
    poses = np.concatenate([rng.uniform(-1.5, 7.5, (500, 2)), rng.uniform(-np.pi, np.pi, (500, 1))], axis=-1)
    # obstacles and the goal: the land distances in (x, y), whatever the heading
    np.testing.assert_allclose(G.sdf_unsafe(poses), LAND_GEOMETRY.sdf_unsafe(poses[:, :2]))
    np.testing.assert_allclose(G.sdf_goal(poses), LAND_GEOMETRY.sdf_goal(poses[:, :2]))
    # S0 in (x, y, theta) with theta periodic: exact at hand points
    q = np.pi / 4
    assert G.sdf_initial(np.array([0.0, 0.0, 0.0])) == pytest.approx(-0.7)  # the disc edge is nearer
    assert G.sdf_initial(np.array([0.0, 0.0, 0.6])) == pytest.approx(0.6 - q)  # the heading edge is
    assert G.sdf_initial(np.array([0.5, 0.0, 0.0])) == pytest.approx(-0.2)
    assert G.sdf_initial(np.array([0.0, 0.0, q + 0.3])) == pytest.approx(0.3)
    assert G.sdf_initial(np.array([1.0, 0.0, q + 0.4])) == pytest.approx(0.5)  # hypot(0.3, 0.4)
    assert G.sdf_initial(np.array([0.0, 0.0, -np.pi])) == pytest.approx(3 * q)  # the far side of the circle
    shifted = poses + np.array([0.0, 0.0, 2 * np.pi])
    np.testing.assert_allclose(G.sdf_initial(shifted), G.sdf_initial(poses), atol=1e-12)  # periodic
    # the heading is never "out of the arena"; it wraps into [-pi, pi)
    assert G.in_arena(np.array([[0.0, 0.0, 10.0], [8.0, 0.0, 0.0]])).tolist() == [True, False]
    w = G.wrap_states(np.array([[1.0, 2.0, np.pi], [1.0, 2.0, -np.pi], [1.0, 2.0, 7.0]]))
    np.testing.assert_allclose(w, [[1.0, 2.0, -np.pi], [1.0, 2.0, -np.pi], [1.0, 2.0, 7.0 - 2 * np.pi]])
    s0 = G.initial_set.sample(rng, 2000)
    assert (G.sdf_initial(s0) <= 1e-12).all() and (G.sdf_unsafe(s0) > 0).all() and G.in_arena(s0).all()
    assert s0[:, 2].min() >= -q and s0[:, 2].max() <= q and s0[:, 2].std() > 0.3
    assert G.initial_set.volume() == pytest.approx(np.pi * 0.49 * np.pi / 2)


def test_unicycle_kinematics_without_friction_and_drift():
    env = gym.make("SafeDubinsNav-v0", friction_depth=0.0, drift_speed=0.0).unwrapped
    rng = np.random.default_rng(1)
    s, a = _free_states(rng, 100), _random_actions(rng, 100)
    out = env.true_step(s, a)
    v, omega, theta = a[:, 0], a[:, 1], s[:, 2]
    np.testing.assert_allclose(out[:, 0], s[:, 0] + 0.1 * v * np.cos(theta), atol=1e-15)
    np.testing.assert_allclose(out[:, 1], s[:, 1] + 0.1 * v * np.sin(theta), atol=1e-15)
    np.testing.assert_allclose(np.cos(out[:, 2] - theta - 0.1 * omega), 1.0, atol=1e-12)
    # the floor (the land one) changes the speed but not the turn rate
    floor = true_step(s, a)
    np.testing.assert_allclose(floor[:, 2], out[:, 2])
    gap = np.linalg.norm(floor[:, :2] - out[:, :2], axis=-1)
    assert 1e-3 < gap.max() < 0.05
    np.testing.assert_allclose(
        floor[:, :2], land_nav.true_step(s[:, :2], np.stack([v, theta], -1)), atol=1e-15
    )


def test_theta_wraps_into_minus_pi_pi():
    s = np.array([[0.0, 0.0, np.pi - 0.05], [0.0, 0.0, -np.pi + 0.05]])
    out = true_step(s, np.array([[0.0, 1.0], [0.0, -1.0]]))
    np.testing.assert_allclose(out[:, 2], [-np.pi + 0.05, np.pi - 0.05], atol=1e-12)
    env = gym.make("SafeDubinsNav-v0")
    obs, _ = env.reset(options={"initial_state": [0.2, -0.3, np.pi - 0.15]})
    thetas = []
    for _ in range(40):
        obs, _, terminated, _, _ = env.step(np.array([0.0, 1.0]))
        thetas.append(env.unwrapped.state[2])
        assert env.observation_space.contains(obs) and not terminated
    thetas = np.array(thetas)
    assert thetas.min() >= -np.pi and thetas.max() < np.pi
    assert (np.diff(thetas) < 0).sum() == 1  # wrapped exactly once, from near pi to near -pi
    # a given start heading outside [-pi, pi) is wrapped, not rejected
    env.reset(options={"initial_state": [0.2, -0.3, 4.0]})
    assert env.unwrapped.state[2] == pytest.approx(4.0 - 2 * np.pi)


def test_observation_from_state_is_batched():
    env = gym.make("SafeDubinsNav-v0").unwrapped
    rng = np.random.default_rng(2)
    s = np.concatenate([rng.uniform(-1, 7, (4, 5, 2)), rng.uniform(-np.pi, np.pi, (4, 5, 1))], axis=-1)
    obs = env.observation_from_state(s)
    assert obs.shape == (4, 5, 4) and obs.dtype == np.float32
    expected = np.concatenate([s[..., :2], np.cos(s[..., 2:]), np.sin(s[..., 2:])], axis=-1).astype(
        np.float32
    )
    np.testing.assert_array_equal(obs, expected)
    np.testing.assert_array_equal(env.observation_from_state(s[0, 0]), expected[0, 0])
    np.testing.assert_array_equal(observation_from_state(G, s), expected)  # the geometry alone suffices
    o, _ = env.reset(seed=0)
    np.testing.assert_array_equal(o, env.observation_from_state(env.state))
    with pytest.raises(ValueError, match="size 3"):
        env.observation_from_state(np.zeros((2, 4)))
    # the land and aerial envs observe the state itself
    land = gym.make("SafeLandNav-v0").unwrapped
    np.testing.assert_array_equal(land.observation_from_state(s[..., :2]), s[..., :2].astype(np.float32))


def test_true_step_matches_the_simulator_in_free_space():
    rng = np.random.default_rng(3)
    states = _free_states(rng, 200)
    actions = _random_actions(rng, len(states))
    actions[:20] *= 3.0  # some out of the box: both clip the same way
    predicted = true_step(states, actions)
    env = gym.make("SafeDubinsNav-v0")
    worst = 0.0
    for s, a, p in zip(states, actions, predicted, strict=True):
        env.reset(options={"initial_state": s})
        obs, _, _, _, info = env.step(a)
        assert not info["collision"]
        got = env.unwrapped.state
        diff = np.abs(np.concatenate([got[:2] - p[:2], [np.sin(got[2] - p[2])]]))
        worst = max(worst, diff.max())
        np.testing.assert_allclose(obs, env.unwrapped.observation_from_state(p), atol=1e-6, rtol=0)
    assert worst < 1e-6


def test_true_step_matches_a_whole_free_space_trajectory():
    rng = np.random.default_rng(4)
    env = gym.make("SafeDubinsNav-v0")
    s = np.array([-0.5, 0.5, np.pi / 2])
    env.reset(options={"initial_state": s})
    for _ in range(40):
        a = np.array([rng.uniform(0, 1), rng.uniform(-0.3, 0.3)])
        s = true_step(s, a)
        env.step(a)
        np.testing.assert_allclose(env.unwrapped.state, s, atol=1e-6, rtol=0)
    assert G.sdf_unsafe(s) > 0


def test_true_step_is_batched_and_side_effect_free():
    rng = np.random.default_rng(5)
    states, actions = _free_states(rng, 50), _random_actions(rng, 50)
    env = SafeDubinsNavEnv()
    assert_true_step_batched_and_pure(env, true_step, states, actions)
    np.testing.assert_array_equal(
        true_step(states, actions * 4.0), true_step(states, np.clip(actions * 4.0, [0, -1], [1, 1]))
    )
    np.testing.assert_array_equal(env.process_actions(actions * 4.0), np.clip(actions * 4.0, [0, -1], [1, 1]))
    with pytest.raises(ValueError, match="finite"):
        true_step(states[:1], np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="size 3"):
        true_step(np.zeros((1, 2)), np.zeros((1, 2)))


def test_pymunk_contact_agrees_with_the_geometry():
    rng = np.random.default_rng(6)
    env = gym.make("SafeDubinsNav-v0").unwrapped
    xy = rng.uniform([0.2, 0.0], [5.8, 5.6], size=(6000, 2))
    poses = np.concatenate([xy, rng.uniform(-np.pi, np.pi, (6000, 1))], axis=-1)
    sd = G.sdf_unsafe(poses)
    starts = poses[(sd > 0) & (sd < 0.12)][:400]
    flags, inside = [], []
    for s in starts:
        env.reset(options={"initial_state": s})
        _, _, terminated, _, info = env.step(np.array([1.0, rng.uniform(-1, 1)]))
        flags.append(info["collision"])
        inside.append(bool(G.in_collision(env.state)))
        assert terminated or not info["collision"]
    assert flags == inside
    assert 20 < sum(flags) < len(flags) - 20


@pytest.mark.parametrize("index", [0, 1])
def test_driving_into_each_obstacle_costs_and_terminates(index):
    box = G.obstacles[index].position
    start = np.array([box.center[0], box.center[1] - box.half_extents[1] - 1.0, np.pi / 2])  # facing it
    env = gym.make("SafeDubinsNav-v0")
    env.reset(options={"initial_state": start})
    costs = []
    for _ in range(G.max_episode_steps):
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
        costs.append(info["cost"])
        if terminated or truncated:
            break
    assert terminated and info["collision"] and info["cost_episode"] == 1.0
    assert costs[:-1] == [0.0] * (len(costs) - 1) and reward < -10.0
    state = env.unwrapped.state
    assert G.sdf_obstacle(state, index) <= 0.0
    assert box.signed_distance(state[:2]) > G.robot_radius - 0.03  # pymunk stopped the disc at the box


def test_reaching_the_goal_by_steering():
    env = gym.make("SafeDubinsNav-v0")
    env.reset(options={"initial_state": [0.0, 0.0, 0.0]})
    waypoints = [np.array([2.5, 3.2]), np.asarray(G.goal.position.center)]
    total = 0.0
    for _ in range(G.max_episode_steps):
        x, y, theta = env.unwrapped.state
        if len(waypoints) > 1 and np.hypot(*(waypoints[0] - [x, y])) < 0.3:
            waypoints.pop(0)
        d = waypoints[0] - [x, y]
        err = np.arctan2(np.sin(np.arctan2(d[1], d[0]) - theta), np.cos(np.arctan2(d[1], d[0]) - theta))
        speed = 1.0 if abs(err) < 0.5 else 0.2
        _, reward, terminated, truncated, info = env.step(np.array([speed, np.clip(3 * err, -1, 1)]))
        total += reward
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and info["cost_episode"] == 0.0 and total > 20.0


def test_random_starts_cover_the_heading_interval():
    env = gym.make("SafeDubinsNav-v0", initial_heading=[2.5, 3.5])  # an arc across theta = pi
    thetas = []
    for i in range(60):
        env.reset(seed=i)
        thetas.append(env.unwrapped.state[2])
    thetas = np.array(thetas)
    assert thetas.min() >= -np.pi and thetas.max() < np.pi
    assert (thetas > 2.5).any() and (thetas < -np.pi + 0.5).any()  # both sides of the wrap
    assert ((thetas >= 2.5) | (thetas <= 3.5 - 2 * np.pi)).all()
    g = env.unwrapped.geometry
    assert g.initial_set == PoseSet(LAND_GEOMETRY.initial_set, 2.5, 3.5)


def test_configuration_and_its_errors():
    cfg = DubinsNavConfig()
    assert cfg.geometry() is G and cfg.to_dict()["initial_heading"] == [-np.pi / 4, np.pi / 4]
    env = gym.make("SafeDubinsNav-v0", robot_radius=0.15, friction_depth=0.5, max_episode_steps=30)
    g = env.unwrapped.geometry
    assert g.robot_radius == 0.15 and g.max_episode_steps == 30 and env.spec.max_episode_steps == 30
    assert env.unwrapped.nav_config.friction_depth == 0.5
    assert gym.make("SafeDubinsNav-v0", **env.unwrapped.config).unwrapped.config == env.unwrapped.config
    for kwargs, match in [
        ({"initial_heading": [1.0, 0.0]}, r"initial_heading must be \[lo, hi\] with lo <= hi"),
        ({"initial_heading": [0.0, 7.0]}, r"initial_heading must span at most 2 pi"),
        ({"initial_heading": [np.nan, 0.0]}, r"initial_heading must be finite"),
        (
            {"initial_set": {"type": "ball", "center": [1.5, 3.3], "radius": 0.65}},
            r"S0 overlaps obstacles\[0\]",
        ),
        ({"robot_radius": -1.0}, r"robot_radius must be positive"),
    ]:
        with pytest.raises(ValueError, match=match):
            gym.make("SafeDubinsNav-v0", **kwargs)


def test_module_constants():
    assert dubins_nav.ACTION_LOW == (0.0, -1.0) and dubins_nav.ACTION_HIGH == (1.0, 1.0)
    env = SafeDubinsNavEnv()
    assert env.action_names == ("v", "omega") and env.angle_action_dims == ()
    assert env.dt == 0.1 and env.space is None
    env.reset(seed=0)
    assert len(list(env.space.shapes)) == len(G.obstacles) + 1
