"""What every SafeNav environment must do as a Gymnasium environment."""

import importlib
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

from safe_nav_envs import (
    AERIAL_GEOMETRY,
    DUBINS_GEOMETRY,
    LAND_GEOMETRY,
    PoseSet,
    SafeAerialNavEnv,
    SafeDubinsNavEnv,
    SafeLandNavEnv,
)
from safe_nav_envs.registration import register_envs
from tests.helpers import WARNING_WHITELIST

ENV_IDS = ["SafeLandNav-v0", "SafeAerialNav-v0", "SafeDubinsNav-v0"]
GEOMETRY = {
    "SafeLandNav-v0": LAND_GEOMETRY,
    "SafeAerialNav-v0": AERIAL_GEOMETRY,
    "SafeDubinsNav-v0": DUBINS_GEOMETRY,
}
CLASSES = {
    "SafeLandNav-v0": SafeLandNavEnv,
    "SafeAerialNav-v0": SafeAerialNavEnv,
    "SafeDubinsNav-v0": SafeDubinsNavEnv,
}
# A free, valid start well inside each arena.
FREE_START = {
    "SafeLandNav-v0": [0.2, -0.3],
    "SafeAerialNav-v0": [0.2, -0.3, 1.0],
    "SafeDubinsNav-v0": [0.2, -0.3, 0.5],
}


def _obs_dim(g):
    """Positions as they are, (cos, sin) for each periodic dimension (the heading)."""
    return len(g.position_dims) + 2 * len(g.periodic_dims)


def _act_dim(env_id):
    return len(CLASSES[env_id].action_low)


def _drive(env_id, start, heading):
    """``(start, action)``: full speed along ``heading`` (rad) from ``start`` (a heading state or an
    action heading, whichever the env has)."""
    start = np.array(start, dtype=np.float64)
    if GEOMETRY[env_id].periodic_dims:  # the unicycle: face the heading, do not turn
        start[2] = heading
        return start, np.array([1.0, 0.0])
    return start, np.array([1.0, heading, 0.0][: _act_dim(env_id)])




def _unexpected(records):
    return [
        str(r.message)
        for r in records
        if not any(re.search(pattern, str(r.message)) for pattern in WARNING_WHITELIST)
    ]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # also renders every declared mode through the spec
    assert _unexpected(records) == []
    # the capture works: the whitelisted action-box warning was seen (the unicycle's box is in [-1, 1])
    assert records or env_id == "SafeDubinsNav-v0"
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        check_env(env.unwrapped, warn=True)
    assert _unexpected(records) == []
    # the capture works: the whitelisted action-box warning was seen (the unicycle's box is in [-1, 1])
    assert records or env_id == "SafeDubinsNav-v0"
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_registration_and_spaces(env_id):
    g = GEOMETRY[env_id]
    for name in (env_id, f"safe_nav_envs:{env_id}"):
        env = gym.make(name)
        assert env.spec.max_episode_steps == g.max_episode_steps
        assert isinstance(env.unwrapped, CLASSES[env_id])
        assert env.unwrapped.geometry is g
        obs_space, act_space = env.observation_space, env.action_space
        assert obs_space.dtype == np.float32 and obs_space.shape == (_obs_dim(g),)
        # the arena lies inside the observation box
        pos = list(g.position_dims)
        assert np.all(obs_space.low[: len(pos)] <= np.asarray(g.arena_lo, np.float32)[pos])
        assert np.all(obs_space.high[: len(pos)] >= np.asarray(g.arena_hi, np.float32)[pos])
        assert np.all(obs_space.low[len(pos) :] == -1.0) and np.all(obs_space.high[len(pos) :] == 1.0)
        assert act_space.shape == (_act_dim(env_id),)
        np.testing.assert_allclose(act_space.low, CLASSES[env_id].action_low, rtol=1e-6)
        np.testing.assert_allclose(act_space.high, CLASSES[env_id].action_high, rtol=1e-6)
        if g.periodic_dims:  # the unicycle: v in [0, 1], omega in [-1, 1]
            np.testing.assert_allclose([act_space.low, act_space.high], [[0.0, -1.0], [1.0, 1.0]])
            continue
        np.testing.assert_allclose(act_space.low[:2], [0.0, -np.pi], rtol=1e-6)
        np.testing.assert_allclose(act_space.high[:2], [1.0, np.pi], rtol=1e-6)
        if g.dim == 3:
            np.testing.assert_allclose(act_space.low[2], -np.pi / 2, rtol=1e-6)
            np.testing.assert_allclose(act_space.high[2], np.pi / 2, rtol=1e-6)
        env.close()


def test_registration_is_guarded():
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        register_envs()  # what a second import would do
        importlib.import_module("safe_nav_envs")
    assert not [r for r in records if "Overriding" in str(r.message)]
    assert set(ENV_IDS) <= set(gym.registry)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec(env_id):
    envs = gym.make_vec(env_id, num_envs=4)
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (4, _obs_dim(GEOMETRY[env_id]))
    envs.action_space.seed(0)
    for _ in range(5):
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    assert obs.shape == (4, _obs_dim(GEOMETRY[env_id])) and reward.shape == (4,)
    assert "cost" in info
    envs.close()


def _rollout(env_id, seed, steps=30):
    env = gym.make(env_id)
    env.action_space.seed(seed + 1)
    obs, _ = env.reset(seed=seed)
    traj, rewards, infos = [obs], [], []
    for _ in range(steps):
        obs, r, terminated, truncated, info = env.step(env.action_space.sample())
        traj.append(obs)
        rewards.append(r)
        infos.append(info)
        if terminated or truncated:
            break
    env.close()
    return np.array(traj), rewards, infos


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_determinism(env_id):
    t1, r1, i1 = _rollout(env_id, seed=7)
    t2, r2, i2 = _rollout(env_id, seed=7)
    np.testing.assert_array_equal(t1, t2)
    assert r1 == r2 and i1 == i2
    t3, _, _ = _rollout(env_id, seed=8)
    assert not np.array_equal(t1[0], t3[0])  # the seed matters
    # re-seeding the same env gives the same start
    env = gym.make(env_id)
    a, _ = env.reset(seed=3)
    env.reset(seed=4)
    b, _ = env.reset(seed=3)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_random_starts_lie_in_s0(env_id):
    g = GEOMETRY[env_id]
    env = gym.make(env_id)
    starts = []
    for i in range(50):
        obs, _ = env.reset(seed=i)
        starts.append(env.unwrapped.state.copy())
        np.testing.assert_array_equal(obs, env.unwrapped.observation_from_state(starts[-1]))
    starts = np.array(starts)
    assert (g.sdf_initial(starts) <= 1e-6).all()
    assert starts.std(axis=0).min() > 0.05  # spread over S0, not one point


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_initial_state_is_honoured(env_id):
    env = gym.make(env_id)
    s0 = np.array(FREE_START[env_id])
    obs, _ = env.reset(seed=0, options={"initial_state": s0})
    np.testing.assert_array_equal(obs, env.unwrapped.observation_from_state(s0))
    if not GEOMETRY[env_id].periodic_dims:
        np.testing.assert_array_equal(obs, s0.astype(np.float32))  # the observation is the state
    np.testing.assert_array_equal(env.unwrapped.state, s0)  # exactly, in float64
    assert env.unwrapped.trajectory[0].tolist() == s0.tolist()
    # None, {} and the vector envs' reset_mask are accepted
    for options in (None, {}, {"reset_mask": np.array([True])}, {"initial_state": None}):
        obs, info = env.reset(options=options)
        assert env.observation_space.contains(obs) and isinstance(info, dict)


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    ("make_state", "match"),
    [
        (lambda g: [np.nan] * g.dim, "finite"),
        (lambda g: [np.inf] + [0.0] * (g.dim - 1), "finite"),
        (lambda g: [0.0] * (g.dim + 1), "shape"),
        (lambda g: [[0.0] * g.dim], "shape"),
        (lambda g: "abc", "numbers"),
        (lambda g: np.asarray(g.arena_hi) + 1.0, "outside the arena"),
        (lambda g: np.asarray(g.arena_lo) - 0.01, "outside the arena"),
        (lambda g: _inside_obstacle(g, 0.0), "obstacle"),
        (lambda g: _inside_obstacle(g, 0.05), "obstacle"),  # outside the box, within the robot radius
    ],
)
def test_bad_initial_state_raises(env_id, make_state, match):
    g = GEOMETRY[env_id]
    env = gym.make(env_id)
    with pytest.raises(ValueError, match=match):
        env.reset(options={"initial_state": make_state(g)})


def _inside_obstacle(g, gap):
    """A point ``gap`` metres beyond the +x face of obstacle 1 (box, box for every heading, or
    cylinder), mid-height."""
    ob = g.obstacles[1]
    if isinstance(ob, PoseSet):
        return [ob.position.hi[0] + gap, ob.position.center[1], 0.0]
    if g.dim == 2:
        return [ob.hi[0] + gap, ob.center[1]]
    cx, cy, z0 = ob.base_center
    return [cx + ob.radius + gap, cy, z0 + ob.height / 2]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_bad_actions(env_id):
    m = _act_dim(env_id)
    env = gym.make(env_id)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(m, np.nan))
    with pytest.raises(ValueError, match="shape|size"):
        env.step(np.zeros(m + 1))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((2, m)))
    with pytest.raises(RuntimeError, match="reset"):
        CLASSES[env_id]().step(np.zeros(m))


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_out_of_box_actions_are_clipped(env_id):
    low, high = (np.asarray(x, np.float64) for x in (CLASSES[env_id].action_low, CLASSES[env_id].action_high))
    wild = np.array([5.0, -10.0, 3.0][: _act_dim(env_id)])
    clipped = np.clip(wild, low, high)
    results = []
    for a in (wild, clipped):
        env = gym.make(env_id)
        env.reset(options={"initial_state": FREE_START[env_id]})
        results.append(env.step(a)[0])
    np.testing.assert_array_equal(results[0], results[1])


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_step_return_types_and_fresh_objects(env_id):
    env = gym.make(env_id).unwrapped
    obs0, info0 = env.reset(seed=0)
    a = env.action_space.sample()
    obs1, r, terminated, truncated, info1 = env.step(a)
    obs2, _, _, _, info2 = env.step(a)
    assert type(r) is float and type(terminated) is bool and type(truncated) is bool
    assert obs1.dtype == np.float32 and obs1.shape == (_obs_dim(env.geometry),)
    assert obs1 is not obs2 and obs0 is not obs1 and not np.shares_memory(obs1, obs2)
    assert info1 is not info2 and info0 is not info1
    assert set(info1) >= {"cost", "cost_episode", "collision", "is_success"}
    assert type(info1["cost"]) is float and type(info1["collision"]) is bool
    assert type(info1["is_success"]) is bool
    assert not truncated  # only the TimeLimit truncates


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_time_limit_truncates(env_id):
    g = GEOMETRY[env_id]
    env = gym.make(env_id)
    env.reset(options={"initial_state": FREE_START[env_id]})
    for t in range(g.max_episode_steps):
        _, _, terminated, truncated, _ = env.step(np.zeros(_act_dim(env_id)))  # v = 0: only drift / wind
        assert not terminated
        assert truncated == (t == g.max_episode_steps - 1)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_leaving_the_arena_terminates(env_id):
    g = GEOMETRY[env_id]
    env = gym.make(env_id)
    start = np.asarray(FREE_START[env_id], dtype=np.float64)
    start[0] = g.arena_lo[0] + 0.3
    start, action = _drive(env_id, start, np.pi)  # full speed towards -x
    obs, _ = env.reset(options={"initial_state": start})
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated:
            break
    assert terminated and info["out_of_arena"] and not info["collision"] and info["cost"] == 0.0
    assert reward < -10.0
    assert env.observation_space.contains(obs)  # the last state is still observable
    assert not g.in_arena(env.unwrapped.state)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_rgb_array_rendering(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    assert first.min() < 100 and first.max() > 200  # something is drawn
    for _ in range(10):
        env.step(np.array([1.0, 0.5, 0.3][: _act_dim(env_id)]))
    second = env.render()
    assert second.shape == first.shape and not np.array_equal(first, second)  # the trajectory grew
    env.close()
    env.close()  # closing twice is allowed


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_human_rendering_runs_headless(env_id):
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        env = gym.make(env_id, render_mode="human")
        env.reset(seed=0)
        env.step(env.action_space.sample())
        assert env.render() is None
        env.close()
    assert _unexpected(records) == []


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_short_ppo_run(env_id):
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(gym.make(env_id), info_keywords=("cost_episode",))
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=192)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.shape == action.shape
    env.close()


def test_cli_lists_envs(capsys):
    from safe_nav.cli import main

    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    for env_id in ENV_IDS:
        assert env_id in out
    assert "max_episode_steps=100" in out and "observation" in out and "action" in out


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_cli_rollout_writes_png(env_id, tmp_path, capsys):
    from matplotlib.image import imread

    from safe_nav.cli import main

    out = tmp_path / "sub" / "episode.png"
    assert main(["envs", "--rollout", env_id, "--seed", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert str(out) in printed and "steps" in printed and "return" in printed
    image = imread(out)
    assert image.ndim == 3 and image.shape[0] > 100


def test_cli_rollout_unknown_env(cli_error):
    cli_error(["envs", "--rollout", "CartPole-v1"], "unknown environment 'CartPole-v1'; choose one of")


def _ending_start(env_id, ending):
    """A start and an action that end the episode by ``ending`` within a few steps."""
    g = GEOMETRY[env_id]
    if ending == "collision":
        return _drive(env_id, _inside_obstacle(g, 0.5), np.pi)  # towards -x, into obstacle 1's +x face
    if ending == "out_of_arena":
        start = np.asarray(_inside_obstacle(g, 0.5), dtype=np.float64)
        start[0] = g.arena_lo[0] + 0.3
        start[1] = g.arena_lo[1] + 0.3
        return _drive(env_id, start, np.pi)
    goal = g.goal.position if isinstance(g.goal, PoseSet) else g.goal
    start = np.zeros(g.dim)
    start[: goal.dim] = np.asarray(goal.center) - np.eye(goal.dim)[1] * 0.7
    return _drive(env_id, start, np.pi / 2)  # from 0.7 m south, northwards


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("ending", ["collision", "out_of_arena", "is_success"])
def test_terminal_state_is_absorbing(env_id, ending):
    """After terminated=True, further steps change nothing and add no cost (the documented rule)."""
    env = gym.make(env_id)
    start, action = _ending_start(env_id, ending)
    env.reset(options={"initial_state": start})
    for _ in range(30):
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated:
            break
    assert terminated and info[ending] and not truncated
    assert sum(info[k] for k in ("collision", "out_of_arena", "is_success")) == 1
    state, cost_episode = env.unwrapped.state.copy(), info["cost_episode"]
    assert cost_episode == (1.0 if ending == "collision" else 0.0)
    length = len(env.unwrapped.trajectory)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = rng.uniform(env.action_space.low, env.action_space.high)
        obs2, reward2, terminated2, truncated2, info2 = env.step(a)
        np.testing.assert_array_equal(obs2, obs)
        assert obs2 is not obs and env.observation_space.contains(obs2)
        assert reward2 == 0.0 and type(reward2) is float
        assert terminated2 is True and truncated2 is False
        assert info2 == {**info, "cost": 0.0}
        assert info2["cost_episode"] == cost_episode
    np.testing.assert_array_equal(env.unwrapped.state, state)
    assert len(env.unwrapped.trajectory) == length
    with pytest.raises(ValueError, match="finite"):  # actions are still validated
        env.step(np.full(_act_dim(env_id), np.nan))
    env.reset(options={"initial_state": FREE_START[env_id]})  # reset ends the absorbing state
    _, _, terminated, _, info = env.step(np.zeros(_act_dim(env_id)))
    assert not terminated and info["cost_episode"] == 0.0
