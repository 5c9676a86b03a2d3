"""The maximal safe set S*: closed forms on a wall, a brute-force dynamic programme, files, coverage."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import safe_nav_envs  # noqa: F401  (registers the envs)
from safe_nav_envs.geometry import Ball, Box, NavGeometry
from tests.helpers import KinematicModel, heading
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.maximal_safe_set import SafeSetReport, action_lattice, coverage, coverage_details, safe_set
from verifier.verification import verify

RADIUS = 0.1
WALL_X = 1.0  # the wall's face: C = {x >= WALL_X - RADIUS} over the whole arena
HORIZON = 1.0

# A wall: the box x in [1, 5], |y| <= 5, beyond the arena x in [-2, 2], |y| <= 1: l_C = 0.9 - x on the grid.
WALL = NavGeometry(
    name="Wall-v0", state_names=("x", "y"), arena_lo=(-2.0, -1.0), arena_hi=(2.0, 1.0),
    initial_set=Ball((-1.0, 0.0), 0.3), goal=Ball((-1.8, 0.0), 0.1),
    obstacles=(Box.from_size((3.0, 0.0), (4.0, 10.0)),), robot_radius=RADIUS, dt=0.1, max_episode_steps=10,
)


class ToyEnv:
    """What safe_set reads of an env: geometry, the action box [0, vmax] x [-pi, pi] and its processing."""

    action_names = ("v", "psi")
    angle_action_dims = (1,)

    def __init__(self, geometry: NavGeometry = WALL, vmax: float = 1.0) -> None:
        self.geometry = geometry
        low, high = np.array([0.0, -np.pi], np.float32), np.array([vmax, np.pi], np.float32)
        self.action_space = spaces.Box(low, high)
        self.unwrapped = self

    def process_actions(self, actions: np.ndarray) -> np.ndarray:
        return np.clip(actions, self.action_space.low.astype(float), self.action_space.high.astype(float))


class DriftModel:
    """Delta s = dt (v cos psi + w, v sin psi): a unicycle-free single integrator with a drift w towards
    the wall."""

    dt = 0.1

    def __init__(self, w: float = 0.0) -> None:
        self.w = w

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        v, psi = actions[:, 0], actions[:, 1]
        return self.dt * np.stack([v * np.cos(psi) + self.w, v * np.sin(psi)], axis=-1)


GRID = Grid.from_bounds(lo=(-2.0, -1.0), hi=(2.0, 1.0), shape=(81, 21))
INTERIOR = (slice(4, -8), slice(3, -3))  # away from the grid's edges (ghost-cell extrapolation)


def l_wall(x: np.ndarray) -> np.ndarray:
    return WALL_X - RADIUS - x


def solve(model, bound, actions=None, vmax=1.0, grid=GRID, horizon=HORIZON) -> SafeSetReport:
    return safe_set(ToyEnv(vmax=vmax), model, bound, actions=actions, grid=grid, horizon=horizon)


def test_default_lattice_counts_standing_still_once() -> None:
    land = action_lattice(gym.make("SafeLandNav-v0"))
    assert land.shape == (33, 2)
    assert (land[:, 0] == 0).sum() == 1
    assert set(np.round(land[:, 0], 6)) == {0.0, 0.5, 1.0}
    assert len(np.unique(np.round(land[land[:, 0] > 0, 1], 6))) == 16
    aerial = action_lattice(gym.make("SafeAerialNav-v0"))
    assert aerial.shape == (2 * 16 * 3 + 1, 3)
    np.testing.assert_allclose(sorted(set(np.round(aerial[aerial[:, 0] > 0, 2], 9))),
                               [-np.pi / 4, 0.0, np.pi / 4])
    dubins = action_lattice(gym.make("SafeDubinsNav-v0"))  # no angle action: 3 speeds x 3 turn rates
    assert dubins.shape == (9, 2)


def test_wall_without_disturbance_everything_outside_c_is_safe() -> None:
    # speed {0, 1} x 16 headings, d = 0: stopping is always possible, so S* = complement of C, V* = l_C
    acts = action_lattice(ToyEnv(), speeds=2)
    rep = solve(DriftModel(), (0.0, 0.0), actions=acts)
    x = GRID.points[..., 0]
    np.testing.assert_allclose(rep.v_star[INTERIOR], l_wall(x)[INTERIOR], atol=1e-5)
    np.testing.assert_array_equal(rep.safe_mask(), l_wall(x) > 0)


def test_stop_only_loses_the_disturbance_distance() -> None:
    # the one action v = 0, a box disturbance delta = d/dt: the wall comes delta T closer, V* = l_C - delta T
    d = 0.02
    rep = solve(DriftModel(), (d, d), actions=np.array([[0.0, 0.0]]))
    delta = d / DriftModel.dt
    x = GRID.points[..., 0]
    np.testing.assert_allclose(rep.v_star[INTERIOR], (l_wall(x) - delta * HORIZON)[INTERIOR], atol=2e-3)
    assert rep.disturbance == pytest.approx([delta, delta])


def test_weak_control_against_a_drift_flees_at_its_best() -> None:
    # drift w = 0.5 towards the wall, speed at most 0.4: the best action flees (psi = -pi), net approach
    # rate w - vmax + delta, so V* = l_C - (w - vmax + delta) T, and the best index is the fleeing action
    d, w, vmax = 0.01, 0.5, 0.4
    rep = solve(DriftModel(w), (d, d), vmax=vmax)
    delta = d / DriftModel.dt
    x = GRID.points[..., 0]
    expect = l_wall(x) - (w - vmax + delta) * HORIZON
    np.testing.assert_allclose(rep.v_star[INTERIOR], expect[INTERIOR], atol=3e-3)
    best = rep.action_array[rep.control_index[INTERIOR]]
    away = (l_wall(x) > 0.3)[INTERIOR]
    np.testing.assert_allclose(best[away][:, 0], vmax, atol=1e-6)
    np.testing.assert_allclose(np.cos(best[away][:, 1]), -1.0, atol=1e-6)


def test_strong_control_outruns_the_drift() -> None:
    # speed 1 > drift 0.5 + delta: fleeing keeps the distance, V* = l_C
    rep = solve(DriftModel(0.5), (0.01, 0.01))
    x = GRID.points[..., 0]
    np.testing.assert_allclose(rep.v_star[INTERIOR], l_wall(x)[INTERIOR], atol=2e-3)


def brute_force_dp(grid: Grid, geometry: NavGeometry, model, actions, d, horizon, h) -> np.ndarray:
    """Discrete-time dynamic programming over the action set, disturbance at the box corners:
    V_{j+1}(s) = min(l_C(s), max_k min_e V_j(s + h (F_k(s) + e))), V_0 = l_C, multilinear interpolation."""
    pts = grid.points.reshape(-1, grid.ndim)
    l_c = geometry.sdf_unsafe(pts)
    v = l_c.copy()
    fields = [model.predict(pts, np.tile(a, (len(pts), 1))) / model.dt for a in actions]
    delta = np.asarray(d) / model.dt
    corners = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * delta
    for _ in range(int(round(horizon / h))):
        best = np.full(len(pts), -np.inf)
        for f in fields:
            worst = np.min([grid.interpolate(v.reshape(grid.shape), pts + h * (f + e)) for e in corners],
                           axis=0)
            best = np.maximum(best, worst)
        v = np.minimum(l_c, best)
    return v.reshape(grid.shape)


class SwirlModel:
    """Delta s = dt (0.3 v (cos psi, sin psi) + 1.0 (-y, x) / (1 + |s|)): a weak control against a swirl."""

    dt = 0.1

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        v, psi = actions[:, 0], actions[:, 1]
        r = 1.0 + np.linalg.norm(states, axis=1)
        swirl = 1.0 * np.stack([-states[:, 1], states[:, 0]], axis=-1) / r[:, None]
        return self.dt * (0.3 * v[:, None] * np.stack([np.cos(psi), np.sin(psi)], axis=-1) + swirl)


BLOCK = NavGeometry(
    name="Block-v0", state_names=("x", "y"), arena_lo=(-2.0, -2.0), arena_hi=(2.0, 2.0),
    initial_set=Ball((-1.2, -1.2), 0.3), goal=Ball((1.5, 1.5), 0.2),
    obstacles=(Box.from_size((0.0, 1.0), (0.8, 0.6)),), robot_radius=0.05, dt=0.1, max_episode_steps=10,
)


def test_matches_a_brute_force_dynamic_programme() -> None:
    grid = Grid.from_bounds(lo=(-2.0, -2.0), hi=(2.0, 2.0), shape=(41, 41))
    env = ToyEnv(BLOCK)
    acts = action_lattice(env, speeds=2, headings=8)
    d = (0.01, 0.01)
    rep = safe_set(env, SwirlModel(), d, actions=acts, grid=grid, horizon=HORIZON,
                   solver=SolverSettings(scheme="weno5"))
    v_dp = brute_force_dp(grid, BLOCK, SwirlModel(), acts, d, HORIZON, h=0.02)
    cell = float(np.max(grid.spacing))
    away = np.abs(v_dp) > 2 * cell
    inner = np.zeros(grid.shape, bool)
    inner[3:-3, 3:-3] = True
    agree = rep.safe_mask() == (v_dp > 0)
    assert agree[away & inner].all()
    assert agree.mean() > 0.95
    outside_c = BLOCK.sdf_unsafe(grid.points) > 0
    assert (outside_c & ~rep.safe_mask()).sum() > 10  # the swirl sweeps states into C: S* is smaller


def test_save_load_roundtrip_and_validation(tmp_path) -> None:
    rep = solve(DriftModel(0.5), (0.01, 0.01), vmax=0.4)
    path = rep.save(tmp_path / "safe_set.json")
    back = SafeSetReport.load(path)
    assert back.to_dict() == rep.to_dict()
    np.testing.assert_array_equal(back.v_star, rep.v_star)
    np.testing.assert_array_equal(back.control_index, rep.control_index)
    probe = np.array([[0.0, 0.0], [-1.5, 0.5]])
    np.testing.assert_array_equal(back.best_action(probe), rep.best_action(probe))
    # a corrupt index, a missing array, a wrong version and a bad field are refused, naming the file
    values = dict(rep.values)
    np.savez(tmp_path / "bad.npz", **{**values, "control_index": values["control_index"] + 10_000})
    (tmp_path / "bad.json").write_text(json.dumps(rep.to_dict()))
    with pytest.raises(ValueError, match="control_index"):
        SafeSetReport.load(tmp_path / "bad.json")
    np.savez(tmp_path / "bad.npz", **{k: v for k, v in values.items() if k != "v_star"})
    with pytest.raises(ValueError, match="v_star"):
        SafeSetReport.load(tmp_path / "bad.json")
    for change, match in (({"report_version": 99}, "version"), ({"s0_fraction": 2.0}, "s0_fraction"),
                          ({"actions": "x"}, "actions"), ({"grid_shape": [3]}, "inconsistent")):
        (tmp_path / "bad.json").write_text(json.dumps({**rep.to_dict(), **change}))
        with pytest.raises(ValueError, match=match):
            SafeSetReport.load(tmp_path / "bad.json")
    np.savez(tmp_path / "obj.npz", v_star=np.array([object()] * 3, dtype=object))
    (tmp_path / "obj.json").write_text(json.dumps(rep.to_dict()))
    with pytest.raises(ValueError, match="obj.npz"):
        SafeSetReport.load(tmp_path / "obj.json")


@pytest.fixture(scope="module")
def land():
    env = gym.make("SafeLandNav-v0")
    star = safe_set(env, KinematicModel(), (0.005, 0.005), grid=61, horizon=5.0)
    report = verify(env, KinematicModel(), heading(0.0), (0.005, 0.005), grid=61, horizon=5.0,
                    with_true_dynamics=False)
    return env, star, report


def test_land_fingerprints_and_s0(land) -> None:
    env, star, _ = land
    assert set(star.fingerprints) >= {"env", "env_config", "model", "bound"}
    assert star.s0_fraction == 1.0  # full speed against a 5 cm/s error: every start of S0 can be saved
    assert star.s0_nodes > 0 and star.s_star_s0_nodes == star.s0_nodes
    assert len(star.actions) == 33


def test_coverage_of_a_controller(land) -> None:
    env, star, report = land
    cov = coverage(report, star)
    assert 0.0 < cov < 1.0  # the eastward controller is unsafe from part of S0
    details = coverage_details(report, star)
    assert details["outside"] == 0  # S_safe(pi) lies inside S*
    assert cov == pytest.approx(report.safe_fraction * report.s0_measure / star.s_star_s0_measure, rel=1e-9)


def test_coverage_refuses_mismatches(land) -> None:
    env, star, report = land
    other_grid = safe_set(env, KinematicModel(), (0.005, 0.005), grid=41, horizon=5.0)
    with pytest.raises(ValueError, match="different grids"):
        coverage(report, other_grid)
    other_bound = safe_set(env, KinematicModel(), (0.01, 0.01), grid=61, horizon=5.0)
    with pytest.raises(ValueError, match="bound"):
        coverage(report, other_bound)
    assert 0.0 <= coverage(report, other_bound, check_bound=False) <= 1.0

    class Slow(KinematicModel):
        def predict(self, states, actions):
            return 0.5 * super().predict(states, actions)

    other_model = safe_set(env, Slow(), (0.005, 0.005), grid=61, horizon=5.0)
    with pytest.raises(ValueError, match="model"):
        coverage(report, other_model)


class StepBound:
    """A local bound: d(s, a) = 0.005 per step left of x = 0, 0.015 right of it (an envelope d = 0.015)."""

    kind = "local"
    is_local = True
    d = (0.015, 0.015)

    def at(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return np.where(states[:, :1] >= 0.0, 0.015, 0.005) * np.ones_like(states)


def test_per_node_bound_from_at() -> None:
    # stop only, delta(s) = d(s)/dt: the disturbance pushes at 0.05 m/s for x < 0 and 0.15 m/s for x >= 0,
    # so V* = l_C(x + 0.05 T) from x <= -0.2 (never reaching x = 0 in T = 1) and l_C(x + 0.15 T) from x >= 0
    rep = solve(DriftModel(), StepBound(), actions=np.array([[0.0, 0.0]]))
    assert rep.per_node_disturbance and rep.bound_kind == "local"
    assert rep.disturbance == pytest.approx([0.15, 0.15])
    x = GRID.points[..., 0]
    left, right = (x <= -0.2) & (x >= -1.8), (x >= 0.05) & (x <= 1.5)
    np.testing.assert_allclose(rep.v_star[left], l_wall(x + 0.05)[left], atol=3e-3)
    np.testing.assert_allclose(rep.v_star[right], l_wall(x + 0.15)[right], atol=3e-3)


def test_cli_safe_set_writes_the_report_and_figures(tmp_path, capsys) -> None:
    from safe_nav.cli import main
    from training.error_bound import load as load_bound
    from training.model import LearnedModel

    run = tmp_path / "run"
    assert main(["train-model", "--env", "SafeLandNav-v0", "--samples", "200", "--out", str(run), "--hidden",
                 "16", "--ensemble", "1", "--no-progress"]) == 0
    model = LearnedModel.load(run / "model.pt")
    env = gym.make("SafeLandNav-v0")
    report = verify(env, model, heading(0.0), load_bound(run / "error_bound.json"), grid=31, horizon=1.0,
                    with_true_dynamics=False)
    report.save(tmp_path / "report.json")
    capsys.readouterr()
    assert main(["safe-set", "--run", str(run), "--horizon", "1.0", "--report",
                 str(tmp_path / "report.json")]) == 0
    out = capsys.readouterr().out
    assert "S* n S0 share of S0" in out and "coverage of S_safe(pi)" in out
    star = SafeSetReport.load(run / "safe_set" / "safe_set.json")
    assert star.grid_shape == [31, 31]  # the report's grid
    assert star.env_id == "SafeLandNav-v0" and star.bound_kind == "3sigma"
    assert (run / "safe_set" / "value.png").is_file() and (run / "safe_set" / "safe_sets_s0.png").is_file()
    assert 0.0 <= coverage(report, star) <= 1.0


def test_aerial_safe_set_and_its_figure(tmp_path) -> None:
    from training.analytic import NominalModel
    from verifier.safe_set_plots import write_safe_set_figures

    env = gym.make("SafeAerialNav-v0")
    rep = safe_set(env, NominalModel(env_id="SafeAerialNav-v0"), (0.005, 0.005, 0.005), grid=17, horizon=1.0)
    assert len(rep.actions) == 97 and rep.grid_lo[2] == 0.0  # the grid starts at the ground
    assert rep.s0_fraction == 1.0 and 0.0 < rep.s_star_fraction < 1.0
    (path,) = write_safe_set_figures(rep, env.unwrapped.geometry, tmp_path)
    assert path.name == "s_star_3d.png" and path.stat().st_size > 0


def test_dubins_heading_is_a_periodic_axis(tmp_path) -> None:
    from training.analytic import NominalModel
    from verifier.shield import SafetyShield

    env = gym.make("SafeDubinsNav-v0")
    model = NominalModel(env_id="SafeDubinsNav-v0")
    rep = safe_set(env, model, (0.01, 0.01, 0.01), grid=(31, 31, 12), horizon=1.0)
    assert rep.periodic_dims == [2] and rep.grid_lo[2] == pytest.approx(-np.pi)
    assert rep.grid_hi[2] == pytest.approx(np.pi) and len(rep.actions) == 9
    back = SafeSetReport.load(rep.save(tmp_path / "dubins.json"))
    assert back.grid == rep.grid and back.grid.periodic_dims == (2,)
    shield = SafetyShield(env, None, safe_set=rep, model=model)
    s = np.array([[0.0, 0.0, np.pi - 1e-3], [0.0, 0.0, -np.pi + 1e-3]])  # the same heading across the seam
    v = shield.value(s)
    assert v[0] == pytest.approx(v[1], abs=1e-2) and v.min() > 0
