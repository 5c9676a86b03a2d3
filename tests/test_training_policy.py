"""SB3 policies as StatePolicy, loading, checkpoints at episode counts, Ctrl-C, determinism."""

import warnings
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC, TD3

from safe_nav_core.interfaces import StatePolicy
from training.agent import PolicyConfig, checkpoint_name, evaluate_model, evaluate_real, train_policy
from training.analytic import NominalModel
from training.envs import env_spec
from training.model_env import LearnedModelEnv, LearnedModelVecEnv
from training.policy import SB3StatePolicy, detect_algorithm, load_policy

ENV = "SafeLandNav-v0"
TINY = PolicyConfig(n_envs=2, learning_starts=50, batch_size=32, net_arch=(16, 16), buffer_size=5000)


@pytest.fixture(scope="module")
def spec():
    return env_spec(ENV)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@pytest.mark.parametrize("algo", [SAC, PPO, TD3])
def test_state_policy_equals_predict(algo, spec):
    vec = LearnedModelVecEnv(NominalModel(), 2, spec, seed=0)
    kwargs = {} if algo is PPO else {"buffer_size": 1000}
    model = algo("MlpPolicy", vec, seed=0, device="cpu", **kwargs)
    policy = SB3StatePolicy(model)
    assert isinstance(policy, StatePolicy)
    states = np.random.default_rng(0).uniform([-1.5, -1.5], [7.5, 6.5], size=(64, 2))
    expected, _ = model.predict(states.astype(np.float32), deterministic=True)
    np.testing.assert_array_equal(policy(states), expected)
    assert policy(states).shape == (64, 2)
    # what SB3StatePolicy computed before it used the public predict: _predict, then unscale or clip
    with torch.no_grad():
        raw = model.policy._predict(torch.as_tensor(states.astype(np.float32)), deterministic=True).numpy()
    space = model.action_space
    squash = model.policy.squash_output
    before = model.policy.unscale_action(raw) if squash else np.clip(raw, space.low, space.high)
    np.testing.assert_array_equal(policy(states), before)
    # batched in chunks (a matmul's rounding depends on the batch size), or around the bare network
    np.testing.assert_allclose(SB3StatePolicy(model, chunk=7)(states), expected, rtol=0, atol=1e-5)
    bare = SB3StatePolicy(model.policy, algorithm=algo.__name__)
    np.testing.assert_array_equal(bare(states), expected)
    assert bare.algorithm == policy.algorithm == algo.__name__
    assert policy(states[:0]).shape == (0, 2)
    with pytest.raises(ValueError, match="shape"):
        policy(np.zeros((4, 3)))


def test_load_policy_detects_the_algorithm_and_checks_spaces(spec, tmp_path):
    for algo in (SAC, PPO):
        kwargs = {} if algo is PPO else {"buffer_size": 1000}
        model = algo("MlpPolicy", LearnedModelEnv(NominalModel(), spec), seed=0, device="cpu", **kwargs)
        path = tmp_path / f"{algo.__name__}.zip"
        model.save(path)
        assert detect_algorithm(path) is algo
        policy = load_policy(path, ENV)
        assert policy.algorithm == algo.__name__
        s = np.random.default_rng(1).normal(size=(8, 2))
        np.testing.assert_allclose(policy(s), SB3StatePolicy(model)(s), atol=1e-6)
    with pytest.raises(ValueError, match="does not match SafeAerialNav-v0"):
        load_policy(tmp_path / "SAC.zip", "SafeAerialNav-v0")
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not an SB3 model zip"):
        load_policy(tmp_path / "junk.zip")
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "missing.zip")


def test_checkpoints_appear_at_the_requested_episode_counts(spec, tmp_path):
    config = PolicyConfig(**{**TINY.__dict__, "episodes": (2, 5)})
    agent, report = train_policy(NominalModel(speed_scale=3.0), tmp_path, config, seed=0, spec=spec)
    assert sorted(report.checkpoints) == [2, 5] and report.episodes >= 5 and not report.interrupted
    assert sorted(p.name for p in tmp_path.iterdir()) == [checkpoint_name(2), checkpoint_name(5)]
    # the last checkpoint is the final agent
    s = np.random.default_rng(0).normal(size=(5, 2))
    np.testing.assert_array_equal(load_policy(tmp_path / "policy_ep5.zip", ENV)(s), SB3StatePolicy(agent)(s))


@dataclass(frozen=True)
class InterruptingModel:
    """Raises KeyboardInterrupt (as Ctrl-C would) after ``calls`` predictions."""

    calls: int
    env_id: str = ENV
    dt: float = 0.1

    def predict(self, states, actions):
        InterruptingModel.count += 1
        if InterruptingModel.count > self.calls:
            raise KeyboardInterrupt
        return NominalModel(speed_scale=3.0).predict(states, actions)


def test_ctrl_c_keeps_saved_checkpoints(spec, tmp_path):
    InterruptingModel.count = 0
    config = PolicyConfig(**{**TINY.__dict__, "episodes": (1, 1000)})
    _, report = train_policy(InterruptingModel(150), tmp_path, config, seed=0, spec=spec)
    assert report.interrupted and list(report.checkpoints) == [1]
    assert [p.name for p in tmp_path.iterdir()] == ["policy_ep1.zip"]  # no half-written file
    load_policy(tmp_path / "policy_ep1.zip", ENV)


def test_same_seed_same_policy(spec, tmp_path):
    config = PolicyConfig(**{**TINY.__dict__, "episodes": (3,), "learning_starts": 20})
    a, _ = train_policy(NominalModel(speed_scale=3.0), tmp_path / "a", config, seed=4, spec=spec)
    b, _ = train_policy(NominalModel(speed_scale=3.0), tmp_path / "b", config, seed=4, spec=spec)
    assert a.num_timesteps == b.num_timesteps
    for (k, v), w in zip(a.policy.state_dict().items(), b.policy.state_dict().values(), strict=True):
        assert torch.equal(v, w), k


def test_evaluation_in_the_model_and_the_real_env(spec):
    go_right = lambda s: np.tile([1.0, 0.0], (len(s), 1))  # noqa: E731
    starts = np.array([[0.0, 0.0], [0.0, 3.5], [2.0, 1.5]])
    real = evaluate_real(go_right, ENV, starts)
    learnt = evaluate_model(go_right, NominalModel(), starts, spec)
    assert real.episodes == learnt.episodes == 3
    assert learnt.collision_rate == pytest.approx(1 / 3)  # (2, 1.5) runs into obstacle 2
    assert real.collision_rate >= 1 / 3


def test_state_policy_observes_states_through_the_env_geometry(spec):
    from safe_nav_envs import DUBINS_GEOMETRY

    model = SAC("MlpPolicy", LearnedModelEnv(NominalModel(), spec), seed=0, device="cpu")
    with pytest.raises(ValueError, match="observes 2 numbers"):
        SB3StatePolicy(model, geometry=DUBINS_GEOMETRY)  # a land controller is no Dubins controller
    policy = SB3StatePolicy(model, env_id=ENV)
    assert policy.geometry == spec.geometry and policy.state_dim == 2
    s = np.array([[0.1, 0.2], [1.0, -1.0]])
    np.testing.assert_array_equal(policy(s), model.predict(s.astype(np.float32), deterministic=True)[0])
