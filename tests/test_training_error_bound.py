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
