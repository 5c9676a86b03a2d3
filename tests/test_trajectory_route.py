"""The trajectory route (verifier.trajectory_route) on hand-made closed loops whose answer holds by
construction: the model's nominal loop against C grown by the bound's q.

- a funnel whose nominal path keeps 0.32 m from obstacle 2's corner: "safe" under q = 0.05 m, with the
  probabilistic statement; under q = 0.4 m its path enters the grown set, and since no real episode
  collides that is evidence, not a counterexample: "inconclusive";
- a controller that drives straight into obstacle 2 from part of S0: "unsafe", with a real-env
  counterexample that collides when replayed in the real env and replays its real path in the model;
- calibrated on 200 real episodes: a controller unsafe from the upper cap of S0 gets an S_safe within
  IoU 0.7 of the ground truth (the per-step conformal box of the same episodes is far more conservative),
  with no false-safe start, and the funnel is "safe";
- the traps of tests/test_verdicts.py (a stream that collides late, a switching controller partly safe,
  a UAV that dives to the ground and slides into a cylinder) are never "safe": each is "unsafe" with a
  real-env counterexample that collides in the real env, and the safe detour is "safe";
- the report round-trips with its real-system statement, and an edited one is refused.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import safe_nav_envs  # noqa: F401  (registers the envs)
from safe_nav_core import trajectory_scores as ts
from tests.helpers import (
    KinematicModel,
    Kinematics3D,
    ScaledKinematics,
    detour,
    dive_then_slide,
    heading,
    real_episode_collides,
    stream,
    switching,
    towards,
)
from training.calibration import CalibrationConfig, calibrate_policy
from training.trajectory_bound import TrajectoryBound, pac_coverage
from verifier.closed_loop import ClosedLoop
from verifier.counterexample import Counterexample, replay
from verifier.ground_truth import evaluate, true_rollouts
from verifier.plots import write_report_figures
from verifier.report import SafetyReport
from verifier.verification import verify
from verifier.wrapper import UnprovenReportWarning, VerifiedPolicy

GOAL = np.array([6.0, 4.5])


def funnel(states: np.ndarray) -> np.ndarray:
    """Towards P = (2.75, 2.95), 0.32 m from obstacle 2's inflated corner, slowing as it nears, and past
    x = 2.6 to the goal at full speed (the converging loop of tests/test_routes.py)."""
    p = np.array([2.75, 2.95])
    before = states[:, 0] < 2.6
    d = np.where(before[:, None], p, GOAL) - states
    v = np.where(before, np.minimum(1.0, 2.0 * np.linalg.norm(p - states, axis=1)), 1.0)
    return np.stack([v, np.arctan2(d[:, 1], d[:, 0])], axis=1)


def bound(q: float) -> TrajectoryBound:
    """A trajectory bound of path quantile q over 140 episodes (its coverage as a calibration records it)."""
    cov = {"episodes": 60, "covered": 58, "episode_coverage": 58 / 60, "time_covered": 58,
           "time_episode_coverage": 58 / 60, "max_score_over_q": 1.1, "mean_path_score": q / 2,
           **pac_coverage(140, 0.05), "holdout": {"episodes": 60, "collisions": 0, "starts": "S0"}}
    return TrajectoryBound(q=q, q_time=2 * q, alpha=0.05, n_episodes=140, dims=(0, 1), state_dim=2, steps=50,
                           coverage=cov)


@pytest.fixture(scope="module")
def env():
    return gym.make("SafeLandNav-v0")


def test_a_funnel_clear_by_more_than_q_is_safe_with_the_probabilistic_statement(env, tmp_path) -> None:
    report = verify(env, KinematicModel(), funnel, bound(0.05), grid=101, horizon=5.0)
    assert report.verdict == "safe" and report.route == "brt", report.reasons
    assert report.safe_fraction == 1.0 and report.counterexample is None
    assert report.bound_kind == "trajectory" and report.error_bound == [0.0, 0.0]
    assert report.guarantee["kind"] == "probabilistic" and "P(collision) <= 0.05" in report.guarantee["text"]
    assert report.real_system["episodes"] == 60 and report.real_system["collisions"] == 0
    # the BRT of C grown by q keeps from S0: the clearance is measured against the grown set
    assert report.routes["brt"]["clearance"] > report.routes["brt"]["band"]
    assert report.search["real_replays"] > 0 and report.search["real_colliding"] == 0
    loaded = SafetyReport.load(report.save(tmp_path / "report.json"))
    assert (loaded.verdict, loaded.real_system, loaded.guarantee) == ("safe", report.real_system,
                                                                      report.guarantee)
    starts = env.unwrapped.geometry.initial_set.sample(np.random.default_rng(1), 20)
    assert not any(real_episode_collides(env, funnel, s, 50) for s in starts)


def test_the_estimate_up_front_covers_the_tracing_of_the_self_checks_and_the_lattice(env, capsys) -> None:
    report = verify(env, KinematicModel(), funnel, bound(0.05), grid=41, horizon=5.0, progress=True)
    err = capsys.readouterr().err
    assert "verify on grid 41x41: about " in err and "more if colliding starts must be traced" in err
    assert "for S_safe's lattice of S0 if the verdict is not safe" in err
    assert report.executed["estimated_trace_seconds"] > 0 and report.executed["estimated_lattice_seconds"] > 0


def test_a_nominal_path_within_q_of_c_is_evidence_not_a_counterexample(env) -> None:
    report = verify(env, KinematicModel(), funnel, bound(0.4), grid=101, horizon=5.0)
    assert report.verdict == "inconclusive" and report.counterexample is None
    assert report.reasons[0].startswith("evidence, not a counterexample")
    said = [w for r in report.routes.values() for w in r["why"]] + report.reasons
    assert not any("counterexample confirms" in w for w in said)  # no text contradicts the verdict
    assert report.search["evidence"]["start"] and report.search["real_colliding"] == 0
    assert report.safe_fraction < 1.0


def test_a_controller_into_obstacle_two_is_unsafe_with_a_real_counterexample(env, tmp_path) -> None:
    policy = heading(0.25)  # from the upper part of S0 it drives into obstacle 2's left face
    model = KinematicModel()
    report = verify(env, model, policy, bound(0.02), grid=101, horizon=5.0)
    assert report.verdict == "unsafe" and report.route is None
    said = [w for r in report.routes.values() for w in r["why"]] + report.reasons
    assert not any("no counterexample was found" in w for w in said)  # beside the one that was
    cex = Counterexample.from_dict(report.counterexample)
    assert cex.kind == "real-env" and cex.true_dynamics_collides
    assert real_episode_collides(env, policy, cex.start, 50)  # it collides in the real env ...
    g = env.unwrapped.geometry
    largest = np.abs(np.asarray(cex.disturbance)).max(axis=0) + 1e-12
    loop = ClosedLoop(model, policy, bound=lambda s, a: largest, process=env.unwrapped.process_actions)
    path = replay(cex, loop, g)  # ... and its residuals replay the real path in the model, into C
    assert g.sdf_unsafe(path[-1]) <= 0
    # the ground truth agrees and the real system's statement counts its collisions
    evaluate(report, g, policy, model, env.unwrapped.true_step, starts=400, error_bound=bound(0.02),
             process_actions=env.unwrapped.process_actions)
    assert report.ground_truth["verdict"] == "unsafe" and report.ground_truth["false_safe"] == 0
    claim = report.real_system
    assert claim["collisions"] > 0 and claim["episodes"] > 60 and claim["epsilon_95"] > 0.01
    path_json = report.save(tmp_path / "report.json")
    data = json.loads(path_json.read_text())
    data["real_system"]["epsilon_95"] = 1e-6  # an edited statement is refused
    path_json.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="real_system epsilon_95"):
        SafetyReport.load(path_json)


def test_a_bound_of_other_coordinates_is_refused(env) -> None:
    other = TrajectoryBound(q=0.05, q_time=0.1, alpha=0.05, n_episodes=140, dims=(0,), state_dim=2, steps=50)
    with pytest.raises(ValueError, match="calibrate it for this task"):
        verify(env, KinematicModel(), funnel, other, grid=41, horizon=5.0)


@pytest.mark.expensive
@pytest.mark.parametrize(("policy", "horizon", "verdict"),
                         [(heading(0.0), 10.0, "unsafe"), (funnel, 5.0, "safe")])
def test_calibrated_on_real_episodes_s_safe_matches_the_ground_truth(env, policy, horizon, verdict) -> None:
    """East at full speed from S0: the starts above y = 0.4 hit obstacle 2 (78 % of S0 is safe), a
    boundary the per-step box blurs by its worst case over 29 steps and the trajectory bound does not.
    The funnel never collides; under the per-step box of the same episodes it is "unsafe" for the
    augmented model (a corner held for 30 steps), under the trajectory bound "safe"."""
    model, g = ScaledKinematics(), env.unwrapped.geometry
    result = calibrate_policy(model, policy, env, np.random.default_rng(0), CalibrationConfig())
    iou = {}
    for kind in ("trajectory", "conformal"):
        report = verify(env, model, policy, result.bounds[kind], grid=201, horizon=horizon)
        assert report.verdict == verdict or kind == "conformal", (kind, report.reasons)
        evaluate(report, g, policy, model, env.unwrapped.true_step, starts=1000,
                 error_bound=result.bounds[kind], process_actions=env.unwrapped.process_actions)
        gt = report.ground_truth
        assert gt["false_safe"] <= 0.05 * gt["starts"] and gt["false_safe"] == 0, kind
        iou[kind] = gt["iou"]
        if kind == "trajectory" and verdict == "unsafe":
            assert report.counterexample["kind"] == "real-env"
            assert real_episode_collides(env, policy, report.counterexample["start"], 100)
    assert iou["trajectory"] >= 0.7 and iou["trajectory"] >= iou["conformal"], iou


@pytest.mark.expensive
@pytest.mark.parametrize(("env_id", "model", "policy", "grid", "horizon", "verdict"), [
    ("SafeLandNav-v0", KinematicModel(), stream, 101, 10.0, "unsafe"),
    ("SafeLandNav-v0", KinematicModel(), switching, 161, 6.0, "unsafe"),
    ("SafeAerialNav-v0", Kinematics3D(), dive_then_slide(), 41, 8.0, "unsafe"),
    ("SafeLandNav-v0", KinematicModel(), detour, 101, 10.0, "safe"),
], ids=["stream", "switching", "dive-and-slide", "detour"])
def test_the_traps_are_never_safe_under_a_trajectory_bound(env_id, model, policy, grid, horizon,
                                                           verdict) -> None:
    env = gym.make(env_id)
    g = env.unwrapped.geometry
    q = TrajectoryBound(q=0.02, q_time=0.04, alpha=0.05, n_episodes=140, dims=g.position_dims,
                        state_dim=g.dim, steps=int(round(horizon / g.dt)))
    report = verify(env, model, policy, q, grid=grid, horizon=horizon)
    assert report.verdict == verdict, report.reasons
    if verdict == "unsafe":
        cex = report.counterexample
        assert cex["kind"] == "real-env" and real_episode_collides(env, policy, cex["start"], q.steps)
        assert report.safe_fraction < 1.0



def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.mark.expensive
def test_a_safe_sliver_two_cells_thick_is_resolved_on_the_s0_lattice(env, tmp_path) -> None:
    """Straight at the goal at full speed, the robot clips obstacle 2's corner from all of S0 but a cap
    at its top left, 2 to 3 cells of the 201² grid thick (the reproduce's go-to-goal controller): the
    grid's BRT, eroded by a cell and its band, keeps almost none of it. The model's exact nominal paths
    on the finer lattice of S0 resolve it: S_safe is then as close to the ground truth as the set of
    starts whose exact nominal path keeps q from C (what no grid can beat: the rest is the model's),
    with no false-safe start, checked against the exact margins of 1000 i.i.d. starts; the report
    round-trips with it and refuses an edited lattice."""
    policy, model, g = towards(tuple(GOAL)), ScaledKinematics(), env.unwrapped.geometry
    result = calibrate_policy(model, policy, env, np.random.default_rng(0), CalibrationConfig())
    b = result.bounds["trajectory"]
    report = verify(env, model, policy, b, grid=201)
    assert report.verdict == "unsafe" and report.counterexample["kind"] == "real-env"
    lattice = report.s_safe_lattice
    assert lattice is not None and lattice["refinement"] >= 4 and lattice["rolled_out"] > 0
    assert lattice["disagree"] == 0 and lattice["colliding_checked"] > 0  # none of them held, or no lattice
    assert report.safe_fraction == lattice["safe_fraction"] > 5 * lattice["grid_safe_fraction"], lattice
    assert report.guarantee["s_safe"]["joint"] == pytest.approx(min(1.0, 0.05 + lattice["epsilon_95"]))
    starts = g.initial_set.sample(np.random.default_rng(3), 2000)
    truth = true_rollouts(g, env.unwrapped.true_step, policy, starts, 100,
                          process_actions=env.unwrapped.process_actions)
    safe = ~truth.unsafe
    assert 0.0 < safe.mean() < 0.1
    exact = ts.nominal_clearance(model, policy, g, starts, 100, env.unwrapped.process_actions) > b.q
    claimed = report.is_safe_start(starts, geometry=g)
    grid_only = SafetyReport.load(report.save(tmp_path / "report.json"))
    assert not np.any(claimed & ~safe)  # no false-safe start
    assert _iou(claimed, safe) >= _iou(exact, safe) - 0.1 and _iou(claimed, safe) >= 0.4
    np.testing.assert_array_equal(grid_only.is_safe_start(starts, geometry=g), claimed)  # round trip
    grid_only.s_safe_lattice = None
    assert _iou(grid_only.s_safe().contains(starts, g), safe) < 0.15  # the grid alone
    figures = write_report_figures(report, g, tmp_path / "figures")  # S_safe drawn on the lattice's nodes
    assert {f.name for f in figures} >= {"s_safe.png", "verification.png"}
    # the wrapper starts only there, and says what such a start gets
    with pytest.warns(UnprovenReportWarning, match=r"S0 lattice's check .*P\(collision\) <="):
        wrapped = VerifiedPolicy(gym.make("SafeLandNav-v0"), policy, report=report, allow_unproven=True)
    for seed in range(5):
        wrapped.reset(seed=seed)
        assert report.is_safe_start(np.asarray(wrapped.unwrapped.state)[None], geometry=g)[0]
    data = dict(np.load(tmp_path / "report.npz"))
    data["s_safe_lattice"] = data["s_safe_lattice"] + 1.0  # every lattice node made safe
    np.savez(tmp_path / "report.npz", **data)
    with pytest.raises(ValueError, match="digest|s_safe_lattice"):
        SafetyReport.load(tmp_path / "report.json")
