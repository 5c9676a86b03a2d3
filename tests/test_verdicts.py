"""The three-valued verdict on hand-made closed loops whose answer is known by construction (no training).

Every counterexample is replayed in the augmented model and, from its start, in the real env.
"""

from __future__ import annotations

import importlib
import json

import gymnasium as gym
import numpy as np
import pytest

import safe_nav_envs  # noqa: F401  (registers the envs)
from tests.helpers import (
    KinematicModel,
    Kinematics3D,
    assert_counterexample_replays,
    detour,
    dive_then_slide,
    policy_of,
    real_episode_collides,
    segment_fraction,
    stream,
    switching,
)
from verifier.closed_loop import ClosedLoop
from verifier.counterexample import Counterexample, replay
from verifier.levelset.solver import GridTooLargeError
from verifier.report import SafetyReport
from verifier.verification import verify
from verifier.wrapper import VerifiedPolicy

verify_module = importlib.import_module("verifier.verification")  # the module, not the function it exports
BOUND = (0.006, 0.005)  # the order of the 3-sigma bound of the `safe-nav run` model


def land_env() -> gym.Env:
    return gym.make("SafeLandNav-v0")


@pytest.fixture(scope="module")
def stream_report() -> SafetyReport:
    return verify(land_env(), KinematicModel(), stream, BOUND)


@pytest.mark.expensive
def test_a_thin_stream_that_collides_late_is_unsafe(stream_report: SafetyReport) -> None:
    # the FRT collapses onto the corridor, thinner than a cell, and misses C numerically...
    assert stream_report.margin > 0 and stream_report.hit_obstacles == []
    # ... but that proves nothing: rollouts leave it, and a counterexample exists
    assert stream_report.verdict == "unsafe" and not stream_report.safe
    frt_check = next(c for c in stream_report.self_checks if c["name"] == "frt_contains_rollouts")
    assert not frt_check["passed"] and frt_check["failures"][0]["state"][0] == pytest.approx(3.6, abs=0.2)
    assert any(r.startswith("FRT thinner than the grid near") for r in stream_report.reasons)
    assert stream_report.safe_fraction == 0.0
    assert stream_report.frt_true["verdict"] == "unsafe"
    assert_counterexample_replays(stream_report, land_env(), KinematicModel(), stream, 100)
    assert stream_report.counterexample["true_dynamics_collides"] is True


@pytest.mark.expensive
def test_the_stream_refuses_every_start(stream_report: SafetyReport) -> None:
    env = VerifiedPolicy(land_env(), stream, report=stream_report, allow_unproven=True)
    with pytest.raises(Exception, match="S_safe is empty"):
        env.reset(seed=0)


@pytest.mark.expensive
def test_a_switching_controller_that_is_partly_safe() -> None:
    env = land_env()
    report = verify(env, KinematicModel(), switching, (0.001, 0.001), grid=161, horizon=6.0)
    assert report.verdict == "unsafe" and report.counterexample["obstacle"] == 2
    assert_counterexample_replays(report, env, KinematicModel(), switching, 60)
    true_safe = segment_fraction(0.7, 0.6 / np.sqrt(2))  # the cap of S0 below y - x = -0.6
    assert 0.0 < report.safe_fraction < true_safe
    assert all(c["passed"] for c in report.self_checks if c["name"] == "brt_contains_colliding_starts")
    # no start in S_safe collides in the real env (pymunk, friction patch and drift)
    wrapped = VerifiedPolicy(land_env(), switching, report=report, allow_unproven=True)
    starts = [wrapped.reset(seed=i)[0].astype(np.float64) for i in range(40)]
    assert all(s[1] - s[0] < -0.6 for s in starts)
    assert not any(real_episode_collides(env, switching, s, 60) for s in starts)


@pytest.mark.expensive
def test_a_safe_detour_is_safe() -> None:
    env = land_env()
    report = verify(env, KinematicModel(), detour, BOUND)
    assert report.verdict == "safe", report.reasons
    assert report.safe and report.reasons == [] and report.counterexample is None
    assert report.clearance > report.resolution_band > 0
    assert report.safe_fraction == 1.0 and all(c["passed"] for c in report.self_checks)
    starts = env.unwrapped.geometry.initial_set.sample(np.random.default_rng(1), 20)
    assert not any(real_episode_collides(env, detour, s, 100) for s in starts)


# A parallel flow that passes obstacle 2's inflated corner with about 0.19 m to spare.
grazing = policy_of(lambda x, y: np.full_like(x, -0.16))


def test_a_grid_too_coarse_to_resolve_the_margin_is_inconclusive() -> None:
    report = verify(land_env(), KinematicModel(), grazing, (0.0, 0.0), grid=41)
    assert report.verdict == "inconclusive" and not report.safe
    assert report.counterexample is None
    assert any("resolution band" in r and "refine the grid" in r for r in report.reasons)
    assert 0 < report.clearance <= report.resolution_band


@pytest.mark.expensive
def test_grid_auto_refines_until_conclusive(monkeypatch) -> None:
    monkeypatch.setitem(verify_module.AUTO_RESOLUTIONS, 2, (41, 201))
    report = verify(land_env(), KinematicModel(), grazing, (0.0, 0.0), grid="auto")
    assert [s["grid"] for s in report.refinement] == [41, 201]
    assert [s["verdict"] for s in report.refinement] == ["inconclusive", "safe"]
    assert report.verdict == "safe" and report.grid_shape == [201, 201]
    for step in report.refinement:  # what each step gave: both routes, and which came closer
        assert set(step["routes"]) == {"frt", "brt"} and step["closer_route"] in ("frt", "brt")
        assert all({"clearance", "band", "proves"} <= set(r) for r in step["routes"].values())
    first = report.refinement[0]["routes"][report.refinement[0]["closer_route"]]
    assert first["clearance"] <= first["band"] and not first["proves"]
    assert report.refinement[1]["route"] == report.route
    assert any("grid='auto' refined" in n for n in report.notes)


def test_grid_auto_stops_where_the_estimate_exceeds_the_caps(monkeypatch) -> None:
    monkeypatch.setitem(verify_module.AUTO_RESOLUTIONS, 2, (41, 5000))
    report = verify(land_env(), KinematicModel(), grazing, (0.0, 0.0), grid="auto")
    assert report.grid_shape == [41, 41] and report.verdict == "inconclusive"
    assert report.refinement[1]["grid"] == 5000 and "would take about" in report.refinement[1]["skipped"]
    assert any("grid refinement stopped before 5000" in n for n in report.notes)


def test_the_executed_actions_are_verified() -> None:
    # the env clips v into [0, 1]: a policy commanding 5 m/s is the 1 m/s policy, as executed
    fast = policy_of(lambda x, y: np.zeros_like(x))
    fast_cmd = lambda s: fast(s) * np.array([5.0, 1.0])  # noqa: E731
    a = verify(land_env(), KinematicModel(), fast, (0.0, 0.0), grid=61, horizon=3.0, with_true_dynamics=False)
    b = verify(land_env(), KinematicModel(), fast_cmd, (0.0, 0.0), grid=61, horizon=3.0,
               with_true_dynamics=False)
    assert a.margin == b.margin
    np.testing.assert_array_equal(a.values["frt_learnt"], b.values["frt_learnt"])
    assert b.executed["actions"] == "env.process_actions"


def test_same_inputs_give_the_same_report() -> None:
    kw = dict(grid=61, horizon=4.0)
    a = verify(land_env(), KinematicModel(), switching, BOUND, **kw)
    b = verify(land_env(), KinematicModel(), switching, BOUND, **kw)
    assert (a.verdict, a.margin, a.safe_fraction, a.counterexample) == (
        b.verdict, b.margin, b.safe_fraction, b.counterexample)
    for name in a.values:
        np.testing.assert_array_equal(a.values[name], b.values[name])


def test_a_policy_returning_nan_names_the_state() -> None:
    def nan_far_east(states):
        out = switching(states)
        out[states[:, 0] > 6.0] = np.nan
        return out

    with pytest.raises(ValueError, match=r"policy returned .* non-finite rows .* at state \[6\."):
        verify(land_env(), KinematicModel(), nan_far_east, BOUND, grid=61, horizon=2.0)


def test_work_is_estimated_before_it_starts() -> None:
    with pytest.raises(GridTooLargeError, match="would take about"):
        verify(land_env(), KinematicModel(), switching, BOUND, grid=5000)
    with pytest.raises(GridTooLargeError, match="would need about"):
        verify(gym.make("SafeAerialNav-v0"), Kinematics3D(), lambda s: np.tile([1.0, 0.0, 0.0], (len(s), 1)),
               (0.001,) * 3, grid=1000)


@pytest.mark.expensive
def test_report_load_validates(tmp_path, stream_report: SafetyReport) -> None:
    path = stream_report.save(tmp_path / "report.json")
    assert SafetyReport.load(path).verdict == "unsafe"
    npz = path.with_suffix(".npz")
    blob = npz.read_bytes()
    npz.write_bytes(blob[: len(blob) // 2])  # truncated
    with pytest.raises(ValueError, match=str(npz)):
        SafetyReport.load(path)
    values = dict(stream_report.values)
    del values["brt_union"]
    np.savez(npz, **values)
    with pytest.raises(ValueError, match="'brt_union' is missing"):
        SafetyReport.load(path)
    stream_report.save(path)
    data = json.loads(path.read_text())
    data["verdict"] = "totally-safe"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="totally-safe.*not one of"):
        SafetyReport.load(path)
    data["verdict"] = "safe"
    data["safe_fraction"] = "1.0"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=f"{path}.*safe_fraction"):
        SafetyReport.load(path)


# ------------------------------------------------------------------------------------ aerial
@pytest.mark.expensive
def test_a_uav_that_dives_to_the_ground_and_slides_into_a_cylinder_is_unsafe() -> None:
    env = gym.make("SafeAerialNav-v0")
    policy = dive_then_slide()
    report = verify(env, Kinematics3D(), policy, (0.002,) * 3, grid=41, horizon=8.0)
    assert report.grid_lo[2] == 0.0  # no grid below the ground
    assert report.verdict == "unsafe" and report.counterexample["obstacle"] == 1
    # the counterexample slides along the ground: without the clamp it would pass under the cylinder
    cex = Counterexample.from_dict(report.counterexample)
    loop = ClosedLoop(Kinematics3D(), policy, bound=lambda s, a: np.full(3, 0.002),
                      process=env.unwrapped.process_actions, clamp=env.unwrapped.geometry.clamp_states)
    traj = replay(cex, loop, env.unwrapped.geometry)
    assert traj[-1, 2] < 0.05 and traj[:, 2].min() >= 0.0
    assert report.safe_fraction == 0.0
    assert report.counterexample["true_dynamics_collides"] is True
    assert real_episode_collides(env, policy, cex.start, 80)


def test_a_configured_layout_changes_the_verdict_as_expected() -> None:
    east = policy_of(lambda x, y: np.zeros_like(x))
    west = policy_of(lambda x, y: np.full_like(x, np.pi))
    kw = dict(grid=101, horizon=5.0)
    assert verify(land_env(), KinematicModel(), east, BOUND, **kw).verdict == "unsafe"  # obstacle 2 ahead
    assert verify(land_env(), KinematicModel(), west, BOUND, **kw).verdict == "safe"
    obstacles = [{"type": "box", "center": [1.5, 4.5], "half_extents": [0.75, 0.5]},
                 {"type": "box", "center": [4.0, 3.6], "half_extents": [1.0, 1.0]}]  # obstacle 2 moved up
    raised = gym.make("SafeLandNav-v0", obstacles=obstacles)
    report = verify(raised, KinematicModel(), east, BOUND, **kw)
    assert report.verdict == "safe" and report.safe_fraction == 1.0, report.reasons
    wall = gym.make("SafeLandNav-v0", obstacles=[*obstacles, {"type": "box", "center": [-1.2, 0.0],
                                                              "half_extents": [0.2, 1.0]}])
    report = verify(wall, KinematicModel(), west, BOUND, **kw)  # a wall moved into the westward path
    assert report.verdict == "unsafe" and report.counterexample["obstacle"] == 3
    assert report.safe_fraction == 0.0
