"""Upwind stencils, ghost cells and the LF terms, checked on plain NumPy arrays (the shared formulas)."""

import numpy as np
import pytest

from verifier.levelset.boundary import ghost_value, pad_axis
from verifier.levelset.hamiltonian import lf_axis_terms
from verifier.levelset.schemes import SCHEMES, get_scheme, left_right


def _derivs(scheme, u, dx):
    """(p-, p+) at the interior nodes of a 1-D array (no ghosts: nodes W..N-W-1)."""
    w = scheme.WIDTH
    d = np.diff(u) / dx  # d[k] = (u[k+1] - u[k]) / dx = D_{k+1}
    n = len(u)
    idx = np.arange(w, n - w)
    diffs = [d[idx - w + k] for k in range(2 * w)]  # D_{i-W+1} .. D_{i+W}
    return idx, *left_right(scheme, diffs)


@pytest.mark.parametrize("name", list(SCHEMES))
def test_exact_for_linear(name):
    x = np.linspace(-1, 1, 41)
    idx, pm, pp = _derivs(get_scheme(name), 3 * x - 2, x[1] - x[0])
    np.testing.assert_allclose(pm, 3.0, rtol=1e-12)
    np.testing.assert_allclose(pp, 3.0, rtol=1e-12)


@pytest.mark.parametrize("name, order", [("first", 1), ("eno2", 2), ("weno3", 2.5), ("weno5", 4.5)])
def test_convergence_order_on_smooth_function(name, order):
    errs = []
    for n in (41, 81, 161):
        x = np.linspace(0, 2, n)
        idx, pm, pp = _derivs(get_scheme(name), np.sin(2 * x) + 0.3 * x, x[1] - x[0])
        exact = 2 * np.cos(2 * x[idx]) + 0.3
        errs.append(max(np.abs(pm - exact).max(), np.abs(pp - exact).max()))
    observed = np.log2(errs[1] / errs[2])
    assert observed > order - 0.3, (name, errs)


def test_left_and_right_are_upwind_at_a_kink():
    # u = |x|: at the kink the left derivative is -1 and the right +1 for every scheme.
    x = np.linspace(-1, 1, 21)
    for name in SCHEMES:
        idx, pm, pp = _derivs(get_scheme(name), np.abs(x), x[1] - x[0])
        k = int(np.where(idx == 10)[0][0])
        assert pm[k] == pytest.approx(-1.0) and pp[k] == pytest.approx(1.0)


def test_unknown_scheme_lists_valid_ones():
    with pytest.raises(ValueError, match="first, eno2, weno3, weno5"):
        get_scheme("weno7")


def test_ghost_extrapolates_away_from_zero():
    # positive boundary value: grows outward whatever the slope's sign
    assert ghost_value(1.0, 1.5, 2) == pytest.approx(2.0)
    assert ghost_value(1.0, 0.5, 1) == pytest.approx(1.5)
    # negative: decreases outward
    assert ghost_value(-1.0, -0.5, 1) == pytest.approx(-1.5)
    assert ghost_value(0.0, 0.7, 3) == 0.0
    u = np.array([[0.2, -0.3, 1.0], [0.1, -0.1, 2.0], [0.0, 0.0, 3.0]])
    p = pad_axis(u, 2, axis=0)
    assert p.shape == (7, 3)
    np.testing.assert_allclose(p[:2, 0], [0.4, 0.3])  # 0.2 + 2 * 0.1, 0.2 + 0.1
    np.testing.assert_allclose(p[:2, 1], [-0.7, -0.5])
    np.testing.assert_allclose(p[-2:, 2], [4.0, 5.0])
    # never a sign change in the ghost region
    assert np.all(np.sign(p[:2]) * np.sign(u[0]) >= 0)


def test_lf_terms():
    lin, pbar = lf_axis_terms(np.float64(2.0), np.float64(2.5), np.float64(1.0), np.float64(3.0))
    assert pbar == 2.0 and lin == pytest.approx(2.0 * 2.0 + 2.5 * (3.0 - 1.0) / 2)
