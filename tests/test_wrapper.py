"""VerifiedPolicy: starts only in S_safe, fails closed, works in vector envs and passes check_env."""

from __future__ import annotations

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import safe_nav_envs  # noqa: F401  (registers the envs)
from safe_nav_envs.geometry import LAND_GEOMETRY
from tests.helpers import GRID, HORIZON, KinematicModel, heading, towards
from verifier.verification import verify
from verifier.wrapper import EmptySafeSetError, UnprovenReportError, UnprovenReportWarning, VerifiedPolicy

GEOM = LAND_GEOMETRY
# the reports here are "unsafe" on part of S0 (a controller deployed only from S_safe, the paper's use):
# every wrapper opts in, and the warning it gives is tested once below
pytestmark = pytest.mark.filterwarnings("ignore::verifier.wrapper.UnprovenReportWarning")


@pytest.fixture(scope="module")
def east_report():
    return verify(GEOM, KinematicModel(), heading(0.0), (0.001, 0.001), grid=GRID, horizon=HORIZON,
                  with_true_dynamics=False)


@pytest.fixture(scope="module")
def doomed_report():
    return verify(GEOM, KinematicModel(), towards((4.0, 1.5)), (0.0, 0.0), grid=GRID, horizon=HORIZON,
                  with_true_dynamics=False)


EAST = heading(0.0)


def make(report, policy=EAST):
    return VerifiedPolicy(gym.make("SafeLandNav-v0"), policy, report=report, allow_unproven=True)


def test_resets_only_in_s_safe(east_report) -> None:
    env = make(east_report)
    starts = np.array([env.reset(seed=i if i % 10 == 0 else None)[0] for i in range(200)])
    assert np.all(GEOM.sdf_initial(starts) <= 1e-6)
    assert np.all(starts[:, 1] < 0.4)  # the closed-form S_safe of the eastward controller: y0 < 0.4
    assert np.all(env.is_safe_start(starts.astype(np.float64)))
    assert len(np.unique(starts, axis=0)) > 150  # really random, not one start
    # the same seed gives the same start
    np.testing.assert_array_equal(env.reset(seed=7)[0], env.reset(seed=7)[0])


def test_explicit_starts(east_report) -> None:
    env = make(east_report)
    obs, _ = env.reset(options={"initial_state": np.array([0.0, -0.3])})
    np.testing.assert_allclose(obs, [0.0, -0.3], atol=1e-6)
    with pytest.raises(ValueError, match="not in the verified safe set"):
        env.reset(options={"initial_state": np.array([0.0, 0.6])})
    with pytest.raises(ValueError, match="not in the verified safe set"):
        env.reset(options={"initial_state": np.array([3.0, 3.0])})  # outside S0


def test_empty_safe_set_fails_closed(doomed_report) -> None:
    assert doomed_report.safe_fraction == 0.0
    env = make(doomed_report, towards((4.0, 1.5)))
    with pytest.raises(EmptySafeSetError, match="S_safe is empty"):
        env.reset(seed=0)


def test_vector_env_autoreset_stays_safe(east_report) -> None:
    envs = gym.vector.SyncVectorEnv([lambda: make(east_report) for _ in range(4)])
    obs, _ = envs.reset(seed=3)
    starts = [obs]
    done = np.zeros(4, dtype=bool)
    for _ in range(150):  # episodes end (arena left or time limit): the vector env resets them itself
        obs, _, term, trunc, _ = envs.step(np.tile([1.0, 0.0], (4, 1)).astype(np.float32))
        starts.append(obs[done])  # next-step autoreset: the step after an episode's end returns its start
        done = term | trunc
    envs.close()
    starts = np.concatenate(starts)
    assert len(starts) > 4
    assert np.all(GEOM.sdf_initial(starts) <= 1e-6) and np.all(starts[:, 1] < 0.4)
    vec = gym.make_vec("SafeLandNav-v0", num_envs=3, vectorization_mode="sync",
                       wrappers=[lambda e: VerifiedPolicy(e, heading(0.0), report=east_report,
                                                          allow_unproven=True)])
    obs, _ = vec.reset(seed=1)
    assert np.all(obs[:, 1] < 0.4)
    vec.close()


def test_autoreset_starts_are_safe(east_report) -> None:
    env = make(east_report)
    env.reset(seed=0)
    starts = []
    for _ in range(30):
        obs, _ = env.reset()
        starts.append(obs)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(env.policy(obs))
            done = term or trunc
    assert np.all(np.array(starts)[:, 1] < 0.4)


def test_check_env_passes(east_report) -> None:
    from gymnasium.utils.env_checker import check_env

    from safe_nav_envs.land_nav import SafeLandNavEnv
    from tests.helpers import WARNING_WHITELIST

    whitelist = WARNING_WHITELIST + [
        # check_env always says so of a wrapper: the wrapper is what is being checked here.
        r"is different from the unwrapped version",
        r"the report's verdict is 'unsafe'",  # the opt-in's own warning (tested below)
    ]
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        check_env(VerifiedPolicy(SafeLandNavEnv(), EAST, report=east_report, allow_unproven=True),
                  skip_render_check=True)
    unexpected = [str(r.message) for r in records if not any(re.search(p, str(r.message)) for p in whitelist)]
    assert unexpected == []


def test_needs_a_report_or_a_model() -> None:
    with pytest.raises(ValueError, match="either a report or"):
        VerifiedPolicy(gym.make("SafeLandNav-v0"), heading(0.0))


def test_runs_the_verification_itself() -> None:
    env = VerifiedPolicy(gym.make("SafeLandNav-v0"), heading(0.0), model=KinematicModel(),
                         error_bound=(0.001, 0.001), grid=61, horizon=HORIZON, with_true_dynamics=False,
                         allow_unproven=True)
    assert env.report.verdict == "unsafe"
    obs, _ = env.reset(seed=0)
    assert env.is_safe_start(obs.astype(np.float64))


def test_sb3_vector_env_autoreset_stays_safe(east_report) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec = DummyVecEnv([lambda: make(east_report) for _ in range(2)])
    vec.seed(5)
    starts = [vec.reset()]
    for _ in range(150):  # DummyVecEnv resets finished episodes itself, without seed or options
        obs, _, dones, _ = vec.step(np.tile([1.0, 0.0], (2, 1)).astype(np.float32))
        starts.append(obs[dones])
    vec.close()
    starts = np.concatenate(starts)
    assert len(starts) > 2
    assert np.all(GEOM.sdf_initial(starts) <= 1e-6) and np.all(starts[:, 1] < 0.4)


def test_refuses_a_report_made_for_another_policy_or_none(east_report) -> None:
    with pytest.raises(TypeError, match="needs the verified policy"):
        make(east_report, None)
    with pytest.raises(ValueError, match="verified another policy"):
        make(east_report, heading(0.3))  # a policy acting differently on the probe states
    make(east_report, heading(0.0))  # the same controller, written again: accepted


def test_refuses_a_report_made_for_another_env_layout(east_report) -> None:
    moved = gym.make("SafeLandNav-v0", robot_radius=0.2)
    with pytest.raises(ValueError, match="another env configuration"):
        VerifiedPolicy(moved, EAST, report=east_report, allow_unproven=True)


def test_non_finite_initial_state_is_a_value_error(east_report) -> None:
    env = make(east_report)
    for bad in ([np.nan, np.nan], [np.inf, 0.0], [0.0]):
        with pytest.raises(ValueError, match="finite numbers"):
            env.reset(options={"initial_state": bad})


def test_seeded_reset_resets_the_inner_env_once(east_report) -> None:
    env = make(east_report)
    calls = []
    inner_reset = env.env.reset

    def counting_reset(**kwargs):
        calls.append(kwargs)
        return inner_reset(**kwargs)

    env.env.reset = counting_reset
    env.reset(seed=3)
    assert len(calls) == 1


def test_an_unproven_report_is_refused_without_the_opt_in_and_warns_with_it(east_report) -> None:
    assert east_report.verdict == "unsafe" and 0.0 < east_report.safe_fraction < 1.0
    with pytest.raises(UnprovenReportError, match="allow_unproven=True"):
        VerifiedPolicy(gym.make("SafeLandNav-v0"), EAST, report=east_report)
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        env = VerifiedPolicy(gym.make("SafeLandNav-v0"), EAST, report=east_report, allow_unproven=True)
    said = [str(r.message) for r in records if issubclass(r.category, UnprovenReportWarning)]
    assert len(said) == 1 and "'unsafe'" in said[0] and "per-step box" in said[0]
    obs, _ = env.reset(seed=0)
    assert env.is_safe_start(obs.astype(np.float64))

