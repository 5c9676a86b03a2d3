"""verify(), SafetyReport and ground truth on hand-made closed loops with known answers (no training)."""

from __future__ import annotations

import numpy as np
import pytest

from safe_nav_envs.geometry import LAND_GEOMETRY
from safe_nav_envs.starts import sample_starts
from tests.helpers import GRID, HORIZON, KinematicModel, heading, segment_fraction, towards
from verifier.ground_truth import (
    adversarial_rollouts,
    compare_with_claim,
    evaluate,
    true_rollouts,
)
from verifier.problem import default_grid
from verifier.report import SafetyReport
from verifier.verification import verify

GEOM = LAND_GEOMETRY
# Driving along +x, a start is unsafe iff it meets obstacle 2 inflated by 0.1: y0 >= 0.4 (x range is met).


def kinematic_true_step(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    return states + KinematicModel().predict(states, actions)


@pytest.fixture(scope="module")
def east_report() -> SafetyReport:
    return verify(GEOM, KinematicModel(), heading(0.0), error_bound=(0.0, 0.0), grid=GRID,
                  horizon=HORIZON, true_step=kinematic_true_step)


def test_unsafe_verdict_hits_obstacle_two_only(east_report: SafetyReport) -> None:
    assert east_report.verdict == "unsafe"
    assert east_report.hit_obstacles == [2]
    assert east_report.frt_true["verdict"] == "unsafe"
    assert east_report.frt_true["hit_obstacles"] == [2]
    assert east_report.consistent, east_report.notes
    assert east_report.brt_unsafe_fraction["1"] == 0.0


def test_safe_set_matches_the_closed_form(east_report: SafetyReport) -> None:
    # S_safe is the BRT eroded by one cell: {y0 < 0.4} shrunk by about one cell h, never grown
    h = max(np.diff(default_grid(GEOM, GRID).axes[0][:2]))
    assert 1.0 - segment_fraction(0.7, 0.4 - 2 * h) <= east_report.safe_fraction
    assert east_report.safe_fraction <= 1.0 - segment_fraction(0.7, 0.4)
    assert east_report.safe_fraction == pytest.approx(east_report.safe_mask().sum() / (GEOM.sdf_initial(
        east_report.grid.points) <= 0).sum())
    # is_safe_start with its one-cell margin: exact far from the boundary, unsafe near it
    ys = np.array([-0.5, 0.0, 0.3, 0.4 - 3 * h, 0.4 + h, 0.6])
    states = np.stack([np.zeros_like(ys), ys], axis=-1)
    np.testing.assert_array_equal(east_report.is_safe_start(states, geometry=GEOM),
                                  [True, True, True, True, False, False])
    # outside S0 is never a safe start
    assert not east_report.is_safe_start(np.array([[0.0, -0.9]]), geometry=GEOM).any()


def test_disturbance_grows_the_unsafe_set() -> None:
    kwargs = dict(grid=GRID, horizon=HORIZON, with_true_dynamics=False)
    small = verify(GEOM, KinematicModel(), heading(0.0), (0.0, 0.0), **kwargs)
    big = verify(GEOM, KinematicModel(), heading(0.0), (0.002, 0.002), **kwargs)
    assert big.safe_fraction < small.safe_fraction
    assert big.margin <= small.margin


def test_safe_controller() -> None:
    report = verify(GEOM, KinematicModel(), heading(np.pi), (0.001, 0.001), grid=GRID, horizon=HORIZON,
                    true_step=kinematic_true_step)
    assert report.verdict == "safe" and report.hit_obstacles == []
    assert report.margin > 0
    assert report.safe_fraction == 1.0 and report.consistent


def test_report_round_trips(east_report: SafetyReport, tmp_path) -> None:
    path = east_report.save(tmp_path / "report.json")
    loaded = SafetyReport.load(path)
    assert loaded.to_dict() == east_report.to_dict()
    assert set(loaded.values) == set(east_report.values)
    for k, v in east_report.values.items():
        np.testing.assert_array_equal(loaded.values[k], v)
    states = sample_starts(GEOM, 200, np.random.default_rng(1), lattice=True)
    np.testing.assert_array_equal(loaded.is_safe_start(states, geometry=GEOM),
                                  east_report.is_safe_start(states, geometry=GEOM))


def test_load_rejects_bad_files(tmp_path) -> None:
    bad = tmp_path / "report.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read safety report"):
        SafetyReport.load(bad)
    bad.write_text('{"report_version": 99}')
    with pytest.raises(ValueError, match="version"):
        SafetyReport.load(bad)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="error bound has 3 values"):
        verify(GEOM, KinematicModel(), heading(0.0), (0.1, 0.1, 0.1), grid=GRID, horizon=HORIZON)
    with pytest.raises(ValueError, match="non-negative"):
        verify(GEOM, KinematicModel(), heading(0.0), (-0.1, 0.1), grid=GRID, horizon=HORIZON)

    def nan_policy(states):
        return np.full((len(states), 2), np.nan)

    with pytest.raises(ValueError, match="non-finite"):
        verify(GEOM, KinematicModel(), nan_policy, (0.0, 0.0), grid=GRID, horizon=HORIZON)


def test_ground_truth_and_adversarial(east_report: SafetyReport) -> None:
    rng = np.random.default_rng(0)
    starts = sample_starts(GEOM, 400, rng, lattice=True)
    assert starts.shape == (400, 2) and np.all(GEOM.sdf_initial(starts) <= 1e-12)
    truth = true_rollouts(GEOM, kinematic_true_step, heading(0.0), starts,
                          steps=int(HORIZON / GEOM.dt), model=KinematicModel())
    np.testing.assert_array_equal(truth.unsafe, starts[:, 1] >= 0.4)
    assert truth.max_residual.max() < 1e-12
    claimed = east_report.is_safe_start(starts, geometry=GEOM)
    cmp = compare_with_claim(claimed, truth.unsafe)
    assert cmp["false_safe"] == 0
    assert cmp["iou"] > 0.9
    adv = adversarial_rollouts(GEOM, KinematicModel(), heading(0.0), np.zeros(2), starts[claimed], rng,
                               steps=int(HORIZON / GEOM.dt))
    assert adv["defects"] == adv["touching"] == 0 and adv["starts"] == int(claimed.sum())
    # starts claimed unsafe are driven into C by the same rollouts
    bad = adversarial_rollouts(GEOM, KinematicModel(), heading(0.0), np.zeros(2), starts[truth.unsafe], rng,
                               steps=int(HORIZON / GEOM.dt))
    assert bad["touching"] == bad["defects"] == bad["starts"] > 0


def test_evaluate_fills_the_report(east_report: SafetyReport) -> None:
    evaluate(east_report, GEOM, heading(0.0), KinematicModel(), kinematic_true_step, starts=300)
    gt = east_report.ground_truth
    assert gt["verdict"] == "unsafe" and gt["verdict_agrees"]
    assert gt["false_safe"] == 0 and gt["bound_covers_residuals"]
    assert east_report.adversarial["defects"] == 0


def test_compare_counts() -> None:
    claimed = np.array([True, True, False, False, True])
    unsafe = np.array([False, True, False, True, False])
    c = compare_with_claim(claimed, unsafe)
    assert (c["true_safe_claimed_safe"], c["false_safe"], c["false_unsafe"],
            c["true_unsafe_claimed_unsafe"]) == (2, 1, 1, 1)
    assert c["false_safe_rate"] == pytest.approx(1 / 3)
    assert c["conservatism"] == pytest.approx(1 / 3)
    assert c["iou"] == pytest.approx(2 / 4)


def test_everything_unsafe_towards_obstacle() -> None:
    report = verify(GEOM, KinematicModel(), towards((4.0, 1.5)), (0.0, 0.0), grid=GRID, horizon=HORIZON,
                    with_true_dynamics=False)
    assert report.verdict == "unsafe" and report.hit_obstacles == [2]
    assert report.safe_fraction == 0.0


def test_a_float32_solve_that_overflows_is_redone_in_float64(monkeypatch) -> None:
    """A non-finite float32 solve (an overflow at the grid's edge under a large per-node bound) is not
    an answer: the verification is redone in float64 with the same generator state, and says so."""
    import gymnasium as gym

    import safe_nav_envs  # noqa: F401
    from training.analytic import GoToGoal, NominalModel
    from verifier import SolverSettings
    from verifier import verification as verify_module
    from verifier.levelset.solver import NonFiniteValueError

    env = gym.make("SafeLandNav-v0")
    model, policy = NominalModel.for_env(env), GoToGoal(env.unwrapped.geometry)
    real = verify_module._verify_once
    calls = []

    def overflowing(*args, **kw):
        calls.append(kw["solver"].dtype)
        if kw["solver"].dtype == "float32":
            raise NonFiniteValueError("non-finite values (NaN/Inf) appeared during the solve at step 3")
        return real(*args, **kw)

    monkeypatch.setattr(verify_module, "_verify_once", overflowing)
    report = verify_module.verify(env, model, policy, [0.01, 0.01], grid=41, rng=np.random.default_rng(5))
    assert calls == ["float32", "float64"]
    assert any("redone in float64" in note for note in report.notes)
    direct = verify_module.verify(env, model, policy, [0.01, 0.01], grid=41,
                                  solver=SolverSettings(dtype="float64"), rng=np.random.default_rng(5))
    assert report.verdict == direct.verdict and report.counterexample == direct.counterexample

    def always(*args, **kw):
        raise NonFiniteValueError("non-finite values (NaN/Inf) appeared during the solve at step 3")

    monkeypatch.setattr(verify_module, "_verify_once", always)
    with pytest.raises(NonFiniteValueError):  # float64 itself: nothing to fall back to
        verify_module.verify(env, model, policy, [0.01, 0.01], grid=41,
                             solver=SolverSettings(dtype="float64"))
    env.close()
