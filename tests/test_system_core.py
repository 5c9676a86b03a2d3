"""verifier.system: expressions, sets, the sampled-data value iteration against closed forms (a pure
translation tells the goal's backward set from the tube; a linear contraction and a double integrator
with a held linear control give exact reach sets), thin margins and slivers in both directions, the
disturbance's Groenwall box, discrete time, and the replay."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from verifier.levelset.grid import Grid
from verifier.system.controllers import Controller
from verifier.system.expressions import ExpressionError, parse_expression
from verifier.system.plant import Plant
from verifier.system.replay import replay
from verifier.system.sampled_data import groenwall_box, solve_sampled_data
from verifier.system.sets import Ball, Box, Complement, Union
from verifier.system.specs import Spec
from verifier.system.verify_system import SystemOptions, VerificationProblem, verify_system

torch.set_num_threads(1)
INF = np.inf


def _zero(m: int = 1) -> Controller:
    return Controller(lambda x: np.zeros((len(x), m)))


def _box(*bounds: tuple[float, float]) -> Box:
    return Box(np.array([b[0] for b in bounds], float), np.array([b[1] for b in bounds], float))


# ----------------------------------------------------------------------------------------- expressions
def test_expressions_give_the_same_numpy_and_torch_function() -> None:
    e = parse_expression("2*sin(theta) - 8*torque**2 + max(omega, -pi) / exp(1) + atan2(omega, 2)",
                         ["theta", "omega", "torque"])
    x = np.random.default_rng(0).normal(size=(7, 3))
    want = (2 * np.sin(x[:, 0]) - 8 * x[:, 2] ** 2 + np.maximum(x[:, 1], -np.pi) / np.e
            + np.arctan2(x[:, 1], 2))
    np.testing.assert_allclose(e.numpy()(x), want, rtol=1e-12)
    np.testing.assert_allclose(e.torch()(torch.tensor(x)).numpy(), want, rtol=1e-12)
    assert parse_expression("3", ["x"]).numpy()(x[:, :1]).shape == (7,)


@pytest.mark.parametrize("text", ["__import__('os').system('true')", "x.real", "open('f')", "eval('1')",
                                  "x[0]", "lambda: 1", "x if x else 1", "x < 1", "'s'", "sin(x, x)",
                                  "y + 1", "f(x)", "sin(x=1)", "[x]", "x @ x", "x // 2", "True"])
def test_expressions_refuse_everything_outside_the_grammar(text: str) -> None:
    with pytest.raises(ExpressionError):
        parse_expression(text, ["x"])


# ------------------------------------------------------------------------------------------------ sets
def test_box_signed_distance_is_exact_inside_and_outside() -> None:
    b = _box((0.0, 1.0), (0.0, 2.0))
    x = np.array([[0.5, 1.0], [2.0, 1.0], [2.0, 3.0], [0.1, 1.0], [-1.0, -1.0]])
    np.testing.assert_allclose(b.level(x), [-0.5, 1.0, np.sqrt(2.0), -0.1, np.sqrt(2.0)])
    half = Box(np.array([-INF, 0.0]), np.array([INF, 1.0]))  # an unconstrained axis
    np.testing.assert_allclose(half.level(np.array([[100.0, 0.5], [-5.0, 3.0]])), [-0.5, 2.0])
    np.testing.assert_allclose(Complement(b).level(x), -b.level(x))
    u = Union((b, Ball(np.array([5.0, 0.0]), 1.0, (0, 1))))
    np.testing.assert_allclose(u.level(np.array([[5.0, 0.5], [2.0, 1.0]])), [-0.5, 1.0])
    xt = torch.tensor(x)
    np.testing.assert_allclose(b.level_torch(xt).numpy(), b.level(x), atol=1e-12)


def test_box_on_a_periodic_axis_wraps() -> None:
    b = Box(np.array([-0.1, -INF]), np.array([0.1, INF]), periods=np.array([2 * np.pi, 0.0]))
    np.testing.assert_allclose(b.level(np.array([[2 * np.pi - 0.05, 0.0], [np.pi, 0.0]])),
                               [-0.05, np.pi - 0.1], atol=1e-12)


# ---------------------------------------------------------------------------------- sampled-data solver
def _translation() -> tuple[Plant, Grid]:
    """dx/dt = 1, dy/dt = 0 on [-1, 2] x [-1, 1]: x(t) = x0 + t."""
    plant = Plant.from_expressions(["x", "y"], ["u"], ["1", "0*u"], _box((-1.0, 2.0), (-1.0, 1.0)))
    return plant, Grid.from_bounds([-1, -1], [2, 1], [61, 41])


def test_a_pure_translation_tells_the_goal_set_from_the_tube() -> None:
    """From x0 = 0 the state is 1 at T = 1, inside G = {0.9 <= x <= 1.1}: the backward SET of G's
    complement misses x0 (value 0.1 = the depth in G at T), the tube ("stay in G always") does not
    (value -0.9: x0 is 0.9 outside G at t = 0)."""
    plant, grid = _translation()
    goal = Box(np.array([0.9, -INF]), np.array([1.1, INF]))
    x0 = np.array([[0.0, 0.0], [0.05, 0.3]])
    values = {}
    for kind in ("goal_at_end", "stay_in"):
        res = solve_sampled_data(plant, _zero(), Spec(kind, set=goal).components(1.0), grid, 0.1, 10)
        values[kind] = grid.interpolate(res.values, x0)
    np.testing.assert_allclose(values["goal_at_end"], [0.1, 0.05], atol=1e-9)
    np.testing.assert_allclose(values["stay_in"], [-0.9, -0.85], atol=1e-9)


def test_a_window_only_counts_inside_it() -> None:
    """x(t) = x0 + t is in [0.9, 1.1] for t in [0.9 - x0, 1.1 - x0]: from x0 = 0 the window [0.95, 1.05]
    is met (value 0.05), the window [0.8, 1.0] is not (value -0.1, at t = 0.8)."""
    plant, grid = _translation()
    box = Box(np.array([0.9, -INF]), np.array([1.1, INF]))
    got = []
    for window in ((0.95, 1.05), (0.8, 1.0)):
        res = solve_sampled_data(plant, _zero(), Spec("in_box_on_window", set=box, window=window)
                                 .components(1.5), grid, 0.1, 15)
        got.append(grid.interpolate(res.values, np.array([0.0, 0.0])))
    np.testing.assert_allclose(got, [0.05, -0.1], atol=1e-9)


def _double_integrator(k1: float = 1.0, k2: float = 1.5, period: float = 0.1):
    plant = Plant.from_expressions(["x", "v"], ["u"], ["v", "u"], _box((-0.5, 1.5), (-1.0, 0.5)))
    ctrl = Controller(lambda s: (-k1 * s[:, :1] - k2 * s[:, 1:2]))
    a = np.array([[1.0, period], [0.0, 1.0]]) + np.outer([period ** 2 / 2, period], [-k1, -k2])
    return plant, ctrl, a  # x_{k+1} = a x_k exactly (zero-order hold)


def test_a_held_linear_control_gives_the_exact_reach_set() -> None:
    """The share of X0 whose x_N = M^N x0 lies in the goal, computed exactly, against the grid's S_safe:
    it may only be smaller (sound) and by little (tight)."""
    plant, ctrl, a = _double_integrator()
    initial = _box((0.8, 1.0), (-0.1, 0.1))
    goal = _box((0.1, 0.28), (-0.45, -0.15))
    prob = VerificationProblem(plant, ctrl, initial, Spec("goal_at_end", set=goal), 0.1, 20, name="di")
    rep = verify_system(prob, SystemOptions(grid=101, n_random=32))
    u = (np.arange(200) + 0.5) / 200
    x0 = np.stack(np.meshgrid(0.8 + 0.2 * u, -0.1 + 0.2 * u, indexing="ij"), -1).reshape(-1, 2)
    exact = float(np.mean(goal.contains(x0 @ np.linalg.matrix_power(a, 20).T)))
    assert rep.verdict == "unsafe" and rep.counterexample is not None
    assert exact - 0.02 <= rep.safe_fraction <= exact + 0.005
    xT = np.linalg.matrix_power(a, 20) @ np.asarray(rep.counterexample["x0"])
    assert not goal.contains(xT[None, :])[0]  # the counterexample violates in the closed form too


def test_a_margin_thinner_than_the_band_is_inconclusive_and_a_wide_one_safe() -> None:
    """Straight lines y = y0 past the corner of the box [0.45, 0.55] x [-1, 0.2] (the signed distance
    is convex there, so the grid's interpolation overestimates it): starts y0 in [0.2 + c, 0.3]. With
    c = 1e-3 (a fiftieth of a cell) nothing may prove it; with c = 0.1 it is proved."""
    plant, _ = _translation()
    verdicts = {}
    for c in (1e-3, 0.1):
        initial = _box((-0.05, 0.05), (0.2 + c, 0.3 + c))
        avoid = _box((0.45, 0.55), (-1.0, 0.2))
        prob = VerificationProblem(plant, _zero(), initial, Spec("avoid", set=avoid), 0.1, 10)
        rep = verify_system(prob, SystemOptions(grid=(31, 21), n_random=32))
        verdicts[c] = rep.verdict
        if rep.verdict == "safe":
            assert rep.margin <= c + 1e-9
    assert verdicts == {1e-3: "inconclusive", 0.1: "safe"}


def test_an_unsafe_sliver_thinner_than_a_cell_is_found_and_replayed() -> None:
    """Only starts with y0 >= 0.98 (2 % of X0, under half a cell of 0.05) hit the box: "unsafe", the
    counterexample in the sliver, and its replay enters the box."""
    plant, _ = _translation()
    initial = _box((-0.05, 0.05), (0.0, 1.0))
    avoid = _box((0.45, 0.55), (0.98, 1.5))
    prob = VerificationProblem(plant, _zero(), initial, Spec("avoid", set=avoid), 0.1, 10)
    rep = verify_system(prob, SystemOptions(grid=(31, 41), n_random=64, seed=1))
    assert rep.verdict == "unsafe"
    assert rep.counterexample["x0"][1] >= 0.98
    assert avoid.contains(np.asarray(rep.counterexample["x"])[None])[0]
    assert rep.safe_fraction < 0.98


def test_groenwall_box_matches_the_scalar_closed_form() -> None:
    """|e|' <= J |e| + rho from 0: r = rho (e^{J D} - 1) / J, and r = rho D for J = 0."""
    np.testing.assert_allclose(groenwall_box(np.array([[2.0]]), np.array([0.1]), 0.5),
                               [0.1 * (np.exp(1.0) - 1) / 2.0], rtol=1e-12)
    np.testing.assert_allclose(groenwall_box(np.zeros((2, 2)), np.array([0.1, 0.0]), 0.5), [0.05, 0.0])


def test_a_disturbance_is_proved_against_and_falsified_with_its_adversary() -> None:
    """dx/dt = 1 + d, |d| <= 0.1, from |x0| <= 0.01: x(1) in [0.89, 1.11]. The goal [0.85, 1.15] holds;
    the goal [0.95, 1.05] does not, and only a disturbance shows it: the replay uses the adversary's."""
    plant = Plant.from_expressions(["x", "y"], ["u"], ["1", "0*u"], _box((-1.0, 2.0), (-1.0, 1.0)),
                                   disturbance_lo=np.array([-0.1, 0.0]), disturbance_hi=np.array([0.1, 0.0]))
    initial = _box((-0.01, 0.01), (-0.1, 0.1))
    out = {}
    for lo, hi in ((0.85, 1.15), (0.95, 1.05)):
        goal = Box(np.array([lo, -INF]), np.array([hi, INF]))
        prob = VerificationProblem(plant, _zero(), initial, Spec("goal_at_end", set=goal), 0.1, 10)
        out[lo] = verify_system(prob, SystemOptions(grid=(61, 11), n_random=32))
    assert out[0.85].verdict == "safe" and out[0.85].margin <= 0.04 + 1e-9
    assert out[0.95].verdict == "unsafe" and out[0.95].counterexample["disturbed"]


def test_a_discrete_time_contraction_has_its_closed_form_value() -> None:
    """x_{k+1} = 0.5 x_k: x_N = x0 / 2^N, so the goal |x| <= 0.1 at N = 3 has value 0.1 - |x0| / 8 at the
    nodes; "stay in |x| <= 0.5" counts the samples only (no flow between them)."""
    plant = Plant.from_expressions(["x", "y"], ["u"], ["0.5*x", "y"], _box((-1.0, 1.0), (-1.0, 1.0)),
                                   time="discrete")
    grid = Grid.from_bounds([-1, -1], [1, 1], [41, 5])
    x0 = np.array([[0.8, 0.0], [-0.4, 0.5]])
    res = solve_sampled_data(plant, _zero(), Spec("goal_at_end", set=Box(np.array([-0.1, -INF]), np.array(
        [0.1, INF]))).components(3.0), grid, 1.0, 3)
    np.testing.assert_allclose(grid.interpolate(res.values, x0), 0.1 - np.abs(x0[:, 0]) / 8, atol=1e-12)
    res = solve_sampled_data(plant, _zero(), Spec("stay_in", set=Box(np.array([-0.5, -INF]), np.array(
        [0.5, INF]))).components(3.0), grid, 1.0, 3)
    np.testing.assert_allclose(grid.interpolate(res.values, x0), [-0.3, 0.1], atol=1e-12)


def test_replay_locates_the_entry_with_events() -> None:
    """x(t) = x0 + t from x0 = 0 enters {x >= 0.512} at t = 0.512 exactly, between the samples."""
    plant, _ = _translation()
    comps = Spec("avoid", set=_box((0.512, 5.0), (-1.0, 1.0))).components(1.0)
    rep = replay(plant, _zero(), comps, np.array([0.0, 0.0]), 0.1, 10)
    assert rep.violated and abs(rep.t_enter - 0.512) < 1e-9 and abs(rep.rho + 0.488) < 1e-9
