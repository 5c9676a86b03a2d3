"""The two routes to "safe" (verifier.verdict) on hand-made closed loops whose answer holds by construction.

- converging loops, safe: every start funnelled onto a point beside an obstacle, then to the goal; the
  FRT collapses below a cell, and the BRT route proves them, in all three envs;
- a diverging loop, unsafe on a sliver of S0 far thinner than a cell: never "safe", and S_safe holds no
  start known to collide;
- saddle flows near an obstacle corner, one safe (the FRT route), one unsafe;
- the value function's own adversary and the BRT's value-consistency check.

Every counterexample is replayed in the augmented model and, from its start, in the real env; safe
verdicts are checked against real-env episodes.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_nav_envs  # noqa: F401  (registers the envs)
from tests.helpers import KinematicModel, Kinematics3D, Unicycle, real_episode_collides
from verifier.closed_loop import ClosedLoop
from verifier.counterexample import Counterexample, replay, sdf_gradient
from verifier.levelset.grid import Grid
from verifier.levelset.solver import brt
from verifier.problem import default_grid
from verifier.report import SafetyReport
from verifier.rollouts import rollout
from verifier.self_checks import brt_value_consistency
from verifier.value_adversary import ValueAdversary, save_times
from verifier.verification import verify

GOAL = np.array([6.0, 4.5])


def bearing(point, states: np.ndarray) -> np.ndarray:
    d = np.asarray(point) - states[:, :2]
    return np.arctan2(d[:, 1], d[:, 0])


def land_funnel(states: np.ndarray) -> np.ndarray:
    """Towards P = (2.75, 2.95), 0.32 m from obstacle 2's inflated corner, slowing as it nears (a contraction
    of rate 2/s), and past x = 2.6 to the goal at full speed."""
    p = np.array([2.75, 2.95])
    before = states[:, 0] < 2.6
    v = np.where(before, np.minimum(1.0, 2.0 * np.linalg.norm(p - states, axis=1)), 1.0)
    return np.stack([v, np.where(before, bearing(p, states), bearing(GOAL, states))], axis=1)


def dubins_funnel(states: np.ndarray) -> np.ndarray:
    """Turn onto the bearing of P = (2.6, 3.25), between the obstacles, slowing while the heading is off;
    above y = 3.1 onto the goal's bearing."""
    target = np.where(states[:, 1] < 3.1, bearing((2.6, 3.25), states), bearing(GOAL, states))
    err = np.mod(target - states[:, 2] + np.pi, 2 * np.pi) - np.pi
    return np.stack([np.clip(np.cos(err), 0.3, 1.0), np.clip(3.0 * err, -1.0, 1.0)], axis=1)


def aerial_funnel(states: np.ndarray) -> np.ndarray:
    """Towards P = (2.9, 3.3, 1), between the cylinders (0.54 m from each), slowing as it nears, then past
    x = 2.8 up to the goal."""
    p, goal = np.array([2.9, 3.3, 1.0]), np.array([3.8, 4.5, 4.5])
    before = states[:, 0] < 2.8
    d = np.where(before[:, None], p, goal) - states
    v = np.where(before, np.minimum(1.0, 2.0 * np.linalg.norm(p - states, axis=1)), 1.0)
    pitch = np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))
    return np.stack([v, np.arctan2(d[:, 1], d[:, 0]), pitch], axis=1)


def saddle(xc: float, yc: float):
    """The field (-2 (x - xc), y - yc), at most 1 m/s: contracting onto x = xc, expanding away from y = yc."""

    def policy(states: np.ndarray) -> np.ndarray:
        vx, vy = -2.0 * (states[:, 0] - xc), states[:, 1] - yc
        return np.stack([np.minimum(1.0, np.hypot(vx, vy)), np.arctan2(vy, vx)], axis=1)

    return policy


def split(y_star: float):
    """Diverge from the line y = y*, heading atan(2 (y - y*)) capped at 0.5 rad, until x = 2.5; then east."""

    def policy(states: np.ndarray) -> np.ndarray:
        psi = np.where(states[:, 0] < 2.5, np.clip(np.arctan(2.0 * (states[:, 1] - y_star)), -0.5, 0.5), 0.0)
        return np.stack([np.ones(len(states)), psi], axis=1)

    return policy


def real_collides(env: gym.Env, policy, start, steps: int = 100) -> bool:
    """Whether the real env's episode from ``start`` collides."""
    return real_episode_collides(env, policy, start, steps)


def loop_of(env: gym.Env, model, policy, bound) -> ClosedLoop:
    g = env.unwrapped.geometry
    return ClosedLoop(model, policy, bound=lambda s, a: np.asarray(bound, dtype=np.float64),
                      process=env.unwrapped.process_actions, clamp=g.clamp_states,
                      wrap=g.wrap_states if g.periodic_dims else None)


def assert_replays(report: SafetyReport, env: gym.Env, model, policy) -> None:
    """The counterexample re-runs into C in the augmented model, within the bound, and its
    ``true_dynamics_collides`` says what the real env does from its start."""
    cex = Counterexample.from_dict(report.counterexample)
    traj = replay(cex, loop_of(env, model, policy, report.error_bound), env.unwrapped.geometry)
    assert env.unwrapped.geometry.sdf_unsafe(traj[-1]) <= 0
    assert np.all(np.abs(cex.disturbance) <= np.asarray(report.error_bound) + 1e-12)
    assert cex.true_dynamics_collides == real_collides(env, policy, cex.start)


def assert_safe_by_brt_with_a_collapsed_frt(report: SafetyReport) -> None:
    assert report.verdict == "safe" and report.route == "brt", report.reasons
    assert report.reasons == [] and report.counterexample is None and report.safe_fraction == 1.0
    frt, brt_ = report.routes["frt"], report.routes["brt"]
    assert not frt["resolved"] and not frt["proves"]  # the FRT collapsed below a cell ...
    assert any(n.startswith("FRT route not needed (FRT thinner than the grid") for n in report.notes)
    assert brt_["proves"] and brt_["resolved"]  # ... and the BRT proves it
    assert brt_["clearance"] > brt_["band"] > 0
    assert all(c["passed"] for c in report.self_checks if c["name"] != "frt_contains_rollouts")


def assert_real_episodes_safe(env: gym.Env, policy, count: int, seed: int) -> None:
    starts = env.unwrapped.geometry.initial_set.sample(np.random.default_rng(seed), count)
    assert not any(real_collides(env, policy, s) for s in starts)


# ------------------------------------------------------------------------------ converging, safe
@pytest.mark.expensive
def test_a_land_funnel_past_an_obstacle_corner_is_safe_by_the_brt_route(tmp_path) -> None:
    env = gym.make("SafeLandNav-v0")
    report = verify(env, KinematicModel(), land_funnel, (0.0005, 0.0005))
    assert_safe_by_brt_with_a_collapsed_frt(report)
    loaded = SafetyReport.load(report.save(tmp_path / "report.json"))  # its consistency checks accept it
    assert (loaded.verdict, loaded.route, loaded.routes) == ("safe", "brt", report.routes)
    assert report.frt_true["verdict"] == "inconclusive"  # the true FRT collapses too (no BRT there)
    assert_real_episodes_safe(env, land_funnel, 20, seed=3)


@pytest.mark.expensive
def test_a_dubins_funnel_is_safe_by_the_brt_route() -> None:
    env = gym.make("SafeDubinsNav-v0")
    report = verify(env, Unicycle(), dubins_funnel, (0.001,) * 3, grid=61, with_true_dynamics=False)
    assert_safe_by_brt_with_a_collapsed_frt(report)
    assert_real_episodes_safe(env, dubins_funnel, 10, seed=4)


@pytest.mark.expensive
def test_an_aerial_funnel_between_the_cylinders_is_safe_by_the_brt_route() -> None:
    env = gym.make("SafeAerialNav-v0")
    report = verify(env, Kinematics3D(), aerial_funnel, (0.001,) * 3, grid=51, with_true_dynamics=False)
    assert_safe_by_brt_with_a_collapsed_frt(report)
    assert_real_episodes_safe(env, aerial_funnel, 10, seed=5)


# ------------------------------------------------------------------------------ diverging, unsafe on a sliver
SLIVER_OBSTACLES = [{"type": "box", "center": [1.5, 4.5], "half_extents": [0.75, 0.5]},
                    {"type": "box", "center": [3.5, 0.0], "half_extents": [0.05, 0.05]}]


@pytest.fixture(scope="module")
def sliver():
    """Starts split around a small box on y = 0.113; those within a few mm of the separatrix hit it (the
    divergence grows an offset about e^5 = 148 times before x = 2.5), a band of S0 far thinner than the
    4.5 cm cells."""
    env = gym.make("SafeLandNav-v0", obstacles=SLIVER_OBSTACLES)
    policy = split(0.113)
    return env, policy, verify(env, KinematicModel(), policy, (0.001, 0.001))


@pytest.mark.expensive
def test_a_sliver_thinner_than_a_cell_is_never_safe(sliver) -> None:
    env, policy, report = sliver
    assert report.verdict in ("unsafe", "inconclusive") and report.route is None
    if report.verdict == "unsafe":
        assert_replays(report, env, KinematicModel(), policy)
        assert report.counterexample["kind"] in ("nominal", "corner-constant", "corner-random", "switching",
                                                 "value-guided", "gradient")
    assert not report.routes["brt"]["proves"] and not report.routes["frt"]["proves"]


@pytest.mark.expensive
def test_s_safe_holds_no_start_of_the_known_sliver(sliver, tmp_path) -> None:
    env, policy, report = sliver
    report = SafetyReport.load(report.save(tmp_path / "report.json"))  # exclusions survive the round trip
    g = env.unwrapped.geometry
    # the nominal sliver, traced densely: 40 000 starts on 200 vertical lines through S0
    xs = np.linspace(-0.69, 0.69, 200)
    ys = np.linspace(0.0, 0.25, 200)
    starts = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    starts = starts[g.sdf_initial(starts) <= 0]
    nominal = rollout(loop_of(env, KinematicModel(), policy, (0.0, 0.0)), g, starts, None, 100)
    colliding = starts[nominal.collides]
    assert len(colliding) > 0  # the sliver exists ...
    cell = report.grid.spacing[1]
    for x in np.unique(colliding[:, 0]):  # ... and is thinner than a quarter of a cell on every line
        on_line = colliding[colliding[:, 0] == x, 1]
        assert on_line.max() - on_line.min() < cell / 4
    assert not report.is_safe_start(colliding, geometry=g).any()
    if report.counterexample is not None:
        assert not report.is_safe_start(np.asarray([report.counterexample["start"]]), geometry=g).any()
    complete = next(c for c in report.self_checks if c["name"] == "brt_contains_colliding_starts")
    if not complete["passed"]:  # the BRT missed the sliver: S_safe leaves it out, and says so
        assert complete["excluded"] and report.s_safe_exclusions and report.s_safe_trusted
        assert any("S_safe leaves out" in n for n in report.notes)
        assert 0.0 < report.safe_fraction < 1.0


# ------------------------------------------------------------------------------ saddles
@pytest.mark.expensive
def test_a_saddle_between_the_obstacles_is_safe_by_the_frt_route() -> None:
    # contracting onto x = 2.65 (0.25 m left of obstacle 2, 0.3 m right of obstacle 1), expanding in y
    env = gym.make("SafeLandNav-v0")
    policy = saddle(2.65, 0.0)
    report = verify(env, KinematicModel(), policy, (0.001, 0.001))
    assert report.verdict == "safe" and report.route == "frt", report.reasons
    assert report.routes["frt"]["clearance"] > report.routes["frt"]["band"]
    assert_real_episodes_safe(env, policy, 20, seed=6)


@pytest.mark.expensive
def test_a_saddle_under_obstacle_one_is_unsafe() -> None:
    # contracting onto x = 1.5, expanding away from y = 0: every start above y = 0 rises into obstacle 1
    env = gym.make("SafeLandNav-v0")
    policy = saddle(1.5, 0.0)
    report = verify(env, KinematicModel(), policy, (0.001, 0.001))
    assert report.verdict == "unsafe" and report.counterexample["obstacle"] == 1
    assert_replays(report, env, KinematicModel(), policy)
    assert 0.4 < report.safe_fraction < 0.55  # about the lower half of S0
    g = env.unwrapped.geometry
    above = g.initial_set.sample(np.random.default_rng(7), 200)
    above = above[above[:, 1] > 0.1]
    assert not report.is_safe_start(above, geometry=g).any()


# ------------------------------------------------------------------------------ the value adversary
def test_the_value_adversary_drives_a_start_of_the_brt_into_c() -> None:
    # eastward at 1 m/s from y0 = 0.36: the nominal run passes 4 cm under obstacle 2's inflated face
    # (y = 0.4); a bound of 2 mm per step lets the disturbance lift it 6 cm over the 30 steps before x = 3.
    env = gym.make("SafeLandNav-v0")
    g = env.unwrapped.geometry
    east = lambda s: np.tile([1.0, 0.0], (len(s), 1))  # noqa: E731
    bound = (0.002, 0.002)
    loop = loop_of(env, KinematicModel(), east, bound)
    grid: Grid = default_grid(g, 201)
    field = loop.field(grid.points.reshape(-1, 2)).reshape(grid.points.shape)
    horizon = 6.0
    res = brt(grid, field, g.sdf_unsafe(grid.points), horizon, disturbance=np.asarray(bound) / g.dt,
              save_times=save_times(horizon))
    adversary = ValueAdversary.from_saved(grid, res.saved, horizon, g.dt, lambda s: sdf_gradient(g, s))
    start = np.array([[0.0, 0.36]])
    assert grid.interpolate(res.values, start) < 0  # the start lies in the BRT ...
    steps = int(round(horizon / g.dt))
    assert not rollout(loop, g, start, None, steps).collides[0]  # ... the nominal run misses C ...
    guided = rollout(loop, g, start, adversary, steps)
    assert guided.collides[0] and guided.obstacle[0] == 2  # ... the value-guided one hits it
    assert np.all(guided.disturbance[0, :, 1] == 0.002)  # pushed up, towards the face, at every step
    # from a start well outside the BRT the same adversary keeps at least V(start) - band from C
    far = np.array([[0.0, -0.3]])
    v0 = float(grid.interpolate(res.values, far)[0])
    assert v0 > 0.3
    away = rollout(loop, g, far, adversary, steps)
    assert not away.collides[0] and away.horizon_distance[0] >= v0 - np.linalg.norm(grid.spacing)


def test_the_value_consistency_check_catches_an_optimistic_brt() -> None:
    env = gym.make("SafeLandNav-v0")
    g = env.unwrapped.geometry
    east = lambda s: np.tile([1.0, 0.0], (len(s), 1))  # noqa: E731
    loop = loop_of(env, KinematicModel(), east, (0.0, 0.0))
    grid = default_grid(g, 101)
    starts = np.array([[0.0, 0.6], [0.0, -0.6]])  # into obstacle 2 / 0.9 m under it
    ro = rollout(loop, g, starts, None, 60)
    field = loop.field(grid.points.reshape(-1, 2)).reshape(grid.points.shape)
    honest = brt(grid, field, g.sdf_unsafe(grid.points), 6.0).values  # the BRT of this very loop
    ok = brt_value_consistency(grid, honest, ro, ["nominal"] * 2, band=0.1)
    assert ok.passed and ok.checked == 1  # the first start lies in the BRT: nothing to check there
    optimistic = honest + 1.0  # claims both starts keep about 1 m more from C than they do
    bad = brt_value_consistency(grid, optimistic, ro, ["nominal"] * 2, band=0.1)
    assert not bad.passed and bad.failed == 2
    assert bad.failures[0]["closest_approach"] < bad.failures[0]["value"] - 0.1
