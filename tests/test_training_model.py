"""The learnt dynamics model: fit to a known system, bounded output, determinism, files and errors."""

import copy

import numpy as np
import pytest
import torch

from safe_nav_core.interfaces import DynamicsModel
from training.data import TransitionData
from training.model import DynamicsMLP, LearnedModel, ModelConfig, train_model

ENV = "SafeLandNav-v0"


def analytic_data(n: int, seed: int) -> TransitionData:
    """Δs = 0.1 v [cos ψ, sin ψ] (0.8 + 0.2 sin x) + small drift: smooth and known."""
    rng = np.random.default_rng(seed)
    s = rng.uniform([-1.5, -1.5], [7.5, 6.5], size=(n, 2))
    a = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-np.pi, np.pi, n)])
    speed = 0.1 * a[:, 0] * (0.8 + 0.2 * np.sin(s[:, 0]))
    d = speed[:, None] * np.column_stack([np.cos(a[:, 1]), np.sin(a[:, 1])])
    d += 0.004 * np.column_stack([np.sin(0.7 * s[:, 1]), np.cos(0.6 * s[:, 0])])
    return TransitionData(s, a, d, ENV, seed)


@pytest.fixture(scope="module")
def fitted():
    return train_model(analytic_data(500, 0), ModelConfig(hidden=(32, 32), epochs=25), seed=0)


def test_fits_a_known_system_to_low_error(fitted):
    model, report = fitted
    assert isinstance(model, DynamicsModel) and model.dt == pytest.approx(0.1)
    assert report.n_train == 400 and report.n_val == 100
    assert max(report.val_std) < 3e-3  # deltas are up to 0.1: a few percent
    fresh = analytic_data(500, 99)
    err = model.predict(fresh.states, fresh.actions) - fresh.deltas
    assert np.sqrt(np.mean(err**2)) < 4e-3
    assert report.val_residuals.shape == (100, 2)
    assert report.val_mse == pytest.approx(np.mean(np.sum(report.val_residuals**2, axis=1)))


def test_output_is_bounded_and_angles_wrap(fitted):
    model, _ = fitted
    c = model.net.out_scale.numpy()
    far = np.random.default_rng(0).uniform(-1e3, 1e3, size=(200, 2))
    out = model.predict(far, np.tile([1.0, 0.3], (200, 1)))
    assert np.all(np.abs(out) <= c + 1e-7)
    s = np.array([[1.0, 2.0]])
    np.testing.assert_allclose(model.predict(s, [[0.5, np.pi]]), model.predict(s, [[0.5, -np.pi]]), atol=1e-6)
    t = model.predict_torch(torch.tensor(s), torch.tensor([[0.5, 1.0]]))
    np.testing.assert_allclose(t.detach().numpy(), model.predict(s, [[0.5, 1.0]]), rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        model.predict(np.zeros((3, 3)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="actions"):
        model.predict(np.zeros((3, 2)), np.zeros((2, 2)))


def test_same_seed_same_weights_adam_and_lbfgs():
    data = analytic_data(200, 1)
    for cfg in (ModelConfig(hidden=(16,), epochs=4), ModelConfig(hidden=(16,), optimizer="adam", epochs=20)):
        a, _ = train_model(data, cfg, seed=5)
        b, _ = train_model(data, cfg, seed=5)
        c, _ = train_model(data, cfg, seed=6)
        for k, v in a.net.state_dict().items():
            assert torch.equal(v, b.net.state_dict()[k])
        assert not torch.equal(a.net.net[0].weight, c.net.net[0].weight)


def test_save_load_round_trip(fitted, tmp_path):
    model, _ = fitted
    path = model.save(tmp_path / "model.pt")
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]  # no temporary file left
    back = LearnedModel.load(path, env_id=ENV)
    s, a = np.random.default_rng(1).normal(size=(10, 2)), np.random.default_rng(2).uniform(0, 1, (10, 2))
    np.testing.assert_array_equal(back.predict(s, a), model.predict(s, a))
    assert back.env_id == ENV and back.state_dim == 2 and back.action_dim == 2
    assert back.info["train_report"]["n_val"] == 100


def test_bad_model_files_raise(fitted, tmp_path):
    model, _ = fitted
    path = model.save(tmp_path / "model.pt")
    with pytest.raises(ValueError, match="trained on 'SafeLandNav-v0', not 'SafeAerialNav-v0'"):
        LearnedModel.load(path, env_id="SafeAerialNav-v0")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match="not a readable"):
        LearnedModel.load(corrupt)
    payload = torch.load(path, weights_only=True)
    wrong_dims = tmp_path / "dims.pt"
    torch.save(payload | {"state_dim": 3}, wrong_dims)
    with pytest.raises(ValueError, match="state_dim 3"):
        LearnedModel.load(wrong_dims)
    torch.save(payload | {"action_dim": 3}, wrong_dims)
    with pytest.raises(ValueError, match="action_dim 3"):
        LearnedModel.load(wrong_dims)
    wrong_weights = tmp_path / "weights.pt"
    torch.save(payload | {"hidden": [8, 8]}, wrong_weights)
    with pytest.raises(ValueError, match="do not match"):
        LearnedModel.load(wrong_weights)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match="not a SafeNav"):
        LearnedModel.load(other)
    pickled = tmp_path / "pickled.pt"
    torch.save({"format": DynamicsMLP(2, 2)}, pickled)  # a whole module: refused by weights_only
    with pytest.raises(ValueError, match="not a readable"):
        LearnedModel.load(pickled)
    with pytest.raises(FileNotFoundError):
        LearnedModel.load(tmp_path / "missing.pt")


# ---------------------------------------------------------------- ensembles
ENSEMBLE = ModelConfig(hidden=(16,), epochs=6, ensemble=3)


@pytest.fixture(scope="module")
def ensemble():
    return train_model(analytic_data(300, 2), ENSEMBLE, seed=4)


def test_ensemble_predicts_the_mean_and_a_positive_sigma(ensemble):
    model, report = ensemble
    assert model.ensemble_size == 3 and report.ensemble == 3 and len(report.member_val_mse) == 3
    s = np.random.default_rng(3).uniform([-1.5, -1.5], [7.5, 6.5], size=(50, 2))
    a = np.column_stack([np.full(50, 0.7), np.linspace(-3, 3, 50)])
    members = model.predict_members(s, a)
    assert members.shape == (3, 50, 2)
    np.testing.assert_allclose(model.predict(s, a), members.mean(axis=0), rtol=1e-12)
    mean, sigma = model.predict_with_sigma(s, a)
    np.testing.assert_array_equal(mean, model.predict(s, a))
    # σ_i = sqrt(std_k² + floor_i²) > 0
    np.testing.assert_allclose(sigma, np.sqrt(members.std(axis=0) ** 2 + model.sigma_floor**2), rtol=1e-12)
    assert np.all(sigma >= model.sigma_floor) and np.all(model.sigma_floor > 0)
    assert report.val_sigma.shape == report.val_residuals.shape
    t = model.predict_torch(torch.tensor(s), torch.tensor(a))
    np.testing.assert_allclose(t.detach().numpy(), mean, rtol=1e-5, atol=1e-8)
    # the members disagree more far from the data than on it
    far = s + np.array([30.0, 30.0])
    assert np.median(model.sigma(far, a)) > 3 * np.median(sigma)


def test_the_mean_and_sigma_of_one_batch_take_one_members_pass(ensemble):
    """A rollout step asks for the mean (the step) and σ (a local bound) at the same batch: the second
    answer comes from the first pass, equal to a fresh one; other inputs or changed weights pass again."""
    model, _ = ensemble
    model = LearnedModel(copy.deepcopy(model.members), model.env_id, model.dt, sigma_floor=model.sigma_floor)
    rng = np.random.default_rng(5)
    s = rng.uniform([-1.5, -1.5], [7.5, 6.5], size=(40, 2))
    a = np.column_stack([np.full(40, 0.7), np.linspace(-3, 3, 40)])
    passes = []
    real_pass = model._members_pass
    model._members_pass = lambda s32, a32: passes.append(len(s32)) or real_pass(s32, a32)
    mean = model.predict(s, a)
    sigma = model.sigma(s, a)
    assert passes == [40]
    fresh = real_pass(s.astype(np.float32), a.astype(np.float32))
    np.testing.assert_array_equal(mean, fresh.mean(axis=0))
    np.testing.assert_array_equal(sigma, np.sqrt(fresh.std(axis=0) ** 2 + model.sigma_floor**2))
    model.predict(s[:39], a[:39])
    model.predict(s, a + 1e-3)
    assert passes == [40, 39, 40]
    before = model.predict(s, a)
    with torch.no_grad():
        model.members[0].net[0].bias.add_(1.0)  # an in-place weight change, as an optimiser step makes
    after = model.predict(s, a)
    assert passes == [40, 39, 40, 40, 40] and not np.array_equal(before, after)
    bias = model.members[1].net[0].bias
    bias.data = bias.data + 1.0  # a replaced tensor keeps torch's version counter
    assert not np.array_equal(model.predict(s, a), after) and passes == [40, 39, 40, 40, 40, 40]


def test_ensemble_is_deterministic_and_round_trips(ensemble, tmp_path):
    model, _ = ensemble
    again, _ = train_model(analytic_data(300, 2), ENSEMBLE, seed=4)
    for m1, m2 in zip(model.members, again.members, strict=True):
        for k, v in m1.state_dict().items():
            assert torch.equal(v, m2.state_dict()[k])
    assert model.weights_hash() == again.weights_hash()
    other, _ = train_model(analytic_data(300, 2), ENSEMBLE, seed=5)
    assert other.weights_hash() != model.weights_hash()
    assert not torch.equal(model.members[0].net[0].weight, model.members[1].net[0].weight)
    path = model.save(tmp_path / "model.pt")
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]
    back = LearnedModel.load(path, env_id=ENV)  # torch.load(weights_only=True) inside
    assert back.ensemble_size == 3 and back.weights_hash() == model.weights_hash()
    s, a = np.random.default_rng(1).normal(size=(10, 2)), np.random.default_rng(2).uniform(0, 1, (10, 2))
    np.testing.assert_array_equal(back.predict(s, a), model.predict(s, a))
    np.testing.assert_array_equal(back.sigma(s, a), model.sigma(s, a))
    payload = torch.load(path, weights_only=True)
    bad = tmp_path / "bad.pt"
    torch.save(payload | {"ensemble": 4}, bad)
    with pytest.raises(ValueError, match="4 members|3 members"):
        LearnedModel.load(bad)


def test_single_model_is_unchanged_and_old_files_load(fitted, tmp_path):
    model, report = fitted
    assert model.ensemble_size == 1 and model.net is model.members[0] and report.member_val_mse == ()
    s = np.random.default_rng(0).uniform(0, 5, (20, 2))
    a = np.random.default_rng(1).uniform(0, 1, (20, 2))
    np.testing.assert_allclose(model.sigma(s, a), np.broadcast_to(model.sigma_floor, (20, 2)))
    payload = torch.load(model.save(tmp_path / "model.pt"), weights_only=True)
    v1 = {k: v for k, v in payload.items() if k not in ("state_dicts", "ensemble", "sigma_floor")}
    torch.save(v1 | {"version": 1, "state_dict": payload["state_dicts"][0]}, tmp_path / "v1.pt")
    old = LearnedModel.load(tmp_path / "v1.pt")
    np.testing.assert_array_equal(old.predict(s, a), model.predict(s, a))
    assert old.ensemble_size == 1 and np.all(old.sigma(s, a) > 0)


def test_version_2_files_are_models_of_the_default_configuration(fitted, tmp_path):
    model, _ = fitted
    assert model.periodic_state_dims == () and model.env_config is None
    payload = torch.load(model.save(tmp_path / "model.pt"), weights_only=True)
    assert payload["version"] == 3 and payload["periodic_state_dims"] == []
    new_keys = ("periodic_state_dims", "env_config", "env_config_hash")
    v2 = {k: v for k, v in payload.items() if k not in new_keys}
    torch.save(v2 | {"version": 2}, tmp_path / "v2.pt")
    old = LearnedModel.load(tmp_path / "v2.pt", env_config={})  # the defaults: accepted
    assert old.weights_hash() == model.weights_hash() and old.env_config_hash == model.env_config_hash
    with pytest.raises(ValueError, match="another env configuration"):
        LearnedModel.load(tmp_path / "v2.pt", env_config={"robot_radius": 0.15})
    with pytest.raises(ValueError, match="periodic state dims"):  # a land model is no Dubins model
        torch.save(payload | {"env_id": "SafeDubinsNav-v0", "state_dim": 3}, tmp_path / "d.pt")
        LearnedModel.load(tmp_path / "d.pt")
