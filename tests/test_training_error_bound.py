"""Error bounds: 3 sigma and split conformal against hand computations; conformal coverage; JSON files."""

import json
import math

import numpy as np
import pytest

from training import error_bound as eb

RESIDUALS = np.array(
    [
        [0.010, -0.002],
        [-0.004, 0.001],
        [0.002, 0.003],
        [-0.001, -0.006],
        [0.007, 0.000],
        [0.000, 0.004],
        [-0.003, -0.001],
    ]
)


def test_three_sigma_matches_hand_computation():
    b = eb.three_sigma(RESIDUALS)
    for i in range(2):
        r = RESIDUALS[:, i]
        mean = sum(r) / len(r)
        std = math.sqrt(sum((x - mean) ** 2 for x in r) / (len(r) - 1))
        assert b.d[i] == pytest.approx(3 * std, rel=1e-12)
        assert b.std[i] == pytest.approx(std, rel=1e-12)
    assert b.kind == "3sigma" and b.n == 7 and b.alpha is None
    assert b.max_abs == pytest.approx((0.010, 0.006))


def test_conformal_matches_hand_computation():
    # alpha = 0.5 over 2 dims -> 0.25 per dim; k = ceil(8 * 0.75) = 6: the 6th smallest |r_i|.
    b = eb.conformal(RESIDUALS, alpha=0.5)
    assert eb.conformal_rank(7, 0.25) == 6
    # |x| sorted: 0, .001, .002, .003, .004, .007, .010 -> .007; |y|: 0, .001, .001, .002, .003, .004, .006
    assert b.d == pytest.approx((0.007, 0.004))
    assert b.kind == "conformal" and b.alpha == 0.5 and b.n == 7


def test_conformal_rank_is_exact_at_integers_and_raises_when_too_few():
    assert eb.conformal_rank(19, 0.05) == 19  # (19 + 1) * 0.95 = 19 exactly
    assert eb.conformal_rank(99, 0.05) == 95
    with pytest.raises(ValueError, match="at least 19"):
        eb.conformal_rank(18, 0.05)
    with pytest.raises(ValueError, match="calibration residuals"):
        eb.conformal(np.zeros((30, 2)), alpha=0.05)  # needs 39 with Bonferroni over 2 dims
    with pytest.raises(ValueError):
        eb.three_sigma(np.array([[1.0, np.nan], [0.0, 0.0]]))


def test_conformal_covers_fresh_residuals_over_many_seeds():
    alpha, n, fresh, seeds = 0.1, 100, 200, 400
    covered = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        scale = np.array([1e-3, 3e-3])
        calib = rng.standard_t(3, size=(n, 2)) * scale
        b = eb.conformal(calib, alpha)
        test = rng.standard_t(3, size=(fresh, 2)) * scale
        covered.append(np.mean(np.all(np.abs(test) <= b.array, axis=1)))
    assert np.mean(covered) >= 1 - alpha - 0.005


def test_save_and_load_both_kinds(tmp_path):
    path = tmp_path / "error_bound.json"
    bounds = eb.compute_bounds(np.random.default_rng(0).normal(0, 1e-3, (200, 2)), alpha=0.05)
    eb.save(path, bounds, env_id="SafeLandNav-v0", state_names=("x", "y"))
    assert eb.load(path) == bounds["3sigma"]
    assert eb.load(path, "conformal", env_id="SafeLandNav-v0") == bounds["conformal"]
    assert json.loads(path.read_text())["default"] == "3sigma"
    with pytest.raises(ValueError, match="not 'SafeAerialNav-v0'"):
        eb.load(path, env_id="SafeAerialNav-v0")
    with pytest.raises(ValueError, match="kind"):
        eb.load(path, "2sigma")


def test_small_sets_skip_conformal_and_bad_files_raise(tmp_path):
    bounds = eb.compute_bounds(np.ones((10, 2)) * 1e-3)
    assert set(bounds) == {"3sigma"}
    path = tmp_path / "b.json"
    eb.save(path, bounds)
    with pytest.raises(ValueError, match="no 'conformal' bound"):
        eb.load(path, "conformal")
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        eb.load(path)
    path.write_text('{"format": "other"}')
    with pytest.raises(ValueError, match="not a SafeNav"):
        eb.load(path)
    with pytest.raises(FileNotFoundError):
        eb.load(tmp_path / "missing.json")


# ---------------------------------------------------------------- locally adaptive conformal
class ScaleModel:
    """A stand-in for the ensemble: σ(s, a) = 0.1 + |s_0| in every dimension, and an identity."""

    def __init__(self, tag: str = "m1") -> None:
        self.tag = tag

    def sigma(self, states, actions):
        s = np.asarray(states, dtype=float)
        return np.repeat(0.1 + np.abs(s[:, :1]), s.shape[1], axis=1)

    def weights_hash(self) -> str:
        return "hash-" + self.tag


def test_local_quantile_matches_hand_computation():
    sigma = np.array([[1.0, 2.0], [0.5, 0.5], [2.0, 1.0], [1.0, 1.0], [4.0, 1.0]])
    r = np.array([[0.3, -1.0], [0.2, 0.1], [-1.0, 0.1], [0.0, 0.9], [2.0, -0.2]])
    # scores max_i |r_i| / σ_i: 0.5, 0.4, 0.5, 0.9, 0.5; alpha = 0.4: k = ceil(6 · 0.6) = 4 -> sorted
    # 0.4, 0.5, 0.5, 0.5, 0.9 -> the 4th smallest is 0.5
    np.testing.assert_allclose(eb.normalised_scores(r, sigma), [0.5, 0.4, 0.5, 0.9, 0.5])
    b = eb.local(r, sigma, alpha=0.4, model_hash="h")
    assert b.kind == "local" and b.q == pytest.approx(0.5) and b.n == 5 and b.alpha == 0.4
    assert b.d == pytest.approx((0.5 * 4.0, 0.5 * 2.0))  # envelope max_j q σ_j
    assert eb.conformal_quantile([3.0, 1.0, 2.0], 0.25) == 3.0  # k = ceil(4 · 0.75) = 3
    # per episode: episode scores are the max over their steps: ids 7 -> 0.5, 3 -> 0.9, 5 -> 0.5
    e = eb.local(r, sigma, alpha=0.3, episodes=np.array([7, 7, 3, 3, 5]))
    per_episode = eb.episode_scores(eb.normalised_scores(r, sigma), [7, 7, 3, 3, 5])
    np.testing.assert_allclose(per_episode, [0.9, 0.5, 0.5])  # ids sorted: 3, 5, 7
    assert e.kind == "local_episode" and e.n_episodes == 3 and e.q == pytest.approx(0.9)  # k = ceil(2.8) = 3
    with pytest.raises(ValueError, match="needs at least 19 .*episodes"):
        eb.local(np.ones((40, 2)), np.ones((40, 2)), 0.05, episodes=np.arange(40) // 4)
    with pytest.raises(ValueError, match="sigma must be finite and > 0"):
        eb.local(r, np.zeros_like(r))


def _heteroscedastic(rng, shape):
    """x ~ U(-2, 2), residuals in two dims with std proportional to the known σ(x) = 0.1 + |x|."""
    x = rng.uniform(-2, 2, size=shape)
    scale = 0.1 + np.abs(x)
    return x, scale[..., None] * rng.standard_t(4, size=(*shape, 2))


def test_local_bound_covers_heteroscedastic_noise_within_finite_sample_limits():
    alpha, n, fresh, seeds = 0.1, 99, 200, 3000
    rng = np.random.default_rng(0)
    x, r = _heteroscedastic(rng, (seeds, n))
    scores = np.max(np.abs(r) / (0.1 + np.abs(x))[..., None], axis=2)  # (seeds, n)
    k = eb.conformal_rank(n, alpha)
    q = np.sort(scores, axis=1)[:, k - 1]
    assert q[0] == pytest.approx(eb.local(r[0], np.repeat((0.1 + np.abs(x[0]))[:, None], 2, 1), alpha).q)
    xt, rt = _heteroscedastic(rng, (seeds, fresh))
    d = q[:, None, None] * (0.1 + np.abs(xt))[..., None]
    covered = np.all(np.abs(rt) <= d, axis=2)  # (seeds, fresh)
    per_seed = covered.mean(axis=1)
    # E[coverage] = k / (n + 1) in [1 - alpha, 1 - alpha + 1/(n + 1)] for continuous scores
    se = per_seed.std() / np.sqrt(seeds)
    assert abs(per_seed.mean() - k / (n + 1)) < 4 * se
    assert 1 - alpha - 4 * se <= per_seed.mean() <= 1 - alpha + 1 / (n + 1) + 4 * se
    # locally adaptive: it also covers where the noise is large, unlike the constant conformal box
    hi = np.abs(xt) > 1.5
    assert covered[hi].mean() > 1 - alpha - 0.02
    kb = eb.conformal_rank(n, alpha / 2)  # the constant box, Bonferroni over the 2 dims
    box = np.sort(np.abs(r), axis=1)[:, kb - 1, :]  # (seeds, 2)
    box_cov = np.all(np.abs(rt) <= box[:, None, :], axis=2)
    assert box_cov.mean() >= 1 - alpha - 4 * se and box_cov[hi].mean() < 1 - alpha - 0.05


def test_local_episode_bound_covers_whole_fresh_episodes():
    alpha, episodes, steps, seeds = 0.1, 49, 12, 2000
    rng = np.random.default_rng(1)
    x, r = _heteroscedastic(rng, (seeds, episodes + 1, steps))  # the last episode is the fresh one
    scores = np.max(np.abs(r) / (0.1 + np.abs(x))[..., None], axis=3).max(axis=2)  # (seeds, episodes + 1)
    k = eb.conformal_rank(episodes, alpha)
    q = np.sort(scores[:, :-1], axis=1)[:, k - 1]
    covered = scores[:, -1] <= q
    se = np.sqrt(0.1 * 0.9 / seeds)
    assert covered.mean() >= 1 - alpha - 4 * se
    assert covered.mean() <= k / (episodes + 1) + 4 * se
    ids = np.repeat(np.arange(episodes), steps)
    flat_r = r[0, :-1].reshape(-1, 2)
    flat_s = np.repeat((0.1 + np.abs(x[0, :-1])).reshape(-1, 1), 2, axis=1)
    assert eb.local(flat_r, flat_s, alpha, episodes=ids).q == pytest.approx(q[0])


def test_at_broadcasts_constant_kinds_and_scales_local_ones():
    rng = np.random.default_rng(2)
    s = rng.uniform(-2, 2, (300, 2))
    a = np.zeros((300, 2))
    model = ScaleModel()
    r = model.sigma(s, a) * rng.normal(size=(300, 2))
    ids = np.arange(300) // 10
    bounds = eb.compute_bounds(r, 0.1, sigma=model.sigma(s, a), episodes=ids, model_hash=model.weights_hash())
    assert set(bounds) == set(eb.KINDS)
    for kind in eb.CONSTANT_KINDS:
        np.testing.assert_array_equal(bounds[kind].at(s[:4], a[:4]), np.tile(bounds[kind].array, (4, 1)))
    loc = bounds["local"]
    with pytest.raises(ValueError, match="no model"):
        loc.at(s, a)
    np.testing.assert_allclose(loc.with_model(model).at(s, a), loc.q * model.sigma(s, a))
    with pytest.raises(ValueError, match="not for this model"):
        loc.with_model(ScaleModel("other"))
    assert bounds["local_episode"].n_episodes == 30 and bounds["local_episode"].q >= loc.q
    cov = eb.coverage(loc.with_model(model).at(s, a), r, ids)
    assert cov["steps"] == 300 and cov["episodes"] == 30 and cov["step_coverage"] >= 0.9


def test_coverage_matches_hand_computation():
    d = np.array([[1.0, 1.0], [1.0, 2.0], [0.5, 0.5], [1.0, 1.0]])
    r = np.array([[0.5, -0.9], [1.5, 0.0], [0.1, 0.2], [0.0, 0.0]])
    c = eb.coverage(d, r, episodes=np.array([0, 0, 1, 1]))
    assert c == {
        "steps": 4,
        "step_coverage": 0.75,
        "max_ratio": 1.5,
        "mean_d": [0.875, 1.125],
        "episodes": 2,
        "episode_coverage": 0.5,
    }


def test_local_bound_file_names_its_model_and_refuses_another(tmp_path):
    from training.model import DynamicsMLP, LearnedModel

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    model = LearnedModel([DynamicsMLP(2, 2, (1,), (8,)) for _ in range(3)], "SafeLandNav-v0", 0.1)
    model.save(tmp_path / "model.pt")
    rng = np.random.default_rng(3)
    s, a = rng.uniform(0, 5, (200, 2)), rng.uniform(0, 1, (200, 2))
    sig = model.sigma(s, a)
    r = sig * rng.normal(size=sig.shape)
    h = model.weights_hash()
    bounds = eb.compute_bounds(r, 0.05, sigma=sig, model_hash=h)
    path = eb.save(tmp_path / "error_bound.json", bounds, "SafeLandNav-v0", ("x", "y"), "model.pt", h)
    b = eb.load(path, "local")  # loads model.pt beside the file
    np.testing.assert_allclose(b.at(s, a), bounds["local"].q * sig)
    assert b == bounds["local"] and b.model.weights_hash() == h
    assert eb.load(path, "local", model=model).model is model
    assert eb.load(path, "3sigma", model=model) == bounds["3sigma"]
    other = LearnedModel([DynamicsMLP(2, 2, (1,), (8,))], "SafeLandNav-v0", 0.1)
    for kind in ("local", "3sigma"):
        with pytest.raises(ValueError, match="not for this model"):
            eb.load(path, kind, model=other)
    other.save(tmp_path / "model.pt")  # the file beside it changed
    with pytest.raises(ValueError, match="recalibrate"):
        eb.load(path, "local")
    payload = json.loads(path.read_text())
    assert payload["model_file"] == "model.pt" and payload["bounds"]["local"]["q"] == bounds["local"].q


def test_path_for_prefers_the_policy_s_closed_loop_file(tmp_path):
    assert eb.path_for(tmp_path, "policy_ep600.zip") == tmp_path / "error_bound.json"
    (tmp_path / "error_bound_policy_ep600.json").write_text("{}")
    assert eb.path_for(tmp_path, tmp_path / "policy_ep600.zip") == tmp_path / "error_bound_policy_ep600.json"
    assert eb.path_for(tmp_path) == tmp_path / "error_bound.json"
