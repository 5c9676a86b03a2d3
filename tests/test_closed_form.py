"""Closed form: ds/dt = A s + e, A = -I + w J, |e| <= delta (ball), target |s| <= r.

    V(s, -T) = max(exp(-T) |s| - delta (1 - exp(-T)), 0) - r

Error measure: max |V - V_exact| over the nodes with |V_exact| < 0.1 (a band around the zero level set,
away from the flat core). On this measure hj_reachability 0.7.0 (very_high, float64) gives 7.00e-4 at
N = 101 and 3.60e-5 at N = 201 in 2-D; this solver reproduces those values to 1e-14.
"""

import numpy as np
import pytest

from verifier import DisturbanceBall, Grid, SolverSettings, brt

W, DELTA, R, T = 0.5, 0.1, 0.25, 2.0


def closed_form_problem(ndim, n):
    grid = Grid.from_bounds((-4.0,) * ndim, (4.0,) * ndim, (n,) * ndim)
    a = -np.eye(ndim)
    if ndim >= 2:
        a[0, 1], a[1, 0] = -W, W
    radius = np.linalg.norm(grid.points, axis=-1)
    exact = np.maximum(np.exp(-T) * radius - DELTA * (1 - np.exp(-T)), 0.0) - R
    return grid, (lambda s: s @ a.T), (lambda s: np.linalg.norm(s, axis=1) - R), exact


def band_error(values, exact):
    band = np.abs(exact) < 0.1
    return float(np.abs(values - exact)[band].max())


def _errors(ndim, sizes, scheme, dtype="float64"):
    out = []
    for n in sizes:
        grid, field, target, exact = closed_form_problem(ndim, n)
        res = brt(grid, field, target, T, disturbance=DisturbanceBall(DELTA),
                  solver=SolverSettings(scheme=scheme, dtype=dtype, threads=1))
        out.append(band_error(res.values, exact))
    return out


def test_weno5_is_close_on_a_coarse_grid():
    """The fast lane's check of the closed form: 41 x 41 nodes in float32 (the kernels most tests use),
    band error 8.0e-3 (measured)."""
    assert _errors(2, (41,), "weno5", "float32")[0] < 0.01


@pytest.mark.expensive
def test_first_order_converges_at_order_one():
    errs = _errors(2, (41, 81, 161), "first")
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 0.8) and np.all(orders < 1.3), (errs, orders)


@pytest.mark.expensive
def test_weno5_converges_at_order_at_least_three():
    errs = _errors(2, (101, 201), "weno5")
    order = np.log2(errs[0] / errs[1])
    assert order >= 3.0, (errs, order)
    # the same numbers as hj_reachability (very_high, float64) on the same measure
    assert errs[0] == pytest.approx(7.00e-4, rel=0.02) and errs[1] == pytest.approx(3.60e-5, rel=0.02)


@pytest.mark.expensive
@pytest.mark.parametrize("scheme, bound", [("eno2", 0.02), ("weno3", 0.02)])
def test_intermediate_schemes_accurate(scheme, bound):
    errs = _errors(2, (41, 81), scheme)
    assert errs[1] < errs[0] / 2.5 and errs[1] < bound, errs


@pytest.mark.expensive
def test_float32_close_to_float64():
    grid, field, target, exact = closed_form_problem(2, 101)
    r32 = brt(grid, field, target, T, disturbance=DisturbanceBall(DELTA),
              solver=SolverSettings(scheme="weno5", dtype="float32", threads=1))
    assert r32.values.dtype == np.float32
    assert band_error(r32.values, exact) < 1.2 * 7.0e-4


@pytest.mark.expensive
def test_three_dimensional_and_one_dimensional():
    e3 = _errors(3, (21,), "weno5")[0]
    assert e3 < 0.05
    e1 = _errors(1, (101, 201), "weno5")
    assert e1[1] < e1[0] / 8 and e1[1] < 1e-4, e1
