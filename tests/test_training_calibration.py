"""Closed-loop calibration: batched rollouts, episode splits, bounds with held-out coverage, bound files."""

import json

import numpy as np
import pytest

from safe_nav_envs.geometry import LAND_GEOMETRY
from safe_nav_envs.starts import sample_starts
from training import calibration as cal
from training import error_bound as eb


def towards_goal(states):
    """Full speed straight at the goal: a deterministic, batched StatePolicy."""
    d = np.asarray(LAND_GEOMETRY.goal.center) - states
    return np.column_stack([np.ones(len(states)), np.arctan2(d[:, 1], d[:, 0])])


def drift_step(states, actions):
    """Known dynamics: s' = s + 0.1 v (cos ψ, sin ψ) + 0.01 (1 + |x|) (sin y, cos x)."""
    s = np.asarray(states, float)
    move = 0.1 * actions[:, :1] * np.column_stack([np.cos(actions[:, 1]), np.sin(actions[:, 1])])
    return s + move + 0.01 * (1 + np.abs(s[:, :1])) * np.column_stack([np.sin(s[:, 1]), np.cos(s[:, 0])])


class NominalModel:
    """The dynamics without the drift term; σ proportional to the drift's known scale, and an identity."""

    def predict(self, states, actions):
        move = 0.1 * actions[:, :1] * np.column_stack([np.cos(actions[:, 1]), np.sin(actions[:, 1])])
        return np.asarray(move, float)

    def sigma(self, states, actions):
        return np.repeat(0.01 * (1 + np.abs(np.asarray(states)[:, :1])), 2, axis=1)

    def weights_hash(self):
        return "nominal"


def test_rollout_steps_all_episodes_together_and_stops_at_the_goal_or_obstacles():
    rng = np.random.default_rng(0)
    starts = sample_starts(LAND_GEOMETRY, 40, rng)
    assert starts.shape == (40, 2) and np.all(LAND_GEOMETRY.sdf_initial(starts) <= 1e-12)
    r = cal.rollout(
        towards_goal, drift_step, LAND_GEOMETRY, starts, 150, lambda a: np.clip(a, [0, -np.pi], [1, np.pi])
    )
    assert r.n_episodes == 40 and sum(r.outcomes.values()) == 40
    assert r.outcomes["goal"] + r.outcomes["collision"] >= 1
    np.testing.assert_allclose(r.states + r.deltas, drift_step(r.states, r.actions))
    for e in range(40):
        rows = np.flatnonzero(r.episode == e)
        assert np.array_equal(r.step[rows], np.arange(len(rows)))  # consecutive steps, in order
        np.testing.assert_array_equal(r.states[rows[0]], starts[e])
        np.testing.assert_allclose(r.states[rows[1:]], (r.states + r.deltas)[rows[:-1]])
        last = (r.states + r.deltas)[rows[-1]]
        ended = LAND_GEOMETRY.in_collision(last) | LAND_GEOMETRY.in_goal(last) | ~LAND_GEOMETRY.in_arena(last)
        assert bool(ended) or len(rows) == 150
        before = (r.states + r.deltas)[rows[:-1]]
        assert not np.any(LAND_GEOMETRY.in_collision(before) | LAND_GEOMETRY.in_goal(before))
    sub = r.select(np.array([5, 2]))
    assert sub.n_episodes == 2 and set(sub.episode) == {0, 1}
    np.testing.assert_array_equal(sub.states[sub.episode == 0], r.states[r.episode == 5])


def test_sample_starts_with_accept_and_an_empty_set():
    rng = np.random.default_rng(1)
    right = sample_starts(LAND_GEOMETRY, 50, rng, accept=lambda s: s[:, 0] > 0)
    assert np.all(right[:, 0] > 0) and len(right) == 50
    with pytest.raises(ValueError, match="empty or tiny"):
        sample_starts(LAND_GEOMETRY, 10, rng, accept=lambda s: np.zeros(len(s), bool))


def test_split_episodes_is_seeded_disjoint_and_keeps_some_held_out():
    a = cal.split_episodes(10, 0.3, np.random.default_rng(3))
    b = cal.split_episodes(10, 0.3, np.random.default_rng(3))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert len(a[1]) == 3 and not set(a[0]) & set(a[1]) and set(a[0]) | set(a[1]) == set(range(10))
    assert len(cal.split_episodes(2, 0.01, np.random.default_rng(0))[1]) == 1
    with pytest.raises(ValueError):
        cal.split_episodes(1, 0.3, np.random.default_rng(0))


def test_calibrate_gives_every_kind_with_held_out_coverage(tmp_path):
    rng = np.random.default_rng(4)
    starts = sample_starts(LAND_GEOMETRY, 150, rng)
    r = cal.rollout(towards_goal, drift_step, LAND_GEOMETRY, starts, 100)
    model = NominalModel()
    res = cal.calibrate(model, r, rng, alpha=0.1, holdout_fraction=0.3)
    assert set(res.bounds) == set(eb.KINDS)
    assert res.calibration.n_episodes == 105 and res.holdout.n_episodes == 45
    assert len(res.calibration) + len(res.holdout) == len(r)
    for b in res.bounds.values():
        assert b.source == "closed-loop" and b.model_hash == "nominal" and b.n_episodes == 105
        c = b.coverage
        assert c["steps"] == len(res.holdout) and c["episodes"] == 45
        assert 0 <= c["step_coverage"] <= 1 and 0 <= c["episode_coverage"] <= 1 and c["max_ratio"] > 0
        assert c == cal.measure(b, model, res.holdout)
    # the per-episode bound is the larger one: the max over an episode's steps
    assert res.bounds["local_episode"].q >= res.bounds["local"].q
    assert res.bounds["local_episode"].coverage["episode_coverage"] >= 0.8
    path = tmp_path / "error_bound_p.json"
    model.env_id = "SafeLandNav-v0"
    (tmp_path / "model.pt").write_bytes(b"")
    cal.save_result(path, res, model, tmp_path / "model.pt", tmp_path / "p.zip", {"seed": 4})
    payload = json.loads(path.read_text())
    assert payload["source"] == "closed-loop" and payload["policy_file"] == "p.zip"
    assert payload["model_file"] == "model.pt" and payload["model_hash"] == "nominal"
    assert payload["calibration"]["holdout_episodes"] == 45 and payload["calibration"]["seed"] == 4
    back = eb.load(path, "local_episode", model=model)
    assert back == res.bounds["local_episode"] and back.coverage == res.bounds["local_episode"].coverage
    assert cal.bound_file_for("runs/x/policy_ep600.zip") == "error_bound_policy_ep600.json"


def test_local_episode_coverage_over_many_seeds_on_closed_loop_rollouts():
    """Exchangeable episodes (i.i.d. starts, fixed policy and dynamics): mean held-out coverage of whole
    episodes >= 1 - alpha (within the sampling error of the mean over seeds)."""
    alpha = 0.1
    rng = np.random.default_rng(5)
    starts = sample_starts(LAND_GEOMETRY, 2000, rng)
    r = cal.rollout(towards_goal, drift_step, LAND_GEOMETRY, starts, 100)
    model = NominalModel()
    # a noisy residual so that episode scores differ: add a known heteroscedastic noise to the deltas
    noisy = cal.Rollouts(
        r.states,
        r.actions,
        r.deltas + model.sigma(r.states, r.actions) * rng.standard_t(5, r.deltas.shape),
        r.episode,
        r.step,
        r.starts,
    )
    scores = eb.episode_scores(
        eb.normalised_scores(
            model.predict(r.states, r.actions) - noisy.deltas, model.sigma(r.states, r.actions)
        ),
        r.episode,
    )
    n_cal, seeds = 59, 400
    perms = np.argsort(rng.random((seeds, 2000)), axis=1)
    k = eb.conformal_rank(n_cal, alpha)
    q = np.sort(scores[perms[:, :n_cal]], axis=1)[:, k - 1]
    covered = (scores[perms[:, n_cal:]] <= q[:, None]).mean(axis=1)
    se = covered.std() / np.sqrt(seeds)
    assert covered.mean() >= 1 - alpha - 4 * se
    assert covered.mean() <= k / (n_cal + 1) + 4 * se
    res = cal.calibrate(model, noisy.select(np.arange(300)), np.random.default_rng(0), alpha, 0.5)
    assert res.bounds["local_episode"].coverage["episode_coverage"] >= 1 - alpha - 0.1
