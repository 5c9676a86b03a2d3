"""Transition data: collection over the free arena, determinism, .npz files and their checks."""

import numpy as np
import pytest

from safe_nav_envs.geometry import LAND_GEOMETRY
from training.data import TransitionData, collect_policy, collect_random, sample_free_states

ENV = "SafeLandNav-v0"


def test_collect_random_spreads_over_the_free_arena_and_is_deterministic():
    a = collect_random(ENV, 300, seed=3)
    b = collect_random(ENV, 300, seed=3)
    c = collect_random(ENV, 300, seed=4)
    assert len(a) == 300 and a.state_dim == 2 and a.action_dim == 2
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert not np.array_equal(a.states, c.states)
    # starts spread over the arena, far beyond S0 (radius 0.7 around the origin)
    assert np.ptp(a.states[:, 0]) > 6 and np.ptp(a.states[:, 1]) > 5
    assert np.all(LAND_GEOMETRY.sdf_unsafe(a.states) > -0.05)
    assert a.counts["samples"] == 300 and a.counts["episodes"] >= 30
    np.testing.assert_allclose(a.next_states, a.states + a.deltas)
    assert np.all(np.abs(a.deltas) < 0.2)  # one 0.1 s step at speed <= 1 m/s plus drift
    assert np.all((a.actions >= [0, -np.pi]) & (a.actions <= [1, np.pi]))


def test_sample_free_states_avoids_the_inflated_obstacles():
    s = sample_free_states(LAND_GEOMETRY, np.random.default_rng(0), 500, margin=0.05)
    assert s.shape == (500, 2)
    assert np.all(LAND_GEOMETRY.sdf_unsafe(s) > 0.05) and np.all(LAND_GEOMETRY.in_arena(s))


def test_collect_policy_starts_in_s0():
    data = collect_policy(ENV, lambda s: np.tile([1.0, 0.5], (len(s), 1)), 150, seed=0)
    assert len(data) == 150 and data.source == "policy"
    assert np.all(LAND_GEOMETRY.sdf_initial(data.states[:1]) <= 1e-9)
    np.testing.assert_allclose(data.actions, np.tile([1.0, 0.5], (150, 1)))


def test_save_load_round_trip_and_append(tmp_path):
    data = collect_random(ENV, 50, seed=1)
    path = data.save(tmp_path / "data.npz")
    assert path == tmp_path / "data.npz" and [p.name for p in tmp_path.iterdir()] == ["data.npz"]
    back = TransitionData.load(path, env_id=ENV, state_dim=2, action_dim=2)
    np.testing.assert_array_equal(back.deltas, data.deltas)
    assert back.counts == data.counts and back.seed == 1 and back.env_id == ENV
    both = data.append(back)
    assert len(both) == 100 and both.counts["episodes"] == 2 * data.counts["episodes"]


def test_bad_files_and_mismatches_raise(tmp_path):
    data = collect_random(ENV, 20, seed=0)
    path = data.save(tmp_path / "data.npz")
    with pytest.raises(ValueError, match="not 'SafeAerialNav-v0'"):
        TransitionData.load(path, env_id="SafeAerialNav-v0")
    with pytest.raises(ValueError, match="expected 3"):
        TransitionData.load(path, state_dim=3)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="not a readable"):
        TransitionData.load(bad)
    np.savez(tmp_path / "other.npz", states=np.zeros((3, 2)))
    with pytest.raises(ValueError, match="missing array"):
        TransitionData.load(tmp_path / "other.npz")
    ints = tmp_path / "ints.npz"
    np.savez(
        ints,
        states=np.zeros((3, 2), int),
        actions=np.zeros((3, 2)),
        deltas=np.zeros((3, 2)),
        meta=np.array('{"format": "safe-nav-transitions", "env_id": "SafeLandNav-v0", "seed": 0}'),
    )
    with pytest.raises(ValueError, match="dtype"):
        TransitionData.load(ints)
    with pytest.raises(FileNotFoundError):
        TransitionData.load(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="length mismatch"):
        TransitionData(np.zeros((3, 2)), np.zeros((2, 2)), np.zeros((3, 2)), ENV, 0)
    with pytest.raises(ValueError, match="cannot append"):
        data.append(
            TransitionData(np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)), "SafeAerialNav-v0", 0)
        )


def test_env_config_is_recorded_and_old_files_are_of_the_default_configuration(tmp_path):
    import json

    from training.envs import make_env

    data = collect_random(ENV, 20, seed=0)
    assert data.env_config == make_env(ENV).unwrapped.config
    TransitionData.load(data.save(tmp_path / "data.npz"), env_config={})
    with np.load(tmp_path / "data.npz") as z:
        meta = json.loads(str(z["meta"]))
    assert meta["env_config_hash"] == data.config_hash and meta["env_config"] == data.env_config
    old_meta = {k: v for k, v in meta.items() if k not in ("env_config", "env_config_hash")}
    np.savez(tmp_path / "old.npz", states=data.states, actions=data.actions, deltas=data.deltas,
             meta=np.array(json.dumps(old_meta)))
    old = TransitionData.load(tmp_path / "old.npz", env_config={})
    assert old.env_config is None and old.config_hash == data.config_hash
    old.append(data)
    with pytest.raises(ValueError, match="another env configuration"):
        TransitionData.load(tmp_path / "old.npz", env_config={"robot_radius": 0.15})


def test_dubins_states_not_observations_and_free_poses():
    from safe_nav_envs import DUBINS_GEOMETRY

    data = collect_random("SafeDubinsNav-v0", 40, seed=0)
    assert data.states.shape == (40, 3) and data.deltas.shape == (40, 3)
    poses = sample_free_states(DUBINS_GEOMETRY, np.random.default_rng(0), 500)
    assert poses.shape == (500, 3) and np.all(DUBINS_GEOMETRY.sdf_unsafe(poses) > 0)
    assert poses[:, 2].min() < -3.0 and poses[:, 2].max() > 3.0
