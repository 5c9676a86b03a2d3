"""SafetyShield in the real pymunk env: unsafe controllers become collision-free, fail closed, vector envs,
check_env."""

from __future__ import annotations

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import safe_nav_envs  # noqa: F401  (registers the envs)
from safe_nav_envs.geometry import LAND_GEOMETRY
from tests.helpers import KinematicModel, towards
from verifier.maximal_safe_set import safe_set
from verifier.shield import SafetyShield, default_threshold, state_from_observation

GEOM = LAND_GEOMETRY
GOAL = (6.0, 4.5)
BOUND = (0.035, 0.035)  # covers the kinematic model's largest one-step error in the pymunk env (0.032 m)
STARTS = 40


@pytest.fixture(scope="module")
def star():
    return safe_set(gym.make("SafeLandNav-v0"), KinematicModel(), BOUND, grid=101)


def shielded(star, policy=None, **kwargs) -> SafetyShield:
    return SafetyShield(gym.make("SafeLandNav-v0"), policy, safe_set=star, model=KinematicModel(), **kwargs)


def starts(shield: SafetyShield, count: int, seed: int = 0) -> np.ndarray:
    """``count`` uniform starts in S0 n S*."""
    rng = np.random.default_rng(seed)
    cand = GEOM.initial_set.sample(rng, 20 * count)
    return cand[np.asarray(shield.in_safe_set(cand))][:count]


def run(env: gym.Env, policy, s0: np.ndarray) -> dict:
    obs, _ = env.reset(options={"initial_state": s0})
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(policy(np.asarray(obs, np.float64)[None])[0])
        done = term or trunc
    return info


@pytest.mark.expensive
def test_go_to_goal_collides_unshielded_never_shielded(star) -> None:
    policy = towards(GOAL)  # heads straight at the goal, clipping obstacle 2
    shield = shielded(star, policy)
    s0s = starts(shield, STARTS)
    assert len(s0s) == STARTS
    plain = [run(gym.make("SafeLandNav-v0"), policy, s) for s in s0s]
    safe = [run(shield, policy, s) for s in s0s]
    assert sum(i["collision"] for i in plain) >= 0.7 * STARTS
    assert sum(i["collision"] for i in safe) == 0
    assert all(i["shield_episode"]["cost"] == 0.0 for i in safe)
    assert sum(i["is_success"] for i in safe) >= 0.3 * STARTS


def test_nearest_fallback_is_safe_and_reaches_the_goal(star) -> None:
    policy = towards(GOAL)
    shield = shielded(star, policy, fallback="nearest")
    safe = [run(shield, policy, s) for s in starts(shield, STARTS // 2, seed=1)]
    assert sum(i["collision"] for i in safe) == 0
    assert sum(i["is_success"] for i in safe) >= 0.9 * len(safe)


def test_straight_into_an_obstacle(star) -> None:
    policy = towards((4.0, 1.5))  # the centre of obstacle 2
    shield = shielded(star, policy)
    s0s = starts(shield, STARTS // 2, seed=2)
    assert all(run(gym.make("SafeLandNav-v0"), policy, s)["collision"] for s in s0s)
    assert sum(run(shield, policy, s)["collision"] for s in s0s) == 0


def test_step_info_and_episode_totals(star) -> None:
    policy = towards(GOAL)
    shield = shielded(star, policy)
    obs, info = shield.reset(seed=3)
    assert info["shield"]["in_safe_set"] and info["shield"]["value"] > 0
    # far from C the action passes unchanged: no intervention
    obs, _, _, _, info = shield.step(policy(obs[None].astype(np.float64))[0])
    assert info["shield"] == {"active": False, "value": pytest.approx(info["shield"]["value"]),
                              "intervention": 0.0}
    total, active, done = 0.0, 0, False
    while not done:
        obs, _, term, trunc, info = shield.step(policy(obs[None].astype(np.float64))[0])
        total += info["shield"]["intervention"]
        active += info["shield"]["active"]
        done = term or trunc
        if info["shield"]["active"]:
            assert info["shield"]["intervention"] > 0 or info["shield"]["value"] > 0
    ep = info["shield_episode"]
    assert ep["interventions"] == active > 0
    assert ep["intervention_total"] == pytest.approx(total)
    assert ep["steps"] == len(shield.unwrapped.trajectory) - 1


def test_act_filters_the_policy(star) -> None:
    policy = towards((4.0, 1.5))
    shield = shielded(star, policy)
    near = np.array([[2.85, 1.5], [-1.0, 0.0]])  # 0.05 m from C, and far from it
    acts = shield.act(near.astype(np.float32))
    np.testing.assert_allclose(acts[1], policy(near[1:])[0])  # passes
    assert not np.allclose(acts[0], policy(near[:1])[0])  # replaced
    assert shield.value(near[:1] + KinematicModel().predict(near[:1], acts[:1]))[0] > 0
    np.testing.assert_allclose(shield.act(near[1].astype(np.float32)), acts[1])
    with pytest.raises(ValueError, match="needs the policy"):
        shielded(star).act(near[0])


def test_fails_closed(star) -> None:
    shield = shielded(star, towards(GOAL))
    edge = np.array([2.9 - 0.005, 1.5])  # 5 mm outside C (x >= 2.9): in the arena, not in S*
    with pytest.raises(ValueError, match="outside the maximal safe set"):
        shield.reset(options={"initial_state": edge})
    with pytest.raises(ValueError, match="inside an obstacle"):
        shield.reset(options={"initial_state": np.array([4.0, 1.5])})
    open_shield = shielded(star, towards(GOAL), fail_closed=False)
    _, info = open_shield.reset(options={"initial_state": edge})
    assert info["shield"]["in_safe_set"] is False
    doomed = safe_set(gym.make("SafeLandNav-v0"), KinematicModel(), (0.5, 0.5), grid=41, horizon=2.0)
    assert doomed.s0_fraction == 0.0  # an error of 5 m/s outruns the robot: S* n S0 is empty
    with pytest.raises(ValueError, match="empty"):
        shielded(doomed).reset(seed=0)


def test_refuses_another_model(star) -> None:
    class Slow(KinematicModel):
        def predict(self, states, actions):
            return 0.5 * super().predict(states, actions)

    with pytest.raises(ValueError, match="model"):
        SafetyShield(gym.make("SafeLandNav-v0"), None, safe_set=star, model=Slow())
    with pytest.raises(ValueError, match="safe_set report or an error_bound"):
        SafetyShield(gym.make("SafeLandNav-v0"), None, model=KinematicModel())


def test_default_threshold_and_random_starts(star) -> None:
    shield = shielded(star)
    h = np.asarray(star.grid.spacing)
    assert shield.threshold == pytest.approx(np.linalg.norm(h) + np.linalg.norm(BOUND))
    assert shield.threshold == default_threshold(star)
    s0 = np.array([shield.reset(seed=i)[0] for i in range(20)])
    assert np.all(GEOM.sdf_initial(s0) <= 1e-6) and np.all(shield.in_safe_set(s0.astype(np.float64)))
    np.testing.assert_array_equal(shield.reset(seed=5)[0], shield.reset(seed=5)[0])


def test_state_from_observation_inverts_the_dubins_observation() -> None:
    env = gym.make("SafeDubinsNav-v0")
    s = np.array([[1.0, 2.0, 3.0], [0.0, -1.0, -2.5]])
    obs = env.unwrapped.observation_from_state(s)
    np.testing.assert_allclose(state_from_observation(env.unwrapped.geometry, obs), s, atol=1e-6)


def test_gym_vector_env(star) -> None:
    policy = towards(GOAL)
    envs = gym.vector.SyncVectorEnv([lambda: shielded(star, policy) for _ in range(3)])
    obs, infos = envs.reset(seed=1)
    cost = 0.0
    seen_active = False
    for _ in range(120):
        obs, _, term, trunc, infos = envs.step(policy(obs.astype(np.float64)).astype(np.float32))
        cost += float(np.sum(infos["cost"]))
        seen_active |= bool(np.any(infos["shield"]["active"]))
    envs.close()
    assert cost == 0.0 and seen_active


def test_sb3_vector_env(star) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    policy = towards(GOAL)
    vec = DummyVecEnv([lambda: shielded(star, policy) for _ in range(2)])
    vec.seed(4)
    obs = vec.reset()
    costs, ends = [], 0
    for _ in range(150):  # DummyVecEnv resets finished episodes itself, without seed or options
        obs, _, dones, infos = vec.step(policy(obs.astype(np.float64)).astype(np.float32))
        costs += [i["cost"] for i in infos]
        ends += sum("shield_episode" in i for i in infos)
    assert sum(costs) == 0.0 and ends >= 1


def test_check_env_passes(star) -> None:
    from gymnasium.utils.env_checker import check_env

    from safe_nav_envs.land_nav import SafeLandNavEnv
    from tests.helpers import WARNING_WHITELIST

    whitelist = WARNING_WHITELIST + [r"is different from the unwrapped version"]  # said of every wrapper
    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        check_env(SafetyShield(SafeLandNavEnv(), towards(GOAL), safe_set=star, model=KinematicModel()),
                  skip_render_check=True)
    unexpected = [str(r.message) for r in records if not any(re.search(p, str(r.message)) for p in whitelist)]
    assert unexpected == []
