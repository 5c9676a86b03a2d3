"""Per-node box disturbance, control stacks (control="max" / "min"), periodic axes: against closed forms."""

import numpy as np
import pytest

from verifier import DisturbanceBall, DisturbanceBox, Grid, SolverSettings, brt, frt
from verifier.levelset.disturbance import NodeBox


def swirl(s):
    x, y = s[:, 0], s[:, 1]
    return np.stack([0.8 + 0.3 * np.sin(y), 0.6 * x - 0.2 * y + 0.1 * x * x], axis=1)


GRID = Grid.from_bounds((-3.0, -3.0), (3.0, 3.0), (61, 61))
TARGET = np.linalg.norm(GRID.points - [0.5, 0.0], axis=-1) - 0.6


# ------------------------------------------------------------------------------------ per-node box
@pytest.mark.expensive
@pytest.mark.parametrize("scheme", ["first", "weno5"])
@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_constant_per_node_box_is_bitwise_the_constant_box(scheme, dtype, backend):
    delta = np.array([0.1, 0.05])
    node = np.broadcast_to(delta, (*GRID.shape, 2)).copy()
    kw = dict(solver=SolverSettings(scheme=scheme, dtype=dtype, backend=backend), save_times=[0.2])
    a = brt(GRID, swirl, TARGET, 0.5, disturbance=DisturbanceBox(delta), **kw)
    b = brt(GRID, swirl, TARGET, 0.5, disturbance=node, **kw)
    assert a.dt == b.dt and a.steps == b.steps
    assert np.array_equal(a.values, b.values) and np.array_equal(a.saved[0.2], b.saved[0.2])
    assert isinstance(b.disturbance, NodeBox)


def _growing_disturbance_problem(n=81):
    """ds/dt = (c, 0) + e, |e_x| <= 0, |e_y| <= k |x|, target {y <= 0} (l = y), horizon T.

    Derivation. x(t) = x0 + c t is not disturbed. The disturbance helps reach the target, so it pushes y
    down as hard as it can, e_y(t) = -k |x(t)|, and y(t) = y0 - k I(x0, t) with I(x0, t) = int_0^t
    |x0 + c tau| d tau, which grows with t: the tube up to T is the set reached at T,
    {y0 <= k I(x0, T)}, and (l = y is linear in y, the min over time is at t = T)

        V(x0, y0, -T) = y0 - k I(x0, T),
        I(x0, T) = x0 T + c T^2/2                            if x0 >= 0          (c > 0),
                 = -(x0 T + c T^2/2)                         if x0 + c T <= 0,
                 = (x0^2 + (x0 + c T)^2) / (2 c)             otherwise (|x| passes through 0).

    In the backward PDE information travels against F, from larger x: nodes within c T of the right edge
    see the extrapolated ghost cells, so the check keeps x0 + c T <= 2 - 0.2.
    """
    c, k, horizon = 1.0, 0.5, 1.0
    grid = Grid.from_bounds((-2.0, -1.0), (2.0, 3.0), (n, n))
    x, y = grid.points[..., 0], grid.points[..., 1]
    field = np.stack([np.full(grid.shape, c), np.zeros(grid.shape)], axis=-1)
    delta = np.stack([np.zeros(grid.shape), k * np.abs(x)], axis=-1)
    end = x + c * horizon
    integral = np.where(
        x >= 0, x * horizon + c * horizon**2 / 2,
        np.where(end <= 0, -(x * horizon + c * horizon**2 / 2), (x**2 + end**2) / (2 * c)),
    )
    exact = y - k * integral
    check = (end <= 1.8) & (x >= -1.8)
    return grid, field, y, horizon, delta, exact, check


@pytest.mark.expensive
@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_disturbance_growing_with_x_matches_hand_derived_tube(backend):
    grid, field, target, horizon, delta, exact, check = _growing_disturbance_problem()
    res = brt(grid, field, target, horizon, disturbance=delta, solver=SolverSettings(dtype="float64",
              backend=backend))
    err = np.abs(res.values - exact)[check]
    assert err.max() < 0.5 * grid.spacing[0], err.max()  # first order at the kink of |x|, far below dx
    # the tube boundary y*(x0) = k I(x0, T) within a cell
    assert np.all(res.tube[check & (exact < -grid.spacing[1])]) and not np.any(
        res.tube[check & (exact > grid.spacing[1])]
    )
    # a constant box with the largest half-width gives a larger tube (smaller values)
    big = brt(grid, field, target, horizon, disturbance=delta.max(axis=(0, 1)),
              solver=SolverSettings(dtype="float64"))
    assert np.all(big.values[check] <= res.values[check] + 1e-12)


@pytest.mark.expensive
def test_per_node_torch_matches_numba():
    delta = np.stack([0.05 + 0.05 * np.abs(GRID.points[..., 1]), 0.1 * np.abs(GRID.points[..., 0])], axis=-1)
    for scheme in ("first", "weno5"):
        a = brt(GRID, swirl, TARGET, 0.5, disturbance=delta, solver=SolverSettings(scheme=scheme,
                dtype="float64"))
        b = brt(GRID, swirl, TARGET, 0.5, disturbance=delta, solver=SolverSettings(scheme=scheme,
                dtype="float64", backend="torch"))
        assert a.dt == b.dt
        np.testing.assert_allclose(a.values, b.values, atol=1e-12)
    f = frt(GRID, swirl, TARGET, 0.5, disturbance=delta, solver=SolverSettings(dtype="float64"))
    g = brt(GRID, lambda s: -swirl(s), TARGET, 0.5, disturbance=delta, solver=SolverSettings(dtype="float64"))
    assert np.array_equal(f.values, g.values)


@pytest.mark.expensive
def test_per_node_dt_uses_the_largest_local_rate():
    delta = np.zeros((*GRID.shape, 2))
    delta[10, 20] = (3.0, 0.5)
    res = brt(GRID, swirl, TARGET, 0.2, disturbance=delta)
    f = swirl(GRID.points.reshape(-1, 2)).reshape(*GRID.shape, 2)
    rate = ((np.abs(f) + delta) / GRID.spacing).sum(axis=-1)
    assert res.dt == pytest.approx(0.75 / rate.max(), rel=1e-12)


@pytest.mark.parametrize(
    "bad, match",
    [
        ("neg", r">= 0: 2 bad value\(s\), the first -0.1 at grid node \(3, 7\), axis 1"),
        ("nan", r"finite: 1 bad value\(s\), the first nan at grid node \(5, 2\), axis 0"),
        ("shape", r"per-node disturbance has shape \(61, 60, 2\), expected"),
        ("axes", r"per-node disturbance has shape \(61, 61, 3\)"),
    ],
)
def test_per_node_validation_names_the_first_bad_node(bad, match):
    delta = np.full((*GRID.shape, 2), 0.1)
    if bad == "neg":
        delta[3, 7, 1] = -0.1
        delta[9, 9, 0] = -1.0
    elif bad == "nan":
        delta[5, 2, 0] = np.nan
    elif bad == "shape":
        delta = delta[:, :60]
    else:
        delta = np.zeros((*GRID.shape, 3))
    with pytest.raises(ValueError, match=match):
        brt(GRID, swirl, TARGET, 0.5, disturbance=delta)


# ------------------------------------------------------------------------------------ periodic axes
def _wrapped_distance(theta, centre):
    d = np.mod(theta - centre + np.pi, 2 * np.pi) - np.pi
    return np.abs(d)


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("axis", [0, 1])
def test_rotation_on_periodic_axis_sweeps_the_interval_with_wrap(backend, axis):
    """dtheta/dt = 1 on a periodic theta axis (the other axis x is still, ds/dt = 0), target
    |theta - c| <= w (wrapped distance), c = 0.4, w = 0.3. theta(t) = theta0 + t reaches the target within
    T iff theta0 lies in [c - w - T, c + w] (mod 2 pi): the BRT is the interval swept back by T, here
    [-1.7, 0.7], i.e. [0, 0.7] and [2 pi - 1.7, 2 pi) after the wrap. V(theta0) = min over the swept
    arc of the wrapped distance minus w, so exactly: V = dist(theta0, [c - T, c]) - w."""
    c, w, horizon, n = 0.4, 0.3, 1.8, 120
    lo, hi, shape = [0.0, 0.0], [2 * np.pi, 1.0], [n, 5]
    if axis == 1:
        lo, hi, shape = lo[::-1], hi[::-1], shape[::-1]
    grid = Grid.from_bounds(lo, hi, shape, periodic_dims=axis)
    theta = grid.points[..., axis]
    field = np.zeros((*grid.shape, 2))
    field[..., axis] = 1.0
    target = _wrapped_distance(theta, c) - w
    res = brt(grid, field, target, horizon, solver=SolverSettings(dtype="float64", backend=backend))
    # distance to the arc [c - T, c]: 0 inside, else the wrapped distance to the nearer end
    mid = c - horizon / 2
    exact = np.maximum(_wrapped_distance(theta, mid) - horizon / 2, 0.0) - w
    assert np.abs(res.values - exact).max() < 2 * grid.spacing[axis]
    far = np.abs(exact) > 2 * grid.spacing[axis]
    assert np.array_equal(res.tube[far], (exact <= 0)[far])
    wrapped = np.mod(theta, 2 * np.pi) > 2 * np.pi - 1.6  # the part of the tube beyond the wrap
    assert res.tube[wrapped & far].all() and res.tube[wrapped].any()


@pytest.mark.expensive
def test_periodic_numba_equals_torch_and_grid_wrap():
    grid = Grid.from_bounds((0.0, -2.0), (2 * np.pi, 2.0), (40, 31), periodic_dims=(0,))
    th, x = grid.points[..., 0], grid.points[..., 1]
    field = np.stack([np.ones(grid.shape), -0.5 * x + 0.3 * np.sin(th)], axis=-1)
    target = np.hypot(_wrapped_distance(th, 0.2), x) - 0.5
    for scheme in ("first", "eno2", "weno5"):
        a = brt(grid, field, target, 1.0, disturbance=(0.0, 0.1), solver=SolverSettings(scheme=scheme,
                dtype="float64"))
        b = brt(grid, field, target, 1.0, disturbance=(0.0, 0.1), solver=SolverSettings(scheme=scheme,
                dtype="float64", backend="torch"))
        np.testing.assert_allclose(a.values, b.values, atol=1e-12)
    # V at theta and theta + 2 pi is the same point
    s = np.array([[6.2, 0.3], [6.2 - 2 * np.pi, 0.3], [6.2 + 2 * np.pi, 0.3]])
    v = grid.interpolate(a.values, s)
    assert v[0] == pytest.approx(v[1]) and v[0] == pytest.approx(v[2])


# ------------------------------------------------------------------------------------ control stacks
def _game(delta, control, backend="numba", n=201, horizon=1.0):
    """1-D game ds/dt = u + e, u in {-1, +1} (K = 2 fields), |e| <= delta, target |s| <= 1."""
    grid = Grid.from_bounds((-4.0,), (4.0,), (n,))
    fields = np.stack([np.ones((n, 1)), -np.ones((n, 1))])
    s = grid.points[..., 0]
    res = brt(grid, fields, np.abs(s) - 1.0, horizon, disturbance=delta, control=control,
              solver=SolverSettings(dtype="float64", backend=backend))
    return grid, s, res


@pytest.mark.expensive
@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_avoid_game_control_escapes(backend):
    """control="max", |e| <= 0.5: the control runs away, u = sign(s), and the disturbance, helping to
    reach the target, pushes back at 0.5 < 1: |s(t)| = |s0| + 0.5 t grows, the min over time of
    l = |s| - 1 is at t = 0, so V(s0, -T) = |s0| - 1: the tube is the target itself."""
    grid, s, res = _game(0.5, "max", backend)
    assert np.abs(res.values - (np.abs(s) - 1.0))[np.abs(s) > 0.1].max() < 1e-9
    assert np.array_equal(res.tube, np.abs(s) <= 1.0 + 1e-12)
    # the best action points away from the target: +1 (field 0) for s > 0, -1 (field 1) for s < 0
    assert res.control == "max" and res.control_index.shape == grid.shape
    assert np.all(res.control_index[s > 0.05] == 0) and np.all(res.control_index[s < -0.05] == 1)


@pytest.mark.expensive
@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize(
    "control, delta",
    [("max", 1.5), ("min", 0.5), ("max", DisturbanceBall(1.5)), ("min", DisturbanceBall(0.5))],
)
def test_games_where_the_target_wins(control, delta, backend):
    """Both give the net speed 0.5 towards the target, so the tube over T = 1 is |s| <= 1.5.

    control="max" (avoid), |e| <= 1.5: the control flees at 1 but the disturbance, helping, pulls in at
    1.5. control="min" (reach), |e| <= 0.5: the control steers in at 1, the disturbance opposes at 0.5
    (the sign flips: +delta |p| in H). Either way |s(t)| = |s0| - 0.5 t until the target is entered,
    V(s0, -T) = max(|s0| - 0.5 T, 0) - 1; checked away from the kinks at |s0| = 0.5 T (smoothed over a
    few cells by the scheme's dissipation) and s0 = 0."""
    grid, s, res = _game(delta, control, backend)
    exact = np.maximum(np.abs(s) - 0.5, 0.0) - 1.0
    assert np.abs(res.values - exact)[np.abs(s) > 1.1].max() < 1e-6
    band = (np.abs(s) > 0.7) & (np.abs(exact) > 1e-3)
    assert np.array_equal(res.tube[band], (exact <= 0)[band])
    best = res.control_index[np.abs(s) > 1.7]
    towards = np.where(s[np.abs(s) > 1.7] > 0, 1, 0)  # field 1 (u = -1) points in from the right
    assert np.array_equal(best, 1 - towards if control == "max" else towards)


@pytest.mark.expensive
def test_control_numba_matches_torch_2d_and_frt_reverses_every_field():
    rng = np.random.default_rng(3)
    pts = GRID.points
    fields = np.stack([swirl(pts.reshape(-1, 2)).reshape(*GRID.shape, 2),
                       np.stack([-pts[..., 1], pts[..., 0]], axis=-1),
                       np.broadcast_to(rng.normal(size=2), (*GRID.shape, 2))])
    delta = np.stack([0.05 * np.abs(pts[..., 0]), np.full(GRID.shape, 0.05)], axis=-1)
    for control in ("max", "min"):
        for dist in (delta, DisturbanceBox(0.1), DisturbanceBall(0.1)):
            a = brt(GRID, fields, TARGET, 0.5, disturbance=dist, control=control,
                    solver=SolverSettings(dtype="float64"))
            b = brt(GRID, fields, TARGET, 0.5, disturbance=dist, control=control,
                    solver=SolverSettings(dtype="float64", backend="torch"))
            np.testing.assert_allclose(a.values, b.values, atol=1e-10)
            assert np.array_equal(a.control_index, b.control_index)
    f = frt(GRID, fields, TARGET, 0.5, disturbance=0.05, control="max",
            solver=SolverSettings(dtype="float64"))
    g = brt(GRID, -fields, TARGET, 0.5, disturbance=0.05, control="max",
            solver=SolverSettings(dtype="float64"))
    assert np.array_equal(f.values, g.values) and f.kind == "frt"
    # the control can only help: max over candidates gives a sub-tube of each candidate's own BRT
    for k in range(3):
        own = brt(GRID, -fields[k], TARGET, 0.5, disturbance=0.05,
                  solver=SolverSettings(dtype="float64")).tube
        assert not np.any(g.tube & ~own)


@pytest.mark.expensive
def test_control_single_field_equals_plain_brt_and_stack_callables():
    a = brt(GRID, swirl, TARGET, 0.5, disturbance=(0.1, 0.05), solver=SolverSettings(dtype="float64"))
    b = brt(GRID, swirl, TARGET, 0.5, disturbance=(0.1, 0.05), control="max",
            solver=SolverSettings(dtype="float64"))
    np.testing.assert_allclose(a.values, b.values, atol=1e-12)
    assert a.control is None and a.control_index is None and np.all(b.control_index == 0)
    c = brt(GRID, lambda s: np.stack([swirl(s), -swirl(s)]), TARGET, 0.5, control="min",
            solver=SolverSettings(dtype="float64"))
    stack = swirl(GRID.points.reshape(-1, 2)).reshape(*GRID.shape, 2)
    d = brt(GRID, np.stack([stack, -stack]), TARGET, 0.5, control="min",
            solver=SolverSettings(dtype="float64"))
    assert np.array_equal(c.values, d.values)


def test_control_bad_inputs():
    stack = np.zeros((2, *GRID.shape, 2))
    with pytest.raises(ValueError, match="stack of 2 candidate fields: pass control='max'"):
        brt(GRID, stack, TARGET, 0.5)
    with pytest.raises(ValueError, match="control must be None, 'max' or 'min'"):
        brt(GRID, stack, TARGET, 0.5, control="argmax")
    with pytest.raises(ValueError, match="expected \\(\\*grid.shape, n\\).*or a stack"):
        brt(GRID, np.zeros((2, 61, 60, 2)), TARGET, 0.5, control="max")
    bad = stack.copy()
    bad[1, 4, 5, 0] = np.inf
    with pytest.raises(ValueError, match=r"field \(candidate 1\) contains 1 non-finite.*\(4, 5, 0\)"):
        brt(GRID, bad, TARGET, 0.5, control="max")


def test_memory_estimate_counts_per_node_and_control_arrays():
    from verifier.levelset.solver import estimate_memory

    base = estimate_memory((101, 101), 2, "float32", callables=False)
    node = estimate_memory((101, 101), 2, "float32", callables=False, per_node=True)
    ctrl = estimate_memory((101, 101), 2, "float32", callables=False, n_fields=3, control=True)
    assert node - base == 101 * 101 * (2 * 8 + 2 * 4 + 2 * 8)
    assert ctrl > node > base
