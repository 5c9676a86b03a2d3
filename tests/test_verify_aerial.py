"""verify() and the 3-D figures on a hand-made aerial closed loop (nominal kinematics, no training)."""

from __future__ import annotations

import numpy as np
import pytest

from safe_nav_envs.geometry import AERIAL_GEOMETRY
from tests.helpers import Kinematics3D
from verifier.plots import write_report_figures
from verifier.verification import verify

GEOM = AERIAL_GEOMETRY
GRID = 41
HORIZON = 6.0


def fly_towards(point):
    def policy(states: np.ndarray) -> np.ndarray:
        d = np.asarray(point) - states
        psi = np.arctan2(d[:, 1], d[:, 0])
        phi = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
        return np.stack([np.ones(len(states)), psi, phi], axis=-1)

    return policy


def fixed_heading(psi: float, phi: float):
    def policy(states: np.ndarray) -> np.ndarray:
        return np.tile([1.0, psi, phi], (len(states), 1))

    return policy


@pytest.mark.expensive
def test_flying_into_cylinder_one_is_unsafe(tmp_path) -> None:
    # a parallel flow whose line through S0's centre passes 0.6 m (the inflated radius) beside cylinder
    # 1's axis: about half of S0 hits it, the rest passes beside it
    report = verify(GEOM, Kinematics3D(), fixed_heading(np.arctan2(3.73, 2.54), 0.1), (0.0, 0.0, 0.0),
                    grid=GRID, horizon=HORIZON, with_true_dynamics=False)
    assert report.verdict == "unsafe" and report.hit_obstacles == [1]
    assert 0.0 < report.safe_fraction < 1.0 and report.brt_unsafe_fraction["2"] == 0.0
    assert report.consistent
    paths = write_report_figures(report, GEOM, tmp_path)
    assert {p.name for p in paths} == {"environment.png", "frt_3d.png", "brt_3d.png"}
    assert all(p.stat().st_size > 10_000 for p in paths)


@pytest.mark.expensive
def test_a_disagreement_between_frt_and_brt_is_reported() -> None:
    # every trajectory converges on a point inside cylinder 1: the BRT finds all of S0 unsafe, while the
    # FRT, a set thinner than a cell of this coarse grid before it arrives, vanishes numerically. The
    # verdict is "unsafe" all the same: a rollout proves it, and the FRT's self-check fails.
    report = verify(GEOM, Kinematics3D(), fly_towards((2.0, 4.0, 2.0)), (0.0, 0.0, 0.0), grid=GRID,
                    horizon=HORIZON, with_true_dynamics=False)
    assert report.safe_fraction == 0.0
    assert report.margin > 0  # the numerical FRT misses C ...
    assert report.verdict == "unsafe" and not report.safe  # ... but that proves nothing
    assert report.counterexample is not None and report.counterexample["obstacle"] == 1
    frt_check = next(c for c in report.self_checks if c["name"] == "frt_contains_rollouts")
    assert not frt_check["passed"]
    assert any(r.startswith("FRT thinner than the grid") for r in report.reasons)
    assert not report.consistent
    assert any("FRT and BRT disagree" in note for note in report.notes)


@pytest.mark.expensive
def test_converging_on_a_point_far_from_obstacles_is_safe_by_the_brt_route_on_a_coarse_grid() -> None:
    # a sink at (-1.4, -1.4, 0): truly safe. The FRT collapses below a cell there and loses the rollouts,
    # so it proves nothing; the BRT, grown backwards from the cylinders, stays wide and keeps away from S0
    report = verify(GEOM, Kinematics3D(), fly_towards((-1.4, -1.4, 0.0)), (0.002, 0.002, 0.002),
                    grid=GRID, horizon=HORIZON, with_true_dynamics=False)
    assert report.verdict == "safe" and report.route == "brt", report.reasons
    assert report.counterexample is None and report.reasons == []
    assert not report.routes["frt"]["proves"] and not report.routes["frt"]["resolved"]
    assert any("FRT route not needed" in n and "FRT thinner than the grid" in n for n in report.notes)
    brt = report.routes["brt"]
    assert brt["proves"] and brt["clearance"] > brt["band"] > 0
    assert report.safe_fraction == 1.0


def test_flying_away_is_safe() -> None:
    # a parallel flow away from both cylinders and out of the arena: the FRT only translates
    report = verify(GEOM, Kinematics3D(), fixed_heading(-3 * np.pi / 4, 0.2), (0.002, 0.002, 0.002),
                    grid=GRID, horizon=HORIZON, with_true_dynamics=False)
    assert report.verdict == "safe" and report.clearance > report.resolution_band, report.reasons
    assert report.safe_fraction == 1.0
    starts = GEOM.initial_set.sample(np.random.default_rng(0), 50)
    interior = starts[GEOM.sdf_initial(starts) < -0.2]  # away from S0's faces: the margin cell is inside
    assert report.is_safe_start(interior, geometry=GEOM).all()
    assert report.s0_measure == pytest.approx(0.5)


@pytest.mark.expensive
def test_aerial_counterexamples_replay_and_s_safe_starts_do_not_collide_in_the_real_env() -> None:
    import gymnasium as gym

    import safe_nav_envs  # noqa: F401
    from tests.helpers import assert_counterexample_replays, real_episode_collides

    env = gym.make("SafeAerialNav-v0")
    policy = fixed_heading(np.arctan2(3.73, 2.54), 0.1)
    report = verify(env, Kinematics3D(), policy, (0.002, 0.002, 0.002), grid=GRID, horizon=HORIZON)
    assert report.verdict == "unsafe" and 0.0 < report.safe_fraction < 1.0
    assert_counterexample_replays(report, env, Kinematics3D(), policy, int(HORIZON / GEOM.dt))
    from verifier.wrapper import VerifiedPolicy

    wrapped = VerifiedPolicy(gym.make("SafeAerialNav-v0"), policy, report=report, allow_unproven=True)
    starts = [wrapped.reset(seed=i)[0].astype(np.float64) for i in range(30)]
    assert not any(real_episode_collides(env, policy, s, int(HORIZON / GEOM.dt)) for s in starts)


def test_a_switching_uav_controller_far_from_the_cylinders_is_safe() -> None:
    # north (+y) until y = 1.2, then north-west out of the arena: a discontinuous field that every
    # trajectory crosses (both sides move +y, so the tube is sheared, not collapsed), far from the cylinders
    def policy(states: np.ndarray) -> np.ndarray:
        psi = np.where(states[:, 1] < 1.2, np.pi / 2, 3 * np.pi / 4)
        return np.stack([np.ones(len(states)), psi, np.zeros(len(states))], axis=1)

    report = verify(GEOM, Kinematics3D(), policy, (0.002, 0.002, 0.002), grid=GRID, horizon=HORIZON,
                    with_true_dynamics=False)
    assert report.verdict == "safe", report.reasons
    assert report.safe_fraction == 1.0 and report.counterexample is None
