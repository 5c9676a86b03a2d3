"""The torch SAC trainer (training.sac) and the geodesic shaping potential (training.shaping)."""

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest
import torch

from safe_nav_envs.geometry import Ball, Box, NavGeometry
from safe_nav_envs.task import PROGRESS_SCALE
from training.agent import PAPER_POLICY, PolicyConfig, train_policy
from training.analytic import NominalModel
from training.envs import env_spec
from training.model_env import LearnedModelVecEnv
from training.policy import load_policy
from training.sac import ReplayBuffer, SACUpdater, TwinQ, exploring_starts, make_sb3_sac
from training.shaping import geodesic_potential

ENV = "SafeLandNav-v0"
TINY = PolicyConfig(n_envs=2, learning_starts=50, batch_size=32, net_arch=(16, 16), buffer_size=5000)

# a 4 m x 4 m arena with a wall in the middle and the goal on its right
WALL = NavGeometry(name="wall", state_names=("x", "y"), arena_lo=(0.0, 0.0), arena_hi=(4.0, 4.0),
                   initial_set=Ball((0.5, 2.0), 0.2), goal=Ball((3.5, 2.0), 0.3),
                   obstacles=(Box((2.0, 2.0), (0.5, 1.5)),), robot_radius=0.05, dt=0.1, max_episode_steps=100)


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def test_geodesic_distance_goes_around_the_wall_and_is_zero_at_the_goal():
    pot = geodesic_potential(WALL, resolution=0.05, margin=0.0)
    goal = np.array([[3.5, 2.0], [3.6, 2.1]])
    np.testing.assert_allclose(pot.distance(goal), 0.0, atol=1e-9)
    np.testing.assert_allclose(pot(goal), 0.0, atol=1e-9)
    behind = np.array([[1.0, 2.0]])
    euclid = float(WALL.sdf_goal(behind)[0])
    # over the wall's two top corners (inflated by the robot's radius): the shortest route, up to the grid
    c1, c2 = np.array([1.45, 3.55]), np.array([2.55, 3.55])
    around = np.linalg.norm(c1 - behind[0]) + np.linalg.norm(c2 - c1) + np.linalg.norm([3.5, 2.0] - c2) - 0.3
    d = float(pot.distance(behind)[0])
    assert d > euclid + 1.0
    assert around * 0.99 < d < around * 1.04
    # in sight of the goal the geodesic is the straight line, to within the stencil's 2.7 %
    free = np.array([[3.5, 3.6], [3.0, 0.3], [2.8, 2.0]])
    np.testing.assert_allclose(pot.distance(free), WALL.sdf_goal(free), rtol=0.03, atol=0.03)
    assert pot(behind)[0] == pytest.approx(-PROGRESS_SCALE * d)


def test_the_margin_keeps_the_route_off_the_obstacles():
    plain = geodesic_potential(WALL, margin=0.0)
    wide = geodesic_potential(WALL, margin=0.3, margin_cost=2.0)
    behind = np.array([[1.0, 2.0]])
    assert wide.distance(behind)[0] > plain.distance(behind)[0]
    inside = np.array([[2.0, 2.0]])  # in C: finite, and costlier than anything outside
    assert np.isfinite(plain.distance(inside)[0]) and plain.distance(inside)[0] > plain.distance(behind)[0]


def test_shaped_rewards_replace_the_euclidean_progress_by_the_potential():
    from safe_nav_envs.task import step_outcome

    pot = geodesic_potential(WALL)
    rng = np.random.default_rng(0)
    s = rng.uniform([0.2, 0.2], [1.3, 3.8], size=(50, 2))
    s2 = s + rng.normal(scale=0.05, size=s.shape)
    out = step_outcome(WALL, s, s2)
    for gamma in (1.0, 0.9):
        shaped = pot.shaped_rewards(WALL, gamma, s, s2, out.reward)
        np.testing.assert_allclose(shaped, gamma * pot(s2) - pot(s), atol=1e-9)  # no goal, no collision here
    # a trajectory's shaped return (gamma 1) telescopes: Phi(end) - Phi(start) plus the env's bonuses
    path = np.linspace([3.0, 3.8], [3.5, 2.0], 30)
    out = step_outcome(WALL, path[:-1], path[1:])
    shaped = pot.shaped_rewards(WALL, 1.0, path[:-1], path[1:], out.reward)
    bonus = out.reward - PROGRESS_SCALE * (np.maximum(WALL.sdf_goal(path[:-1]), 0)
                                           - np.maximum(WALL.sdf_goal(path[1:]), 0))
    assert shaped.sum() == pytest.approx(pot(path[-1:])[0] - pot(path[:1])[0] + bonus.sum())


def test_land_potential_is_longer_than_the_straight_line_behind_obstacle_2():
    g = env_spec(ENV).geometry
    pot = geodesic_potential(g)
    left_of_obstacle_2 = np.array([[2.8, 1.5]])
    assert pot.distance(left_of_obstacle_2)[0] > g.sdf_goal(left_of_obstacle_2)[0] + 0.4
    s0 = np.array([[0.0, 0.0]])
    assert 7.0 < pot.distance(s0)[0] < 7.4  # over obstacle 2's top-left corner: about 7.1 m


def _updater(seed: int = 0) -> SACUpdater:
    vec = LearnedModelVecEnv(NominalModel(), 2, env_spec(ENV), seed=seed)
    agent = make_sb3_sac(vec, TINY, seed)
    return SACUpdater(agent, 1e-3, 0.99, 0.02, torch.Generator().manual_seed(seed))


def test_log_density_is_sb3s_squashed_gaussian():
    sac = _updater()
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(64, 2)), dtype=torch.float32)
    with torch.no_grad():
        a, log_prob = sac.sample_actions(obs)
        mean, log_std, _ = sac.actor.get_action_dist_params(obs)
        expected = sac.actor.action_dist.proba_distribution(mean, log_std).log_prob(a)
    inner = a.abs().max(dim=1).values < 0.99  # SB3 inverts the tanh: float32 rounding near |a| = 1
    assert inner.sum() > 10
    np.testing.assert_allclose(log_prob[inner, 0].numpy(), expected[inner].numpy(), rtol=1e-4, atol=1e-3)


def test_updates_reduce_the_critic_loss_and_move_the_targets_by_tau():
    sac = _updater()
    rng = np.random.default_rng(1)
    buf = ReplayBuffer(500, 2, 2)
    n = 256
    obs, act = rng.normal(size=(n, 2)), rng.uniform(-1, 1, (n, 2))
    # a learnable reward; most transitions terminal, so that the target is mostly the reward itself
    buf.add(obs, act, 2.0 + np.sin(obs[:, 0]) + act[:, 1], rng.normal(size=(n, 2)),
            np.where(rng.random(n) < 0.8, 0.0, 0.9))
    batch = (buf.obs[:n], buf.actions[:n], buf.rewards[:n], buf.next_obs[:n], buf.discounts[:n])
    before = float(sac.critic_loss(batch))
    target0 = [p.detach().clone() for p in sac.target_params]
    sac.update(batch)
    for t, t0, c in zip(sac.target_params, target0, sac.critic_params, strict=True):
        torch.testing.assert_close(t, t0 + sac.tau * (c.detach() - t0))
    for _ in range(200):
        sac.update(batch)
    assert float(sac.critic_loss(batch)) < 0.5 * before
    assert sac.updates == 201 and math.isfinite(float(sac.log_alpha))


def test_twin_q_is_sb3s_two_critics():
    sac = _updater()
    obs, act = torch.randn(32, 2), torch.rand(32, 2) * 2 - 1
    q1, q2 = sac.agent.critic(obs, act)
    with torch.no_grad():
        fused = sac.critic(obs, act)
    torch.testing.assert_close(fused[0], q1.detach())
    torch.testing.assert_close(fused[1], q2.detach())
    with torch.no_grad():
        for p in sac.critic.parameters():
            p.add_(0.1)
    sac.sync()
    q1, q2 = sac.agent.critic(obs, act)
    torch.testing.assert_close(sac.critic(obs, act)[1].detach(), q2.detach())
    assert isinstance(TwinQ(sac.agent.critic_target), TwinQ)


def test_replay_buffer_wraps_around():
    buf = ReplayBuffer(5, 1, 1)
    for k in range(3):  # 9 rows into 5 slots: the last 5 stay
        rows = np.arange(3 * k, 3 * k + 3, dtype=float)[:, None]
        buf.add(rows, rows, rows[:, 0], rows + 0.5, np.zeros(3))
    assert buf.size == 5 and buf.pos == 4
    assert sorted(buf.obs[:, 0].tolist()) == [4.0, 5.0, 6.0, 7.0, 8.0]
    obs, _, rewards, next_obs, _ = buf.sample(50, torch.Generator().manual_seed(0))
    torch.testing.assert_close(next_obs, obs + 0.5)
    torch.testing.assert_close(rewards[:, 0], obs[:, 0])


def test_the_saved_zip_acts_as_the_trained_actor(tmp_path):
    spec = env_spec(ENV)
    config = replace(TINY, episodes=(2, 4))
    agent, report = train_policy(NominalModel(speed_scale=3.0), tmp_path, config, seed=0, spec=spec)
    assert sorted(report.checkpoints) == [2, 4] and report.episodes >= 4
    states = np.random.default_rng(0).uniform([-1.5, -1.5], [7.5, 6.5], size=(500, 2))
    with torch.no_grad():
        raw = torch.tanh(agent.actor.mu(agent.actor.latent_pi(torch.as_tensor(states, dtype=torch.float32))))
    low, high = spec.action_space.low, spec.action_space.high
    ours = low + 0.5 * (raw.numpy() + 1.0) * (high - low)
    loaded = load_policy(tmp_path / "policy_ep4.zip", ENV)
    np.testing.assert_allclose(loaded(states), ours, rtol=0, atol=1e-6)
    # the zip's critics are the fused ones the trainer used (SB3's own loader, trusted: our own file)
    from stable_baselines3 import SAC

    sb3 = SAC.load(tmp_path / "policy_ep4.zip", device="cpu")
    obs, act = torch.randn(8, 2), torch.rand(8, 2) * 2 - 1
    for a, b in zip(sb3.critic(obs, act), agent.critic(obs, act), strict=True):
        torch.testing.assert_close(a, b)


def test_step_arrays_is_step_wait_without_the_dicts():
    a, b = (LearnedModelVecEnv(NominalModel(speed_scale=3.0), 4, env_spec(ENV), seed=3) for _ in range(2))
    a.reset(), b.reset()
    rng = np.random.default_rng(2)
    for _ in range(60):
        actions = rng.uniform([0.0, -np.pi], [1.0, np.pi], size=(4, 2))
        states = a.states.copy()
        step = a.step_arrays(actions)
        b.step_async(actions)
        obs, rewards, dones, infos = b.step_wait()
        np.testing.assert_array_equal(step.dones, dones)
        np.testing.assert_allclose(step.outcome.reward, rewards, rtol=1e-6)
        np.testing.assert_array_equal(a.states, b.states)
        for i in np.flatnonzero(dones):
            np.testing.assert_array_equal(step.next_obs[i], infos[i]["terminal_observation"])
        assert step.next_states.shape == states.shape


def test_exploring_starts_lie_outside_the_obstacles_and_the_goal():
    g = env_spec(ENV).geometry
    sample = exploring_starts(g, 0.5)
    s = sample(np.random.default_rng(0), 400)
    assert s.shape == (400, 2)
    assert not g.in_collision(s).any() and not g.in_goal(s).any()
    in_s0 = g.sdf_initial(s) <= 0
    assert 0.4 < in_s0.mean() < 0.65  # half from S0, half over the arena (a few of those in S0 too)


def test_the_paper_preset_is_the_sb3_loop_of_before():
    paper = PolicyConfig.paper(episodes=(5,))
    assert paper.trainer == "sb3" and paper.shaping is None and paper.episodes == (5,)
    assert (paper.n_envs, paper.gamma, paper.gradient_steps, paper.net_arch) == (4, 0.98, 2, (64, 64))
    assert set(PAPER_POLICY) == set(PolicyConfig.__dataclass_fields__) - {"episodes"}
    with pytest.raises(ValueError, match="trainer"):
        PolicyConfig(trainer="jax")
    with pytest.raises(ValueError, match="shaping need trainer"):
        PolicyConfig.paper(shaping="geodesic")


def test_reproduce_trains_with_the_paper_preset():
    from safe_nav.reproduction.plan import default_plan
    from safe_nav.reproduction.stages import policy_config

    for quick in (False, True):
        plan = default_plan(ENV, quick=quick)
        assert policy_config(plan) == replace(PolicyConfig.paper(episodes=tuple(plan.episodes)),
                                              **_plan_overrides(plan))


def _plan_overrides(plan) -> dict:
    out = {}
    if plan.policy_n_envs is not None:
        out["n_envs"] = plan.policy_n_envs
    if plan.policy_learning_starts is not None:
        out["learning_starts"] = plan.policy_learning_starts
    return out


DUBINS = "SafeDubinsNav-v0"


def test_dubins_potential_counts_the_turn_still_to_make():
    """The Dubins fix (docs/training.md, "The Dubins controller"): the potential of a pose adds
    TURN_COST metres per radian of heading error from the geodesic's direction, 0 in the goal."""
    from training.shaping import TURN_COST

    g = env_spec(DUBINS).geometry
    pot = geodesic_potential(g)
    assert pot.heading_dim == 2 and pot.turn_cost == TURN_COST == 1.0
    facing, away = np.array([[4.5, 4.5, 0.0]]), np.array([[4.5, 4.5, math.pi]])  # the goal is at (6, 4.5)
    assert pot.distance(facing)[0] == pytest.approx(1.0, abs=0.02)
    assert pot.distance(away)[0] - pot.distance(facing)[0] == pytest.approx(math.pi, abs=0.02)
    in_goal = np.array([[6.0, 4.5, 2.0], [5.7, 4.6, -3.0]])
    np.testing.assert_allclose(pot(in_goal), 0.0, atol=1e-9)
    # the land potential (no heading) is the geodesic alone
    land = env_spec(ENV).geometry
    assert geodesic_potential(land).heading_dim is None


def test_dubins_shaped_reward_pays_for_turning_towards_the_goal():
    """What SAC lacked on SafeDubinsNav-v0: with the position's geodesic alone a step's shaped reward did not
    depend on the turn rate; with the heading's term turning towards the geodesic pays about as much as a
    full-speed step along it (10 x 0.1 m), turning away costs as much."""
    from safe_nav_envs.dubins_nav import true_step
    from safe_nav_envs.task import step_outcome

    g = env_spec(DUBINS).geometry
    pot = geodesic_potential(g)
    plain = geodesic_potential(g, turn_cost=0.0)
    s = np.array([[3.7, 4.8, 1.1]] * 2)  # where main's controller drove on, heading past the goal
    a = np.array([[1.0, -1.0], [1.0, 1.0]])  # full speed, turning right (towards the goal) / left
    s2 = true_step(s, a)
    r = step_outcome(g, s, s2).reward
    shaped, shaped_plain = pot.shaped_rewards(g, 1.0, s, s2, r), plain.shaped_rewards(g, 1.0, s, s2, r)
    assert abs(shaped_plain[0] - shaped_plain[1]) < 0.1  # the 2-D potential: the turn hardly shows
    assert shaped[0] - shaped[1] == pytest.approx(2 * PROGRESS_SCALE * 0.1 * 1.0, abs=0.2)


def test_the_networks_are_wider_for_a_robot_with_a_heading():
    from training.agent import DEFAULT_NET_ARCH, HEADING_NET_ARCH, net_arch_for

    assert PolicyConfig().net_arch is None
    assert net_arch_for(PolicyConfig(), env_spec(DUBINS).geometry) == HEADING_NET_ARCH == (256, 256)
    assert net_arch_for(PolicyConfig(), env_spec(ENV).geometry) == DEFAULT_NET_ARCH == (64, 64)
    assert net_arch_for(PolicyConfig(), env_spec("SafeAerialNav-v0").geometry) == (64, 64)
    assert net_arch_for(TINY, env_spec(DUBINS).geometry) == (16, 16)
    vec = LearnedModelVecEnv(NominalModel(DUBINS), 2, env_spec(DUBINS), seed=0)
    agent = make_sb3_sac(vec, PolicyConfig(), 0)
    assert [m.out_features for m in agent.actor.latent_pi if isinstance(m, torch.nn.Linear)] == [256, 256]
