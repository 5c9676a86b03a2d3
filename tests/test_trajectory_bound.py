"""The trajectory bound (training.trajectory_bound, safe_nav_core.trajectory_scores) and the real-system
statement (verifier.real_system): scores with known answers, the quantile's PAC form and the
Clopper-Pearson bound against scipy, a calibration in the real env, and files that are refused."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy.stats import beta

import safe_nav_envs  # noqa: F401  (registers the envs)
from safe_nav_core import trajectory_scores as ts
from tests.helpers import ScaledKinematics, towards
from training import bound_checks
from training import error_bound as eb
from training import trajectory_bound as tb
from training.calibration import CalibrationConfig, calibrate_policy
from verifier.real_system import clopper_pearson_upper, part, statement


def test_segment_distance_is_to_the_polyline_not_to_its_vertices() -> None:
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    points = np.array([[1.0, 0.5], [3.0, -1.0], [2.5, 1.0], [1.0, 0.0]])
    np.testing.assert_allclose(ts.segment_distances(points, path), [0.5, np.sqrt(2.0), 0.5, 0.0])


def test_a_slower_robot_on_the_same_path_scores_zero_by_path_and_its_lag_by_time() -> None:
    """The real robot follows the model's path at 80 % of its speed: the path score is 0, the time-indexed
    score is the lag (the README Training case: the low-grip patch); a sideways offset is both."""
    t = np.arange(101)[:, None]
    nominal = np.concatenate([0.1 * t, np.zeros_like(t, dtype=float)], axis=1)
    slow = np.concatenate([0.08 * t[:51], np.zeros((51, 1))], axis=1)
    shifted = nominal[:51] + [0.0, 0.03]
    scores = ts.episode_scores([slow, shifted], np.stack([nominal, nominal]), dims=(0, 1))
    np.testing.assert_allclose(scores["path"], [0.0, 0.03], atol=1e-12)
    np.testing.assert_allclose(scores["time"], [50 * 0.02, 0.03], atol=1e-12)


def test_the_path_score_checks_each_real_step_along_its_segment() -> None:
    """A real step that cuts a corner of the model's path strays most between its two states."""
    nominal = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    real = np.array([[0.0, 0.0], [1.0, 1.0]])  # both states lie on the model's path; the midpoint does not
    score = ts.episode_scores([real], nominal[None], (0, 1))["path"][0]
    assert score == pytest.approx(0.5)  # (0.5, 0.5) is 0.5 from both legs of the path


def _wall_geometry():
    """l_C of a wall at y = 1 (C = {y >= 1}), for states (x, y)."""
    class Wall:
        def sdf_unsafe(self, states):
            return 1.0 - np.asarray(states)[:, 1]
    return Wall()


def test_the_clearance_score_counts_only_the_approach_to_c() -> None:
    """Three real episodes against a model path along y = 0.5 under a wall at y = 1: one strays 0.3 away
    from the wall (path score 0.3, clearance score <= 0: it never came closer), one 0.2 towards it
    (both scores 0.2), one touches the wall and slides along it, where the model's path goes on through
    it (a large path score; a negative clearance score: the model's path comes closer to C than the real
    one, so the route, which grows C around the model's path, already refuses that start)."""
    t = np.arange(51)[:, None] / 50.0
    nominal = np.concatenate([t, np.full_like(t, 0.5)], axis=1)
    away = nominal + [0.0, -0.3]
    toward = nominal + [0.0, 0.2]
    through = np.concatenate([t, 0.5 + t], axis=1)  # the model's path crosses the wall at x = 0.5 ...
    slide = np.concatenate([t, np.minimum(0.5 + t, 1.0) - 0.05 * (t > 0.5)], axis=1)  # ... the real slides
    scores = ts.episode_scores([away, toward, slide], np.stack([nominal, nominal, through]), (0, 1),
                               _wall_geometry().sdf_unsafe)
    np.testing.assert_allclose(scores["path"][:2], [0.3, 0.2], atol=1e-12)
    np.testing.assert_allclose(scores["clearance"][:2], [-0.3, 0.2], atol=1e-12)
    assert scores["path"][2] > 0.35  # the slide strays far from the model's path through the wall
    assert scores["clearance"][2] == pytest.approx(-0.5)  # the model's path reaches l_C = -0.5, the real 0


def test_a_colliding_real_episode_is_never_covered_when_the_model_keeps_clear() -> None:
    """Soundness of the route's use of q: if the model's path keeps l_C > q, every real episode scoring
    at most q keeps l_C > 0; a real episode that touches C while the model keeps clear scores at least
    the model's clearance."""
    t = np.arange(51)[:, None] / 50.0
    nominal = np.concatenate([t, np.full_like(t, 0.5)], axis=1)  # clearance 0.5
    touch = np.concatenate([t, 0.5 + 0.5 * np.sin(np.pi * t)], axis=1)  # reaches y = 1 at t = 0.5
    score = ts.episode_scores([touch], nominal[None], (0, 1), _wall_geometry().sdf_unsafe)["clearance"][0]
    assert score >= 0.5 - 1e-12


def test_pac_coverage_is_the_beta_law_of_the_conformal_quantile() -> None:
    for n, alpha in ((140, 0.05), (39, 0.1), (1000, 0.01)):
        k = eb.conformal_rank(n, alpha)
        pac = tb.pac_coverage(n, alpha)
        assert (pac["beta_a"], pac["beta_b"]) == (k, n + 1 - k)
        assert pac["pac_coverage_95"] == pytest.approx(beta.ppf(0.05, k, n + 1 - k), rel=1e-12)
        assert pac["expected_coverage"] == pytest.approx(k / (n + 1))


@pytest.mark.parametrize(("k", "n"), [(0, 60), (0, 2000), (3, 200), (7, 7), (1, 1)])
def test_clopper_pearson_matches_scipy(k: int, n: int) -> None:
    expected = 1.0 if k == n else beta.ppf(0.95, k + 1, n - k)
    assert clopper_pearson_upper(k, n) == pytest.approx(expected, rel=1e-12)
    if k == 0:  # the rule of three's exact form: 1 - 0.05^(1/n)
        assert clopper_pearson_upper(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)
    with pytest.raises(ValueError, match="collisions"):
        clopper_pearson_upper(n + 1, n)


def test_the_real_system_statement_pools_independent_parts() -> None:
    claim = statement([part("calibration hold-out", 60, 0), part("ground truth, i.i.d. starts", 1000, 2)])
    assert (claim["episodes"], claim["collisions"]) == (1060, 2)
    assert claim["epsilon_95"] == pytest.approx(beta.ppf(0.95, 3, 1058))
    assert "calibration hold-out (60) + ground truth, i.i.d. starts (1000)" == claim["source"]
    with pytest.raises(ValueError):  # a part without episodes says nothing
        part("nothing", 0, 0)


@pytest.fixture(scope="module")
def calibrated():
    """A land controller towards the goal's left (it passes obstacle 2's corner), the exact kinematic
    model of free space, 200 real episodes."""
    env = gym.make("SafeLandNav-v0")
    policy = towards((2.6, 3.3))
    result = calibrate_policy(ScaledKinematics(), policy, env, np.random.default_rng(0), CalibrationConfig())
    return env, policy, result


def test_calibration_gives_the_trajectory_bound_with_its_held_out_coverage(calibrated) -> None:
    env, policy, result = calibrated
    bound = result.bounds["trajectory"]
    assert isinstance(bound, tb.TrajectoryBound) and bound.dims == (0, 1) and bound.n_episodes == 140
    cov = bound.coverage
    assert cov["episodes"] == 60 and cov["holdout"] == {"episodes": 60, "collisions": 0, "starts": "S0"}
    # the per-step kinds record the same held-out episodes' collisions
    assert result.bounds["conformal"].coverage["holdout"] == cov["holdout"]
    # the model is exact outside the low-grip patch: real paths stay near the model's, timing drifts
    assert 0.0 <= bound.q < 0.1 and bound.q <= bound.q_time
    # recomputed from scratch: the quantile of the calibration episodes' clearance scores (floored at 0),
    # the path score's beside it; a real point within R_path of the model's path comes at most R_path
    # closer to C (l_C is 1-Lipschitz), so per episode R_clear <= R_path and q <= q_path
    geometry = env.unwrapped.geometry
    paths = result.calibration.paths()
    nominal = tb.nominal_paths(ScaledKinematics(), policy, geometry, result.calibration.starts, 100,
                               env.unwrapped.process_actions)
    scores = ts.episode_scores(paths, nominal, (0, 1), geometry.sdf_unsafe)
    assert np.all(scores["clearance"] <= scores["path"] + 1e-12)
    assert bound.score == "clearance" and cov["score"] == "clearance"
    assert bound.q == pytest.approx(max(0.0, eb.conformal_quantile(scores["clearance"], 0.05)))
    assert bound.q_path == pytest.approx(eb.conformal_quantile(scores["path"], 0.05))
    assert bound.q <= bound.q_path
    assert cov["pac_coverage_95"] == pytest.approx(beta.ppf(0.05, 134, 7))


def test_a_bound_file_holds_the_trajectory_bound_and_refuses_edits(calibrated, tmp_path) -> None:
    _, _, result = calibrated
    bound = result.bounds["trajectory"]
    path = eb.save(tmp_path / "error_bound_p.json", result.bounds, env_id="SafeLandNav-v0")
    assert tb.load(path) == bound
    with pytest.raises(ValueError, match="not a per-step box"):
        eb.load(path, "trajectory")
    payload = json.loads(path.read_text())
    edits = {
        "q": -1.0, "alpha": 7.5, "n_episodes": -3, "dims": [0, 5], "steps": 0,
        "coverage": {**bound.coverage, "episode_coverage": 1.0},  # contradicts covered / episodes
    }
    def edited(key: str, change) -> Path:
        """The file with one change: as saved (its digest then fails) and, as a file of before digests
        (version 2, none recorded), where the trajectory bound's own checks must catch it."""
        bad = json.loads(json.dumps(payload))
        change(bad["bounds"]["trajectory"])
        with_digest = tmp_path / f"edited_{key}.json"
        with_digest.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match="digest"):
            tb.load(with_digest)
        bad.pop(bound_checks.DIGEST_KEY)
        bad["version"] = 2
        old = tmp_path / f"edited_{key}_v2.json"
        old.write_text(json.dumps(bad))
        return old

    for key, value in edits.items():
        with pytest.raises(ValueError, match="trajectory"):
            tb.load(edited(key, lambda entry, k=key, v=value: entry.__setitem__(k, v)))
    with pytest.raises(ValueError, match="pac_coverage_95"):
        tb.load(edited("pac", lambda entry: entry["coverage"].__setitem__("pac_coverage_95", 0.999)))


def test_a_trajectory_bound_of_another_model_is_refused(calibrated, tmp_path) -> None:
    _, _, result = calibrated
    bound = result.bounds["trajectory"]
    assert bound.model_hash == "0" * 64

    class Other(ScaledKinematics):
        def weights_hash(self) -> str:
            return "1" * 64

    path = eb.save(tmp_path / "b.json", {"trajectory": bound}, env_id="SafeLandNav-v0")
    with pytest.raises(ValueError, match="calibrated for model"):
        tb.load(path, model=Other())
