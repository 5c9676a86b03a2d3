"""Configuring the SafeNav envs through gym.make keywords: defaults, variants, errors, records."""

import json
import math
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest

import safe_nav_envs
from safe_nav_envs import (
    AERIAL_GEOMETRY,
    LAND_GEOMETRY,
    AerialNavConfig,
    Ball,
    Box,
    Cylinder,
    LandNavConfig,
    aerial_nav,
    check_env_config,
    config_hash,
    env_config,
    land_nav,
    load_env_config,
    make_env,
    save_env_config,
)

# A land variant: one obstacle (as a dict), a box S0, a ball goal, a smaller arena, other dynamics.
LAND_VARIANT = {
    "obstacles": [{"type": "box", "center": [2.0, 2.0], "half_extents": [0.5, 1.0]}],
    "initial_set": Box((0.0, 0.0), (0.4, 0.3)),
    "goal": {"type": "ball", "center": [4.0, 3.5], "radius": 0.4},
    "arena_lo": [-1.0, -1.0],
    "arena_hi": [5.0, 5.0],
    "robot_radius": 0.15,
    "max_episode_steps": 60,
    "friction_patch_center": [2.0, 3.5],
    "friction_patch_width": 0.5,
    "friction_depth": 0.5,
    "drift_speed": 0.08,
}
# An aerial variant: three cylinders, a ball goal, stronger wind, more drag.
AERIAL_VARIANT = {
    "obstacles": [
        Cylinder((2.0, 4.0, 0.0), 0.5, 6.0),
        {"type": "cylinder", "base_center": [4.0, 3.0, 0.0], "radius": 0.4, "height": 3.0},
        {"type": "cylinder", "base_center": [1.0, 2.0, 0.0], "radius": 0.3, "height": 5.0},
    ],
    "goal": Ball((3.8, 4.5, 4.5), 0.5),
    "wind_speed": 0.2,
    "wind_scale_height": 1.0,
    "wind_direction": [0.0, 1.0],
    "drag": 0.3,
    "max_episode_steps": 120,
}
# A Dubins variant: the land parameters and an S0 heading arc across theta = pi.
DUBINS_VARIANT = {
    "obstacles": [{"type": "box", "center": [2.0, 2.0], "half_extents": [0.5, 1.0]}],
    "initial_heading": [2.5, 3.5],
    "drift_speed": 0.1,
    "arena_hi": [5.0, 5.0],
    "goal": {"type": "box", "center": [4.0, 4.0], "half_extents": [0.3, 0.3]},
    "max_episode_steps": 50,
}
VARIANTS = [("SafeLandNav-v0", LAND_VARIANT), ("SafeAerialNav-v0", AERIAL_VARIANT)]
ALL_VARIANTS = [*VARIANTS, ("SafeDubinsNav-v0", DUBINS_VARIANT)]
WHITELIST = [r"symmetric and normalized"]


def _unexpected(records):
    return [str(r.message) for r in records if not any(re.search(p, str(r.message)) for p in WHITELIST)]


# ---------------------------------------------------------------- the defaults are today's envs
@pytest.mark.parametrize(
    ("env_id", "constant", "cls"),
    [
        ("SafeLandNav-v0", LAND_GEOMETRY, LandNavConfig),
        ("SafeAerialNav-v0", AERIAL_GEOMETRY, AerialNavConfig),
    ],
)
def test_defaults_are_the_paper_geometry(env_id, constant, cls):
    env = gym.make(env_id)
    assert env.unwrapped.geometry is constant  # the very constant, not just an equal copy
    assert cls().geometry() is constant
    assert env.unwrapped.config == cls().to_dict() == env_config(env_id)
    assert env.spec.max_episode_steps == 100
    json.dumps(env.unwrapped.config)  # JSON-safe


def test_default_dynamics_parameters_are_the_module_constants():
    c = LandNavConfig()
    assert c.friction_patch_center == land_nav.FRICTION_PATCH_CENTER == (3.0, 3.3)
    assert (c.friction_patch_width, c.friction_depth, c.drift_speed) == (0.7, 0.35, 0.04)
    a = AerialNavConfig()
    assert (a.wind_speed, a.wind_scale_height, a.wind_direction, a.drag) == (0.08, 2.0, (0.8, -0.6), 0.1)


# A seeded rollout recorded with the envs before they were configurable (commit 0b1a824): full speed,
# heading 0.6 rad, from reset(seed=5); the land one ends in a pymunk contact with obstacle 1.
SEEDED = {
    "SafeLandNav-v0": (
        39,
        [
            [-0.2602796518729266, -0.42984186363307814],
            [-0.17695489968358508, -0.3697866274313958],
            [2.9108604175451687, 1.7781048701941558],
        ],
        18.511204795905364,
    ),
    "SafeAerialNav-v0": (
        41,
        [
            [0.3050029237453802, 0.30794078973649375, 0.257662780521071],
            [0.3473969439192849, 0.3358346252876027, 0.18311768909953752],
            [2.156022197403075, 1.4987441863126603, 0.2502846455746553],
        ],
        14.000176123156844,
    ),
}


@pytest.mark.parametrize("env_id", list(SEEDED))
@pytest.mark.parametrize("how", ["default", "explicit"])
def test_seeded_trajectory_is_unchanged(env_id, how):
    kwargs = {} if how == "default" else env_config(env_id)  # every default spelt out
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(12)
    env.reset(seed=5)
    states, total = [env.unwrapped.state.copy()], 0.0
    for _ in range(40):
        a = rng.uniform(env.action_space.low, env.action_space.high)
        a[0], a[1] = 1.0, 0.6
        _, r, terminated, _, _ = env.step(a)
        states.append(env.unwrapped.state.copy())
        total += r
        if terminated:
            break
    length, picked, ret = SEEDED[env_id]
    assert len(states) == length
    np.testing.assert_allclose(np.array(states)[[0, 1, -1]], picked, atol=1e-12, rtol=0)
    assert total == pytest.approx(ret, abs=1e-9)


# ---------------------------------------------------------------- configured variants
@pytest.mark.parametrize(("env_id", "variant"), VARIANTS, ids=["land", "aerial"])
def test_geometry_reflects_the_configuration(env_id, variant):
    env = gym.make(env_id, **variant)
    g = env.unwrapped.geometry
    for name in ("initial_set", "goal", "arena_lo", "arena_hi", "robot_radius", "max_episode_steps"):
        if name in variant:
            want = variant[name]
            if isinstance(want, dict):
                want = safe_nav_envs.config.shape_from_dict(want)
            got = getattr(g, name)
            assert got == (tuple(want) if isinstance(want, list) else want), name
    assert len(g.obstacles) == len(variant["obstacles"])
    assert env.spec.max_episode_steps == variant["max_episode_steps"] == g.max_episode_steps
    # the config dict rebuilds the same env, and shapes given as classes or as dicts are the same
    again = gym.make(env_id, **env.unwrapped.config)
    assert again.unwrapped.config == env.unwrapped.config and again.unwrapped.geometry == g
    assert again.spec.max_episode_steps == g.max_episode_steps
    rebuilt = gym.make(env.spec)  # Gymnasium's own re-creation
    assert rebuilt.unwrapped.config == env.unwrapped.config
    assert rebuilt.spec.max_episode_steps == g.max_episode_steps
    # starts lie in the configured S0
    starts = np.array([env.reset(seed=i)[0] for i in range(30)], dtype=np.float64)
    assert (g.sdf_initial(starts) <= 1e-6).all()


@pytest.mark.parametrize(("env_id", "variant"), ALL_VARIANTS, ids=["land", "aerial", "dubins"])
def test_checkers_pass_on_configured_variants(env_id, variant):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings(record=True) as records:
        warnings.simplefilter("always")
        gym_check(gym.make(env_id, **variant).unwrapped)
        sb3_check(gym.make(env_id, **variant).unwrapped, warn=True)
    assert _unexpected(records) == []


@pytest.mark.parametrize(("env_id", "variant"), ALL_VARIANTS, ids=["land", "aerial", "dubins"])
def test_configured_variants_are_deterministic(env_id, variant):
    def run(seed):
        env = gym.make(env_id, **variant)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(25):
            obs, r, terminated, truncated, info = env.step(env.action_space.sample())
            out.append(obs)
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_time_limit_keyword_reaches_the_env():
    env = gym.make("SafeLandNav-v0", max_episode_steps=7)
    assert env.unwrapped.geometry.max_episode_steps == 7 and env.unwrapped.config["max_episode_steps"] == 7
    env.reset(options={"initial_state": [0.2, -0.3]})
    flags = [env.step(np.zeros(2))[3] for _ in range(7)]
    assert flags == [False] * 6 + [True]
    envs = gym.make_vec("SafeAerialNav-v0", num_envs=2, max_episode_steps=5)
    assert envs.envs[0].unwrapped.geometry.max_episode_steps == 5
    direct = land_nav.SafeLandNavEnv(max_episode_steps=9)  # the class itself takes it too
    assert direct.geometry.max_episode_steps == 9


def test_land_dynamics_parameters():
    rng = np.random.default_rng(0)
    s = rng.uniform([-1.0, -1.0], [7.0, 6.0], size=(300, 2))
    a = np.stack([rng.uniform(0, 1, 300), rng.uniform(-np.pi, np.pi, 300)], axis=-1)
    still = gym.make("SafeLandNav-v0", friction_depth=0.0, drift_speed=0.0).unwrapped
    kinematic = s + 0.1 * a[:, :1] * np.stack([np.cos(a[:, 1]), np.sin(a[:, 1])], axis=-1)
    np.testing.assert_allclose(still.true_step(s, a), kinematic, atol=1e-15)
    env = gym.make("SafeLandNav-v0", **LAND_VARIANT).unwrapped
    cfg = env.nav_config
    assert land_nav.friction(np.array(cfg.friction_patch_center), cfg) == pytest.approx(0.5)
    assert np.abs(land_nav.drift(s, cfg)).max() == pytest.approx(0.08, abs=1e-3)
    assert not np.allclose(env.true_step(s, a), land_nav.true_step(s, a))  # the defaults differ
    # the configured true_step is the configured pymunk step in free space
    free = s[(env.geometry.sdf_unsafe(s) > 0.3) & env.geometry.in_arena(s)][:60]
    for x, u in zip(free, a, strict=False):
        env.reset(options={"initial_state": x})
        env.step(u)
        np.testing.assert_allclose(env.state, env.true_step(x, u), atol=1e-6, rtol=0)


def test_aerial_dynamics_parameters():
    rng = np.random.default_rng(1)
    s = rng.uniform([-1.0, -1.0, 0.5], [5.0, 5.0, 6.5], size=(300, 3))
    a = np.stack([rng.uniform(0, 1, 300), rng.uniform(-np.pi, np.pi, 300), rng.uniform(-1.5, 1.5, 300)], -1)
    calm = gym.make("SafeAerialNav-v0", wind_speed=0.0, drag=0.0).unwrapped
    v, psi, phi = a.T
    nominal = s + 0.1 * v[:, None] * np.stack(
        [np.cos(phi) * np.cos(psi), np.cos(phi) * np.sin(psi), np.sin(phi)], -1
    )
    np.testing.assert_allclose(calm.true_step(s, a), nominal, atol=1e-15)
    env = gym.make("SafeAerialNav-v0", **AERIAL_VARIANT).unwrapped
    w = aerial_nav.wind(np.array([50.0]), env.nav_config)
    np.testing.assert_allclose(w, [[0.0, 0.2, 0.0]], atol=1e-12)
    assert aerial_nav.drag_factor(np.array(1.0), env.nav_config) == pytest.approx(0.7)
    env.reset(options={"initial_state": [0.0, 0.0, 1.0]})
    u = np.array([0.5, 0.3, 0.1])
    expected = env.true_step(env.state, u)
    env.step(u)
    np.testing.assert_array_equal(env.state, expected)


# ---------------------------------------------------------------- invalid configurations
BAD = [
    # S0 / goal overlapping an obstacle inflated by the robot radius (not the box itself: 0.05 m away)
    (
        "SafeLandNav-v0",
        {"initial_set": {"type": "ball", "center": [1.5, 3.3], "radius": 0.65}},
        r"initial_set: S0 overlaps obstacles\[0\] inflated by the robot radius",
    ),
    ("SafeLandNav-v0", {"goal": Ball((4.0, 3.0), 0.45)}, r"goal: the goal overlaps obstacles\[1\] inflated"),
    (
        "SafeLandNav-v0",
        {"robot_radius": 1.8},
        r"goal: the goal overlaps obstacles\[1\] inflated by the robot radius 1.8",
    ),
    (
        "SafeAerialNav-v0",
        {"initial_set": Box((1.3, 4.0, 0.5), (0.25, 0.25, 0.5))},
        r"S0 overlaps obstacles\[0\]",
    ),
    ("SafeAerialNav-v0", {"goal": Ball((4.0, 3.0, 6.5), 0.45)}, r"goal overlaps obstacles\[1\]"),
    # S0 (or the goal) outside the arena
    ("SafeLandNav-v0", {"initial_set": Ball((-1.2, 0.0), 0.7)}, r"initial_set: S0 .* not inside the arena"),
    ("SafeLandNav-v0", {"arena_lo": [-0.5, -0.5]}, r"not inside the arena"),
    (
        "SafeAerialNav-v0",
        {"goal": Box((3.8, 4.5, 6.8), (0.5, 0.5, 0.5))},
        r"goal: the goal .* not inside the arena",
    ),
    # negative (or zero) sizes
    ("SafeLandNav-v0", {"robot_radius": -0.1}, r"robot_radius must be positive"),
    (
        "SafeLandNav-v0",
        {"obstacles": [{"type": "box", "center": [2, 2], "half_extents": [-1, 1]}]},
        r"obstacles\[0\]: Box half_extents must be positive",
    ),
    (
        "SafeLandNav-v0",
        {"initial_set": {"type": "ball", "center": [0, 0], "radius": -0.5}},
        r"initial_set.radius must be positive",
    ),
    ("SafeLandNav-v0", {"friction_patch_width": -1.0}, r"friction_patch_width must be positive"),
    (
        "SafeAerialNav-v0",
        {"obstacles": [Cylinder((2.0, 4.0, 0.0), 0.5, -6.0)]},
        r"obstacles\[0\].height must be positive",
    ),
    ("SafeAerialNav-v0", {"wind_scale_height": 0.0}, r"wind_scale_height must be positive"),
    ("SafeLandNav-v0", {"arena_hi": [-2.0, 6.5]}, r"arena_lo must lie below arena_hi"),
    # NaN and infinity
    ("SafeLandNav-v0", {"robot_radius": math.nan}, r"robot_radius must be finite"),
    (
        "SafeLandNav-v0",
        {"obstacles": [Box((math.nan, 2.0), (1.0, 1.0))]},
        r"obstacles\[0\].center\[0\] must be finite",
    ),
    ("SafeLandNav-v0", {"friction_depth": math.nan}, r"friction_depth must be finite"),
    ("SafeLandNav-v0", {"arena_hi": [math.inf, 6.5]}, r"arena_hi must be finite"),
    ("SafeAerialNav-v0", {"wind_direction": [math.nan, 0.0]}, r"wind_direction must be finite"),
    (
        "SafeAerialNav-v0",
        {"goal": {"type": "box", "center": [3.8, 4.5, 4.5], "half_extents": [0.5, math.nan, 0.5]}},
        r"goal.half_extents\[1\] must be finite",
    ),
    # out-of-range dynamics parameters
    ("SafeLandNav-v0", {"friction_depth": 1.0}, r"friction_depth must lie in \[0, 1\)"),
    ("SafeLandNav-v0", {"drift_speed": -0.01}, r"drift_speed must be non-negative"),
    ("SafeAerialNav-v0", {"drag": 0.8}, r"drag must lie in \[0, 0.5\]"),
    ("SafeAerialNav-v0", {"wind_speed": -1.0}, r"wind_speed must be non-negative"),
    # wrong types, dimensions and keys
    ("SafeLandNav-v0", {"obstacles": [Cylinder((2.0, 4.0, 0.0), 0.5, 6.0)]}, r"obstacles\[0\] must be a Box"),
    (
        "SafeAerialNav-v0",
        {"obstacles": [Box((2.0, 4.0, 3.0), (0.5, 0.5, 3.0))]},
        r"obstacles\[0\] must be a Cylinder",
    ),
    ("SafeLandNav-v0", {"goal": Ball((6.0, 4.5, 1.0), 0.5)}, r"goal must be 2-D"),
    ("SafeLandNav-v0", {"obstacles": []}, r"obstacles must hold at least one"),
    ("SafeLandNav-v0", {"obstacles": [{"type": "triangle"}]}, r"obstacles\[0\]: 'type' must be one of"),
    (
        "SafeLandNav-v0",
        {"goal": {"type": "ball", "center": [6, 4.5]}},
        r"goal \(ball\): needs exactly the fields",
    ),
    ("SafeLandNav-v0", {"arena_lo": [0.0]}, r"arena_lo must have 2 entries"),
    ("SafeLandNav-v0", {"robot_radius": "big"}, r"robot_radius must be a number"),
    ("SafeLandNav-v0", {"max_episode_steps": 0}, r"max_episode_steps must be at least 1"),
    ("SafeLandNav-v0", {"max_episode_steps": 10.5}, r"max_episode_steps must be an integer"),
    ("SafeLandNav-v0", {"wind_speed": 0.1}, r"unknown SafeLandNav-v0 parameter\(s\) \['wind_speed'\]"),
    ("SafeAerialNav-v0", {"arena_lo": [-1.5, -1.5, 0.5]}, r"arena_lo\[2\] must be 0.0"),
]


@pytest.mark.parametrize(
    ("env_id", "kwargs", "match"), BAD, ids=[f"{e[:-7]}-{'-'.join(k)}-{i}" for i, (e, k, _) in enumerate(BAD)]
)
def test_invalid_configuration_raises(env_id, kwargs, match):
    cls = {"SafeLandNav-v0": land_nav.SafeLandNavEnv, "SafeAerialNav-v0": aerial_nav.SafeAerialNavEnv}[env_id]
    with pytest.raises(ValueError, match=match):
        cls(**kwargs)
    with pytest.raises(ValueError, match=match):
        env_config(env_id, kwargs)
    if kwargs.get("max_episode_steps", 1) >= 1 and not isinstance(kwargs.get("max_episode_steps"), float):
        with pytest.raises(ValueError, match=match):
            gym.make(env_id, **kwargs)


# ---------------------------------------------------------------- records, files and the CLI
def test_save_load_and_check_the_env_config(tmp_path):
    env = gym.make("SafeLandNav-v0", **LAND_VARIANT)
    record = save_env_config(tmp_path / "env_config.json", "SafeLandNav-v0", env.unwrapped.nav_config)
    assert record["config"] == env.unwrapped.config
    env_id, config = load_env_config(tmp_path / "env_config.json")
    assert env_id == "SafeLandNav-v0" and config == env.unwrapped.config
    check_env_config(record, env)  # the env it was made for: no error
    check_env_config(config, env.unwrapped)
    with pytest.raises(
        ValueError, match=r"another configuration of SafeLandNav-v0: \['arena_hi', 'arena_lo'"
    ):
        check_env_config(record, gym.make("SafeLandNav-v0"))
    with pytest.raises(ValueError, match="made for 'SafeLandNav-v0', not 'SafeAerialNav-v0'"):
        check_env_config(record, gym.make("SafeAerialNav-v0"))
    with pytest.raises(ValueError, match="not 'SafeAerialNav-v0'"):
        load_env_config(tmp_path / "env_config.json", "SafeAerialNav-v0")
    # a plain, partial parameter file
    (tmp_path / "partial.json").write_text(json.dumps({"robot_radius": 0.2}))
    assert load_env_config(tmp_path / "partial.json") == (None, {"robot_radius": 0.2})
    env_id, full = load_env_config(tmp_path / "partial.json", "SafeAerialNav-v0")
    assert full == env_config("SafeAerialNav-v0", robot_radius=0.2)
    (tmp_path / "bad.json").write_text(json.dumps({"robot_radius": -1}))
    with pytest.raises(ValueError, match=r"bad.json: robot_radius must be positive"):
        load_env_config(tmp_path / "bad.json", "SafeLandNav-v0")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="JSON object"):
        load_env_config(tmp_path / "list.json")
    # the fingerprint: the same for the same env however it is spelt, different otherwise
    h = config_hash("SafeLandNav-v0", LAND_VARIANT)
    assert (
        h == config_hash("SafeLandNav-v0", config) == config_hash("SafeLandNav-v0", env.unwrapped.nav_config)
    )
    assert len(h) == 16 and config_hash("SafeLandNav-v0") == config_hash(
        "SafeLandNav-v0", env_config("SafeLandNav-v0")
    )
    assert h != config_hash("SafeLandNav-v0") != config_hash("SafeDubinsNav-v0")
    made = make_env("SafeLandNav-v0", config, render_mode="rgb_array", robot_radius=0.12)
    assert made.unwrapped.geometry.robot_radius == 0.12 and made.unwrapped.render_mode == "rgb_array"


def test_cli_rollout_with_env_config(tmp_path, capsys, cli_error):
    from safe_nav.cli import main

    path = tmp_path / "cfg.json"
    path.write_text(
        json.dumps({"max_episode_steps": 5, "initial_set": {"type": "ball", "center": [0, 0], "radius": 0.3}})
    )
    out = tmp_path / "ep.png"
    assert main(["envs", "--rollout", "SafeLandNav-v0", "--env-config", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert re.search(r"SafeLandNav-v0 seed 0: [1-5] steps", printed) and out.is_file()
    assert main(["envs", "--rollout", "SafeLandNav-v0", "--env-config", str(path), "--show-config"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["max_episode_steps"] == 5 and shown["initial_set"]["radius"] == 0.3
    path.write_text(json.dumps({"robot_radius": "x"}))
    cli_error(["envs", "--rollout", "SafeLandNav-v0", "--env-config", str(path)],
              "robot_radius must be a number")


def test_angle_action_dims_and_names():
    land, aerial = gym.make("SafeLandNav-v0").unwrapped, gym.make("SafeAerialNav-v0").unwrapped
    assert land.action_names == ("v", "psi") and land.angle_action_dims == (1,)
    assert aerial.action_names == ("v", "psi", "phi") and aerial.angle_action_dims == (1, 2)
