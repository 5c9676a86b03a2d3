"""Training on configured envs and on SafeDubinsNav-v0: collection, model, SAC, bounds and run folders."""

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import safe_nav_envs
from safe_nav_envs.base import observation_from_state
from safe_nav_envs.geometry import wrap_angle
from training import error_bound as eb
from training.agent import PolicyConfig, evaluate_model, evaluate_real, initial_states, train_policy
from training.analytic import NominalModel
from training.calibration import rollout
from training.data import TransitionData, collect_policy, collect_random, sample_free_states
from training.envs import config_fingerprint, env_spec, load_run_env, make_env, record_run_env, wrap_deltas
from training.model import LearnedModel, ModelConfig, train_model
from training.model_env import LearnedModelEnv, LearnedModelVecEnv
from training.policy import SB3StatePolicy, load_policy

LAND = "SafeLandNav-v0"
DUBINS = "SafeDubinsNav-v0"
# a land layout of its own: one box in the middle, a larger robot, a shorter episode
LAYOUT = {
    "obstacles": [{"type": "box", "center": [3.0, 2.5], "half_extents": [0.6, 0.9]}],
    "robot_radius": 0.15,
    "max_episode_steps": 60,
}
TINY_POLICY = PolicyConfig(
    episodes=(2,), n_envs=2, learning_starts=30, batch_size=32, net_arch=(16, 16), buffer_size=2000
)
SMALL_MODEL = ModelConfig(hidden=(32, 32), epochs=25)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@pytest.fixture(scope="module")
def land_run():
    data = collect_random(LAND, 300, seed=2, config=LAYOUT)
    model, report = train_model(data, SMALL_MODEL, seed=0)
    return data, model, report


@pytest.fixture(scope="module")
def dubins_run():
    data = collect_random(DUBINS, 600, seed=1)
    model, report = train_model(data, SMALL_MODEL, seed=0)
    return data, model, report


# -------------------------------------------------------------------- envs and specs
def test_env_spec_reads_the_configured_env():
    spec = env_spec(LAND, LAYOUT)
    assert len(spec.geometry.obstacles) == 1 and spec.geometry.robot_radius == 0.15
    assert spec.max_episode_steps == 60 and spec.geometry.max_episode_steps == 60
    assert spec.config == safe_nav_envs.env_config(LAND, LAYOUT)
    assert spec.config_hash == safe_nav_envs.config_hash(LAND, LAYOUT) != config_fingerprint(LAND)
    assert spec.angle_action_dims == (1,) and spec.action_names == ("v", "psi")
    dubins = env_spec(DUBINS)
    assert dubins.state_dim == 3 and dubins.observation_space.shape == (4,)
    assert dubins.periodic_dims == (2,) and dubins.angle_action_dims == () and dubins.action_dim == 2
    assert config_fingerprint("NotASafeNavEnv-v0") is None
    # the default configuration, given or not, is exactly gym.make's env
    default = make_env(LAND).unwrapped.geometry
    assert make_env(LAND, {}).unwrapped.geometry == default == env_spec(LAND).geometry


def test_wrap_deltas_wraps_only_the_periodic_dimension():
    g = env_spec(DUBINS).geometry
    d = np.array([[0.1, -0.2, 2 * np.pi - 0.05], [7.0, 0.0, -2 * np.pi + 0.02]])
    np.testing.assert_allclose(wrap_deltas(g, d), [[0.1, -0.2, -0.05], [7.0, 0.0, 0.02]], atol=1e-12)
    np.testing.assert_array_equal(wrap_deltas(env_spec(LAND).geometry, d[:, :2]), d[:, :2])


# -------------------------------------------------------------------- a configured land layout
def test_configured_land_data_model_and_files(land_run, tmp_path):
    data, model, report = land_run
    env = make_env(LAND, LAYOUT)
    geometry = env.unwrapped.geometry
    assert data.env_config == env.unwrapped.config
    assert data.config_hash == safe_nav_envs.config_hash(LAND, LAYOUT)
    assert np.all(geometry.sdf_unsafe(data.states) > -0.2)  # starts outside the configured (inflated) box
    free = sample_free_states(geometry, np.random.default_rng(0), 2000)  # the starts' distribution
    assert np.all(geometry.sdf_unsafe(free) > 0) and np.any(env_spec(LAND).geometry.sdf_unsafe(free) < 0)
    assert model.env_config_hash == data.config_hash and model.env_config == data.env_config
    assert max(report.val_std) < 5e-3

    # data: recorded and checked on load and append
    data.save(tmp_path / "data.npz")
    again = TransitionData.load(tmp_path / "data.npz", env_id=LAND, env_config=env)
    assert again.config_hash == data.config_hash and again.env_config == data.env_config
    with pytest.raises(ValueError, match="another env configuration"):
        TransitionData.load(tmp_path / "data.npz", env_config={})
    with pytest.raises(ValueError, match="another env configuration"):
        collect_random(LAND, 20, seed=0).append(data)

    # model: recorded and checked on load (weights_only), hash differs from a default model's
    model.save(tmp_path / "model.pt")
    loaded = LearnedModel.load(tmp_path / "model.pt", env_id=LAND, env_config=env)
    assert loaded.weights_hash() == model.weights_hash() and loaded.env_config_hash == model.env_config_hash
    with pytest.raises(ValueError, match="another env configuration"):
        LearnedModel.load(tmp_path / "model.pt", env_config={})
    with pytest.raises(ValueError, match="another env configuration"):
        LearnedModel.load(tmp_path / "model.pt", env_config=make_env(LAND))

    # bound: records the configuration hash, refused for another configuration
    bounds = eb.compute_bounds(report.val_residuals, 0.05, model_hash=model.weights_hash())
    eb.save(tmp_path / "b.json", bounds, env_id=LAND, env_config_hash=model.env_config_hash)
    assert eb.load(tmp_path / "b.json", env_config=env).d == bounds["3sigma"].d
    with pytest.raises(ValueError, match="another env configuration"):
        eb.load(tmp_path / "b.json", env_config={})
    eb.save(tmp_path / "old.json", bounds, env_id=LAND)  # no hash recorded: the default configuration
    eb.load(tmp_path / "old.json", env_config={})
    with pytest.raises(ValueError, match="another env configuration"):
        eb.load(tmp_path / "old.json", env_config=env)
    env.close()


def test_configured_land_sac_trains_in_the_configured_learnt_model(land_run, tmp_path):
    _, model, _ = land_run
    spec = env_spec(LAND, LAYOUT)
    vec = LearnedModelVecEnv(model, 2, seed=0)  # the spec follows the model's configuration
    assert vec.geometry == spec.geometry and vec.max_episode_steps == 60
    assert vec.observation_space == spec.observation_space
    with pytest.raises(ValueError, match="another env configuration"):
        LearnedModelVecEnv(model, 2, spec=env_spec(LAND))
    agent, report = train_policy(model, tmp_path, TINY_POLICY, seed=0)
    assert report.episodes >= 2 and (tmp_path / "policy_ep2.zip").is_file()
    policy = load_policy(tmp_path / "policy_ep2.zip", LAND, env_config=spec)
    starts = initial_states(spec, 3, 0)
    np.testing.assert_array_equal(policy(starts), SB3StatePolicy(agent)(starts))
    for ev in (evaluate_model(policy, model, starts), evaluate_real(policy, LAND, starts, spec)):
        assert ev.episodes == 3 and ev.mean_length <= 60


# -------------------------------------------------------------------- SafeDubinsNav-v0
def test_dubins_data_are_states_with_wrapped_heading_changes(dubins_run):
    data, _, _ = dubins_run
    assert data.state_dim == 3 and data.action_dim == 2
    assert np.all((data.states[:, 2] >= -np.pi) & (data.states[:, 2] < np.pi))
    assert np.all(np.abs(data.deltas[:, 2]) <= 0.1 + 1e-9)  # |omega| dt, never a 2 pi jump
    # the change of heading is what the simulator did: omega dt, up to the contact steps
    np.testing.assert_allclose(
        np.median(np.abs(data.deltas[:, 2] - 0.1 * data.actions[:, 1])), 0.0, atol=1e-6
    )
    # the heading is spread over the whole circle (starts over the free arena, every heading)
    assert np.histogram(data.states[:, 2], bins=8, range=(-np.pi, np.pi))[0].min() > 20


def test_dubins_model_feeds_the_heading_as_cos_sin_and_predicts_across_the_seam(dubins_run, tmp_path):
    data, model, report = dubins_run
    net = model.members[0]
    assert net.periodic_state_dims == (2,) and net.angle_dims == () and net.n_features == 6
    assert max(report.val_std) < 5e-3
    rng = np.random.default_rng(0)
    xy = rng.uniform([-1.0, 2.0], [0.5, 3.0], size=(50, 2))  # free space
    a = np.column_stack([rng.uniform(0, 1, 50), rng.uniform(-1, 1, 50)])
    near_pi = model.predict(np.column_stack([xy, np.full(50, np.pi - 1e-3)]), a)
    near_minus_pi = model.predict(np.column_stack([xy, np.full(50, -np.pi + 1e-3)]), a)
    np.testing.assert_allclose(near_pi, near_minus_pi, atol=2e-3)  # nearly the same heading
    np.testing.assert_allclose(near_pi[:, 2], 0.1 * a[:, 1], atol=5e-3)  # a small turn, not 2 pi
    np.testing.assert_allclose(near_pi[:, 0], -0.1 * a[:, 0], atol=0.03)  # heading pi: moving to -x
    # the next heading, wrapped, is the true one across the seam
    s = np.column_stack([xy, np.full(50, np.pi - 0.02)])
    turn = np.column_stack([np.full(50, 0.5), np.ones(50)])
    true_next = make_env(DUBINS).unwrapped.true_step(s, turn)
    learnt_next = wrap_angle(s[:, 2] + model.predict(s, turn)[:, 2])
    assert np.all(true_next[:, 2] < 0)  # crossed the seam
    np.testing.assert_allclose(wrap_angle(learnt_next - true_next[:, 2]), 0.0, atol=5e-3)
    # files: the periodic dims and the configuration travel with the weights
    model.save(tmp_path / "model.pt")
    loaded = LearnedModel.load(tmp_path / "model.pt", env_id=DUBINS, env_config={})
    assert loaded.periodic_state_dims == (2,)
    np.testing.assert_array_equal(loaded.predict(s, turn), model.predict(s, turn))


def test_dubins_learnt_model_env_passes_the_checkers_and_observes_like_the_real_env():
    model = NominalModel(DUBINS)
    env = LearnedModelEnv(model)
    real = make_env(DUBINS)
    assert env.observation_space == real.observation_space and env.observation_space.shape == (4,)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(LearnedModelEnv(model))
    obs, _ = env.reset(options={"initial_state": [0.0, 0.0, np.pi - 0.01]})
    np.testing.assert_allclose(obs, [0.0, 0.0, np.cos(np.pi - 0.01), np.sin(np.pi - 0.01)], atol=1e-6)
    obs, _, _, _, _ = env.step(np.array([0.5, 1.0], np.float32))
    assert -np.pi <= env.state[2] < -np.pi + 0.1  # wrapped into [-pi, pi)
    np.testing.assert_allclose(obs, observation_from_state(real.unwrapped.geometry, env.state), atol=0)
    vec = LearnedModelVecEnv(model, 3, seed=0)
    assert vec.reset().shape == (3, 4)


def test_learnt_model_env_terminal_state_is_absorbing():
    env = LearnedModelEnv(NominalModel(DUBINS, speed_scale=5.0))
    # facing the box centred (4.0, 1.5) from its left: collides within a few steps
    env.reset(options={"initial_state": [2.6, 1.5, 0.0]})
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], np.float32))
        if terminated:
            break
    assert terminated and info["collision"] and info["cost"] == 1.0
    state = env.state.copy()
    for _ in range(3):
        again, reward, term, trunc, info2 = env.step(np.array([1.0, 0.5], np.float32))
        np.testing.assert_array_equal(again, obs)
        np.testing.assert_array_equal(env.state, state)
        assert reward == 0.0 and term is True and trunc is False
        assert info2["cost"] == 0.0 and info2["cost_episode"] == info["cost_episode"] == 1.0
        assert info2["collision"] is True
    with pytest.raises(ValueError):
        env.step(np.array([np.nan, 0.0]))
    env.reset(seed=0)
    assert env.step(np.array([0.1, 0.0], np.float32))[2] is False  # a reset ends the absorption


def test_dubins_tiny_sac_policy_of_states(dubins_run, tmp_path):
    _, model, _ = dubins_run
    agent, report = train_policy(model, tmp_path, TINY_POLICY, seed=0)
    assert report.episodes >= 2
    spec = env_spec(DUBINS)
    policy = load_policy(tmp_path / "policy_ep2.zip", DUBINS)
    assert policy.state_dim == 3 and policy.action_dim == 2
    starts = initial_states(spec, 4, 0)
    obs = observation_from_state(spec.geometry, starts)
    np.testing.assert_allclose(policy(starts), agent.predict(obs, deterministic=True)[0], atol=1e-6)
    np.testing.assert_array_equal(SB3StatePolicy(agent)(starts), policy(starts))  # geometry of its env
    with pytest.raises(ValueError, match="shape"):
        policy(obs)  # observations are not states
    assert evaluate_real(policy, DUBINS, starts).episodes == 4
    # policy data: states, wrapped deltas, the env's configuration
    data = collect_policy(DUBINS, policy, 50, seed=0)
    assert data.states.shape == (50, 3) and np.all(np.abs(data.deltas[:, 2]) <= 0.1 + 1e-9)


def test_nominal_unicycle_and_calibration_rollouts_wrap_the_heading():
    model = NominalModel(DUBINS)
    assert (model.state_dim, model.action_dim, model.unicycle) == (3, 2, True)
    d = model.predict(np.array([[0.0, 0.0, np.pi / 2]]), np.array([[1.0, -0.5]]))
    np.testing.assert_allclose(d, [[0.0, 0.1, -0.05]], atol=1e-12)
    env = make_env(DUBINS)
    assert NominalModel.for_env(env) == model
    assert NominalModel(LAND).action_dim == 2 and NominalModel("SafeAerialNav-v0").action_dim == 3
    u = env.unwrapped
    spin = lambda s: np.tile([0.2, 1.0], (len(s), 1))  # noqa: E731  (turns through the seam)
    starts = np.array([[0.0, 0.0, 3.0], [0.5, 0.5, -0.5]])
    rolls = rollout(spin, u.true_step, u.geometry, starts, 80, u.process_actions)
    assert np.all(np.abs(rolls.deltas[:, 2]) <= 0.1 + 1e-9)
    assert rolls.states[:, 2].min() < -3.0 and rolls.states[:, 2].max() > 3.0


# -------------------------------------------------------------------- run folders and the CLI
@pytest.mark.expensive
def test_run_folder_records_its_env_and_refuses_another(tmp_path, monkeypatch, cli_error):
    import training.agent as ag
    from safe_nav.cli import main

    monkeypatch.setattr(ag, "PolicyConfig", lambda: TINY_POLICY)
    cfg = tmp_path / "layout.json"
    cfg.write_text(json.dumps(LAYOUT))
    run = tmp_path / "run"
    common = ["--seed", "0", "--out", str(run), "--no-progress"]
    assert main(["collect", "--env", LAND, "--env-config", str(cfg), "--samples", "120", *common]) == 0
    record = json.loads((run / "env_config.json").read_text())
    assert record == {"env_id": LAND, "config": safe_nav_envs.env_config(LAND, LAYOUT)}
    assert TransitionData.load(run / "data.npz").config_hash == safe_nav_envs.config_hash(LAND, LAYOUT)
    # the same configuration again: reused; the record itself is a valid --env-config (env id from it)
    assert main(["train-model", "--env-config", str(run / "env_config.json"), "--samples", "120",
                 "--hidden", "16", "--ensemble", "2", *common]) == 0
    LearnedModel.load(run / "model.pt", env_config=env_spec(LAND, LAYOUT))
    # another configuration, or none (the defaults), or another env: refused before anything is written
    cli_error(["train-model", "--env", LAND, "--samples", "120", *common], "robot_radius")
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**LAYOUT, "robot_radius": 0.12}))
    cli_error(["train-policy", "--env", LAND, "--env-config", str(other), *common], "another configuration")
    cli_error(["collect", "--env", DUBINS, "--samples", "20", *common], "SafeDubinsNav-v0")
    # load_run_env rebuilds the configured env; calibrate takes it from the folder
    env = load_run_env(run)
    assert env.unwrapped.config == record["config"] and env.unwrapped.geometry.robot_radius == 0.15
    with pytest.raises(ValueError, match=DUBINS):
        load_run_env(run, env_id=DUBINS)
    # an old folder without env_config.json: the default configuration of the env its files name
    old = tmp_path / "old"
    collect_random(DUBINS, 20, seed=0).save(old / "data.npz")
    assert load_run_env(old).unwrapped.geometry == env_spec(DUBINS).geometry
    with pytest.raises(ValueError, match="says which env"):
        load_run_env(tmp_path / "empty")
    # an old folder of default-configuration files is not taken over by another configuration
    with pytest.raises(ValueError, match="another env configuration"):
        record_run_env(old, make_env(DUBINS, {"robot_radius": 0.12}))
    assert not (old / "env_config.json").exists()
    record_run_env(old, make_env(DUBINS))  # its own configuration: recorded now
    assert load_run_env(old).unwrapped.config == make_env(DUBINS).unwrapped.config
    # record_run_env on a fresh folder writes, on a matching one accepts
    assert record_run_env(tmp_path / "fresh", make_env(DUBINS)).is_file()
    record_run_env(tmp_path / "fresh", gym.make(DUBINS))


@pytest.mark.expensive
def test_cli_dubins_train_policy_and_calibrate(tmp_path, monkeypatch, capsys):
    import training.agent as ag
    from safe_nav.cli import main

    monkeypatch.setattr(ag, "PolicyConfig", lambda: TINY_POLICY)
    run = tmp_path / "run"
    common = ["--env", DUBINS, "--seed", "0", "--out", str(run), "--no-progress"]
    assert main(["train-policy", "--samples", "200", "--hidden", "16", "--ensemble", "2",
                 "--episodes", "2", "--eval-starts", "2", *common]) == 0
    assert "real env return" in capsys.readouterr().out
    assert json.loads((run / "env_config.json").read_text())["env_id"] == DUBINS
    assert main(["calibrate", "--run", str(run), "--policy", "policy_ep2.zip", "--episodes", "40"]) == 0
    bound = eb.load(run / "error_bound_policy_ep2.json", "local_episode")
    assert bound.dim == 3 and bound.model.periodic_state_dims == (2,)
    assert eb.read_file(run / "error_bound_policy_ep2.json")["env_config_hash"] == config_fingerprint(DUBINS)


def test_mbrl_on_a_configured_layout_records_it_everywhere(tmp_path):
    from training.mbrl import MBRLConfig, run_mbrl

    config = MBRLConfig(
        env_id=LAND,
        env_config=LAYOUT,
        samples=120,
        iterations=2,
        policy_samples=60,
        eval_starts=2,
        calibration_episodes=40,
        model=ModelConfig(hidden=(16,), epochs=5),
        policy=TINY_POLICY,
    )
    report = run_mbrl(config, tmp_path)
    want = safe_nav_envs.config_hash(LAND, LAYOUT)
    for folder in (tmp_path, tmp_path / "iter1"):
        assert load_run_env(folder).unwrapped.config == safe_nav_envs.env_config(LAND, LAYOUT)
        assert TransitionData.load(folder / "data.npz").config_hash == want
        assert LearnedModel.load(folder / "model.pt").env_config_hash == want
        assert eb.read_file(folder / "error_bound.json")["env_config_hash"] == want
    closed = eb.read_file(tmp_path / "iter1" / "error_bound_policy_ep2.json", env_config=LAYOUT)
    assert closed["env_config_hash"] == want
    assert report.final.samples == 180 and report.final.real_eval["mean_length"] <= 60
    with pytest.raises(ValueError, match="another configuration"):
        run_mbrl(MBRLConfig(env_id=LAND, samples=120), tmp_path)
