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


def test_periodic_axis_nodes_spacing_and_wrap():
    g = Grid.from_bounds((0.0, -1.0), (2 * np.pi, 1.0), (8, 5), periodic_dims=0)
    assert g.periodic_dims == (0,) and g.periodic.tolist() == [True, False]
    np.testing.assert_allclose(g.spacing, [2 * np.pi / 8, 0.5])
    np.testing.assert_allclose(g.axes[0], 2 * np.pi * np.arange(8) / 8)  # hi excluded
    assert g.axes[1][-1] == 1.0
    assert g != Grid.from_bounds((0.0, -1.0), (2 * np.pi, 1.0), (8, 5))
    assert g == Grid.from_bounds((0.0, -1.0), (2 * np.pi, 1.0), (8, 5), periodic_dims=(0,))
    # interpolation wraps: the cell between the last node and hi joins the last and the first node
    v = np.cos(g.points[..., 0]) + g.points[..., 1]
    s = np.array([[2 * np.pi - 0.1, 0.2], [-0.1, 0.2], [4 * np.pi - 0.1, 0.2]])
    out = g.interpolate(v, s)
    frac = (2 * np.pi - 0.1 - g.axes[0][-1]) / g.spacing[0]
    assert out[0] == pytest.approx((1 - frac) * np.cos(g.axes[0][-1]) + frac * 1.0 + 0.2)
    assert out[1] == pytest.approx(out[0]) and out[2] == pytest.approx(out[0])
    assert g.contains([[100.0, 0.0], [0.0, 1.5]]).tolist() == [True, False]
    np.testing.assert_array_equal(g.nearest_index([[2 * np.pi - 0.01, 3.0], [-0.8, -3.0]]), [[0, 4], [7, 0]])
    with pytest.raises(ValueError, match="periodic_dims"):
        Grid.from_bounds((0, 0), (1, 1), (3, 3), periodic_dims=2)


def test_central_gradient_wraps_on_periodic_axes():
    from verifier.levelset.grid import central_gradient

    g = Grid.from_bounds((0.0, -1.0), (2 * np.pi, 1.0), (64, 41), periodic_dims=0)
    v = np.sin(g.points[..., 0]) + g.points[..., 1] ** 2
    grad = central_gradient(g, v)
    np.testing.assert_allclose(grad[..., 0], np.cos(g.points[..., 0]), atol=2e-3)
    np.testing.assert_allclose(grad[:, 1:-1, 1], 2 * g.points[:, 1:-1, 1], atol=1e-12)
