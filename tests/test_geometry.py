"""The geometry of both domains as data: the paper's numbers and signed distances at hand points."""

import numpy as np
import pytest

from safe_nav_envs.geometry import (
    AERIAL_GEOMETRY,
    DUBINS_GEOMETRY,
    LAND_GEOMETRY,
    Ball,
    Box,
    Cylinder,
    PoseSet,
    wrap_angle,
)

R = 0.1  # robot radius of both domains


def test_land_numbers():
    g = LAND_GEOMETRY
    assert g.name == "SafeLandNav-v0"
    assert g.state_names == ("x", "y")
    assert g.dt == 0.1 and g.robot_radius == 0.1
    assert g.arena_lo == (-1.5, -1.5) and g.arena_hi == (7.5, 6.5)
    assert isinstance(g.initial_set, Ball)
    assert g.initial_set.center == (0.0, 0.0) and g.initial_set.radius == 0.7
    assert isinstance(g.goal, Ball)
    assert g.goal.center == (6.0, 4.5) and g.goal.radius == 0.5
    assert len(g.obstacles) == 2
    (a, b) = g.obstacles
    assert a.center == (1.5, 4.5) and np.allclose(2 * np.asarray(a.half_extents), (1.5, 1.0))
    assert b.center == (4.0, 1.5) and np.allclose(2 * np.asarray(b.half_extents), (2.0, 2.0))
    assert g.max_episode_steps > 0 and g.horizon == pytest.approx(g.max_episode_steps * 0.1)


def test_aerial_numbers():
    g = AERIAL_GEOMETRY
    assert g.name == "SafeAerialNav-v0"
    assert g.state_names == ("x", "y", "z")
    assert g.dt == 0.1 and g.robot_radius == 0.1
    assert g.arena_lo == (-1.5, -1.5, 0.0) and g.arena_hi == (6.0, 6.0, 7.0)
    # S0: the cuboid of half-extent 0.5 about (0, 0, 0), clipped at the ground.
    assert isinstance(g.initial_set, Box)
    assert np.allclose(g.initial_set.lo, (-0.5, -0.5, 0.0)) and np.allclose(g.initial_set.hi, (0.5, 0.5, 0.5))
    assert isinstance(g.goal, Box)
    assert g.goal.center == (3.8, 4.5, 4.5) and g.goal.half_extents == (0.5, 0.5, 0.5)
    assert len(g.obstacles) == 2
    for cyl, base in zip(g.obstacles, [(2.0, 4.0, 0.0), (4.0, 3.0, 0.0)], strict=True):
        assert isinstance(cyl, Cylinder)
        assert cyl.base_center == base and cyl.radius == 0.5 and cyl.height == 6.0


def test_land_signed_distances_at_hand_points():
    g = LAND_GEOMETRY
    assert g.sdf_initial(np.array([0.0, 0.0])) == pytest.approx(-0.7)
    assert g.sdf_initial(np.array([1.0, 0.0])) == pytest.approx(0.3)
    assert g.sdf_goal(np.array([6.0, 4.5])) == pytest.approx(-0.5)
    assert g.sdf_goal(np.array([6.0, 5.5])) == pytest.approx(0.5)
    # obstacle 0: x in [0.75, 2.25], y in [4, 5]
    assert g.sdf_obstacle(np.array([1.5, 4.5]), 0) == pytest.approx(-0.5 - R)
    assert g.sdf_obstacle(np.array([3.25, 4.5]), 0) == pytest.approx(1.0 - R)
    assert g.sdf_obstacle(np.array([2.25 + 0.3, 5.0 + 0.4]), 0) == pytest.approx(0.5 - R)  # corner
    # obstacle 1: x in [3, 5], y in [0.5, 2.5]
    assert g.sdf_obstacle(np.array([4.0, 1.5]), 1) == pytest.approx(-1.0 - R)
    assert g.sdf_obstacle(np.array([6.0, 1.5]), 1) == pytest.approx(1.0 - R)
    assert g.sdf_obstacle(np.array([5.3, 2.9]), 1) == pytest.approx(0.5 - R)  # corner
    assert g.sdf_unsafe(np.array([0.0, 0.0])) == pytest.approx(np.hypot(3.0, 0.5) - R)
    # the inflated set: a point 0.05 from the box is unsafe, one 0.15 away is not
    assert g.in_collision(np.array([[2.95, 1.5], [2.85, 1.5]])).tolist() == [True, False]
    # the straight line from S0's centre to the goal clips obstacle 1 (what makes naive policies unsafe)
    line = np.linspace([0.0, 0.0], [6.0, 4.5], 200)
    assert g.in_collision(line).any()


def test_aerial_signed_distances_at_hand_points():
    g = AERIAL_GEOMETRY
    assert g.sdf_initial(np.array([0.0, 0.0, 0.25])) == pytest.approx(-0.25)
    assert g.sdf_initial(np.array([1.0, 0.0, 0.25])) == pytest.approx(0.5)
    assert g.sdf_goal(np.array([3.8, 4.5, 4.5])) == pytest.approx(-0.5)
    assert g.sdf_goal(np.array([3.8, 4.5, 6.0])) == pytest.approx(1.0)
    assert g.sdf_obstacle(np.array([2.0, 4.0, 3.0]), 0) == pytest.approx(-0.5 - R)
    assert g.sdf_obstacle(np.array([3.0, 4.0, 3.0]), 0) == pytest.approx(0.5 - R)
    assert g.sdf_obstacle(np.array([2.0, 4.0, 7.0]), 0) == pytest.approx(1.0 - R)  # above the top
    assert g.sdf_obstacle(np.array([2.8, 4.0, 6.4]), 0) == pytest.approx(0.5 - R)  # rim
    assert g.sdf_obstacle(np.array([4.0, 3.0, 0.5]), 1) == pytest.approx(-0.5 - R)
    assert g.in_collision(np.array([[4.55, 3.0, 1.0], [4.65, 3.0, 1.0]])).tolist() == [True, False]
    assert g.in_arena(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.01], [6.1, 0.0, 1.0]])).tolist() == [
        True,
        False,
        False,
    ]


@pytest.mark.parametrize("g", [LAND_GEOMETRY, AERIAL_GEOMETRY, DUBINS_GEOMETRY], ids=lambda g: g.name)
def test_signed_distances_are_vectorised(g):
    rng = np.random.default_rng(0)
    pts = rng.uniform(g.arena_lo, g.arena_hi, size=(4, 5, g.dim))
    for f in (g.sdf_initial, g.sdf_goal, g.sdf_unsafe):
        out = f(pts)
        assert out.shape == (4, 5)
        flat = np.array([f(p) for p in pts.reshape(-1, g.dim)])
        np.testing.assert_allclose(out.reshape(-1), flat)
    # S0 and the goal are disjoint from the unsafe set, and S0 lies in the arena
    s0 = g.initial_set.sample(rng, 500)
    assert (g.sdf_unsafe(s0) > 0).all() and g.in_arena(s0).all()


def test_wrap_angle_lands_in_minus_pi_pi():
    t = np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.5, -1e-17, np.pi - 1e-12, 100.0])
    w = wrap_angle(t)
    assert (w >= -np.pi).all() and (w < np.pi).all()
    np.testing.assert_allclose(np.cos(w), np.cos(t), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(t), atol=1e-12)
    assert w[0] == -np.pi and w[1] == -np.pi and w[4] == 0.5


def test_pose_set_signed_distance():
    arc = PoseSet(Box((0.0, 0.0), (1.0, 1.0)), 2.5, 3.5)  # an arc across theta = pi
    assert arc.dim == 3 and not arc.all_headings
    assert arc.signed_distance(np.array([0.0, 0.0, 3.0])) == pytest.approx(-0.5)
    assert arc.signed_distance(np.array([0.0, 0.0, -np.pi])) == pytest.approx(np.pi - 3.5)  # inside, wrapped
    assert arc.signed_distance(np.array([0.0, 0.0, 0.0])) == pytest.approx(2.5)
    assert arc.signed_distance(np.array([2.0, 0.0, 2.0])) == pytest.approx(np.hypot(1.0, 0.5))
    everywhere = PoseSet(Ball((1.0, 1.0), 0.5))
    assert everywhere.all_headings
    pts = np.random.default_rng(0).uniform(-3, 3, size=(50, 3))
    np.testing.assert_array_equal(
        everywhere.signed_distance(pts), Ball((1.0, 1.0), 0.5).signed_distance(pts[:, :2])
    )
    with pytest.raises(ValueError, match="heading_lo <= heading_hi"):
        PoseSet(Ball((0.0, 0.0), 1.0), 1.0, 0.0)


def test_workspace_and_wrap_without_periodic_dims_change_nothing():
    assert LAND_GEOMETRY.workspace() is LAND_GEOMETRY and AERIAL_GEOMETRY.workspace() is AERIAL_GEOMETRY
    assert LAND_GEOMETRY.periodic_dims == () and AERIAL_GEOMETRY.position_dims == (0, 1, 2)
    pts = np.array([[10.0, -20.0, 30.0]])
    np.testing.assert_array_equal(AERIAL_GEOMETRY.wrap_states(pts), pts)
    ws = DUBINS_GEOMETRY.workspace()
    assert (
        ws.dim == 2
        and ws.initial_set == LAND_GEOMETRY.initial_set
        and ws.obstacles == LAND_GEOMETRY.obstacles
    )


def test_every_shape_has_a_bounding_box():
    np.testing.assert_allclose(Ball((1.0, 2.0), 0.5).lo, [0.5, 1.5])
    np.testing.assert_allclose(Ball((1.0, 2.0), 0.5).hi, [1.5, 2.5])
    cyl = Cylinder((2.0, 4.0, 0.0), 0.5, 6.0)
    np.testing.assert_allclose([cyl.lo, cyl.hi], [[1.5, 3.5, 0.0], [2.5, 4.5, 6.0]])
    s0 = DUBINS_GEOMETRY.initial_set
    np.testing.assert_allclose([s0.lo, s0.hi], [[-0.7, -0.7, -np.pi / 4], [0.7, 0.7, np.pi / 4]])
    np.testing.assert_allclose(DUBINS_GEOMETRY.goal.lo, [5.5, 4.0, -np.pi])
    rng = np.random.default_rng(0)
    for shape in (Ball((1.0, 2.0), 0.5), Box((0.0, 0.0, 1.0), (1.0, 2.0, 0.5)), s0):
        pts = shape.sample(rng, 500)
        assert (pts >= shape.lo - 1e-12).all() and (pts <= shape.hi + 1e-12).all()
