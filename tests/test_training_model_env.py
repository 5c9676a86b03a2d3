"""The learnt-model envs: Gymnasium and SB3 checks, the real env's reward and limits, vec == one by one."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from safe_nav_envs.task import step_outcome
from training.analytic import NominalModel
from training.envs import env_spec
from training.model_env import LearnedModelEnv, LearnedModelVecEnv

ENV = "SafeLandNav-v0"


@pytest.fixture(scope="module")
def spec():
    return env_spec(ENV)


def test_passes_gymnasium_and_sb3_checks(spec):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the physical-unit action box warning
        gym_check_env(LearnedModelEnv(NominalModel(), spec), skip_render_check=True)
        sb3_check_env(LearnedModelEnv(NominalModel(), spec))
        gym_check_env(LearnedModelEnv(NominalModel("SafeAerialNav-v0")), skip_render_check=True)


def test_same_spaces_reward_and_info_as_the_real_env(spec):
    env = LearnedModelEnv(NominalModel(), spec)
    assert env.observation_space == spec.observation_space and env.action_space == spec.action_space
    obs, _ = env.reset(seed=0)
    assert spec.geometry.sdf_initial(obs.astype(float)) <= 1e-6
    s = env.state.copy()
    obs, reward, term, trunc, info = env.step(np.array([1.0, 0.6], np.float32))
    expected = s + NominalModel().predict(s[None], np.array([[1.0, 0.6]], np.float32).astype(float))[0]
    np.testing.assert_allclose(env.state, expected, atol=1e-7)
    out = step_outcome(spec.geometry, s[None], env.state[None])
    assert reward == pytest.approx(float(out.reward[0]))
    assert set(info) >= {"cost", "cost_episode", "collision", "is_success", "out_of_arena"}


def test_time_limit_collision_and_goal(spec):
    still = LearnedModelEnv(NominalModel(speed_scale=0.0), spec)
    still.reset(seed=1)
    for t in range(spec.max_episode_steps):
        _, _, term, trunc, _ = still.step(np.array([1.0, 0.0], np.float32))
        assert not term and trunc == (t == spec.max_episode_steps - 1)
    env = LearnedModelEnv(NominalModel(), spec)
    env.reset(options={"initial_state": [2.85, 1.5]})  # 5 cm left of obstacle 2 (inflated)
    _, r, term, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert term and info["collision"] and info["cost"] == 1.0 and r < -10
    env.reset(options={"initial_state": [5.45, 4.5]})
    _, r, term, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert term and info["is_success"] and not info["collision"] and r > 10
    with pytest.raises(ValueError, match="inside an obstacle"):
        env.reset(options={"initial_state": [4.0, 1.5]})


def test_ground_is_clamped_in_the_aerial_env():
    env = LearnedModelEnv(NominalModel("SafeAerialNav-v0"))
    env.reset(options={"initial_state": [0.0, 0.0, 0.05]})
    obs, *_ = env.step(np.array([1.0, 0.0, -np.pi / 2], np.float32))
    assert obs[2] == 0.0


def test_vec_env_equals_stepping_the_env_one_by_one(spec):
    n, seed, steps = 3, 7, 250
    model = NominalModel(speed_scale=3.0)  # fast, so that episodes end by goal, collision and exit
    vec = LearnedModelVecEnv(model, n, spec, seed=seed)
    singles = [LearnedModelEnv(model, spec) for _ in range(n)]
    obs_v = vec.reset()
    obs_s = np.array([e.reset(seed=seed + i)[0] for i, e in enumerate(singles)])
    np.testing.assert_array_equal(obs_v, obs_s)
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(steps):
        actions = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0.2, 1.0, n)]).astype(np.float32)
        obs_v, rew_v, done_v, infos = vec.step(actions)
        for i, e in enumerate(singles):
            o, r, term, trunc, info = e.step(actions[i])
            assert done_v[i] == (term or trunc)
            assert rew_v[i] == pytest.approx(r, abs=1e-5)
            assert infos[i]["collision"] == info["collision"]
            if term or trunc:
                ended += 1
                np.testing.assert_allclose(infos[i]["terminal_observation"], o, atol=1e-6)
                assert infos[i]["episode"]["l"] == e.steps
                o, _ = e.reset()
            np.testing.assert_allclose(obs_v[i], o, atol=1e-6)
    assert ended >= 5 and vec.episodes_done == ended


def test_vec_env_attributes_and_methods_honour_indices(spec):
    vec = LearnedModelVecEnv(NominalModel(), 3, spec, seed=0)
    vec.reset()
    states = vec.states.copy()
    assert np.array_equal(np.array(vec.get_attr("state")), states)
    np.testing.assert_array_equal(vec.get_attr("state", [2])[0], states[2])
    assert vec.get_attr("geometry", [0, 1]) == [spec.geometry, spec.geometry]
    vec.set_attr("state", [1.0, 1.0], indices=[1])
    np.testing.assert_array_equal(vec.states, [states[0], [1.0, 1.0], states[2]])
    vec.set_attr("steps", 5, indices=2)
    assert vec.get_attr("steps") == [0, 0, 5]
    with pytest.raises(ValueError, match="shared by all 3 sub-envs"):
        vec.set_attr("max_episode_steps", 10, indices=[0])
    vec.set_attr("max_episode_steps", 10)
    assert vec.max_episode_steps == 10
    # reset of one sub-env: only that one, exactly as LearnedModelEnv.reset(seed=...)
    [(obs, info)] = vec.env_method("reset", seed=11, indices=[0])
    single, _ = LearnedModelEnv(NominalModel(), spec).reset(seed=11)
    np.testing.assert_array_equal(obs, single)
    np.testing.assert_array_equal(vec.states[1:], [[1.0, 1.0], states[2]])
    assert vec.get_attr("steps") == [0, 0, 5] and info == {"cost_episode": 0.0}
    vec.env_method("reset", options={"initial_state": [0.5, 0.5]}, indices=[1, 2])
    np.testing.assert_array_equal(vec.states[1:], [[0.5, 0.5], [0.5, 0.5]])
    with pytest.raises(ValueError, match="method 'close'"):
        vec.env_method("close", indices=[1])
    assert vec.env_method("close") == [None, None, None]


def test_terminal_state_is_absorbing_as_in_the_real_env(spec):
    env = LearnedModelEnv(NominalModel(), spec)
    real = gym.make(ENV).unwrapped
    for e in (env, real):
        e.reset(options={"initial_state": [2.85, 1.5]})  # 5 cm left of obstacle 2 (inflated)
    first = [e.step(np.array([1.0, 0.0], np.float32)) for e in (env, real)]
    again = [e.step(np.array([0.5, 1.0], np.float32)) for e in (env, real)]
    for (obs, _, term, _, info), (obs2, r2, term2, trunc2, info2) in zip(first, again, strict=True):
        assert term and info["collision"]
        np.testing.assert_array_equal(obs2, obs)
        assert (r2, term2, trunc2, info2["cost"], info2["cost_episode"]) == (0.0, True, False, 0.0, 1.0)
    assert sorted(again[0][4]) == sorted(again[1][4])
