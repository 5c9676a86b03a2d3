"""Grid: node-centred layout, points, spacing, interpolation, validation."""

import numpy as np
import pytest

from verifier import Grid


def test_from_bounds_node_centred():
    g = Grid.from_bounds(lo=(-4, -4), hi=(4, 4), shape=(201, 201))
    assert g.ndim == 2 and g.shape == (201, 201) and g.size == 201 * 201
    np.testing.assert_allclose(g.spacing, [0.04, 0.04])
    assert g.points.shape == (201, 201, 2)
    np.testing.assert_allclose(g.points[0, 0], [-4, -4])
    np.testing.assert_allclose(g.points[-1, -1], [4, 4])
    np.testing.assert_allclose(g.points[3, 5], [g.axes[0][3], g.axes[1][5]])
    assert len(g.axes) == 2 and g.axes[0][100] == pytest.approx(0.0)


def test_interpolate_multilinear_exact_on_bilinear():
    g = Grid.from_bounds((-1, 0, 2), (1, 3, 4), (5, 7, 6))
    p = g.points

    def f(x):
        return 1 + 2 * x[..., 0] - x[..., 1] + 0.5 * x[..., 2] + 0.3 * x[..., 0] * x[..., 1]

    rng = np.random.default_rng(0)
    states = rng.uniform(g.lo, g.hi, size=(50, 3))
    np.testing.assert_allclose(g.interpolate(f(p), states), f(states), atol=1e-12)
    assert isinstance(g.interpolate(f(p), states[0]), float)
    # outside the box: clamped to the boundary
    assert g.interpolate(f(p), [5.0, 1.0, 3.0]) == pytest.approx(float(f(np.array([1.0, 1.0, 3.0]))))
    assert not g.contains([[5.0, 1.0, 3.0]])[0] and g.contains(states).all()
    np.testing.assert_array_equal(g.nearest_index([[-1, 0, 2], [1, 3, 4]]), [[0, 0, 0], [4, 6, 5]])


@pytest.mark.parametrize(
    "lo, hi, shape",
    [((0, 0), (1,), (3, 3)), ((0,), (0,), (3,)), ((0,), (1,), (2,)), ((0,), (np.inf,), (3,))],
)
def test_bad_grids(lo, hi, shape):
    with pytest.raises(ValueError):
        Grid.from_bounds(lo, hi, shape)


def test_interpolate_checks_shapes():
    g = Grid.from_bounds((0, 0), (1, 1), (3, 4))
    with pytest.raises(ValueError, match="grid shape"):
        g.interpolate(np.zeros((4, 3)), [[0.5, 0.5]])
    with pytest.raises(ValueError, match="states"):
        g.interpolate(np.zeros((3, 4)), [[0.5, 0.5, 0.5]])
