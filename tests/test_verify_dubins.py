"""verify() on SafeDubinsNav-v0 (state x, y, theta; theta on a periodic grid axis), hand-made closed loops."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import safe_nav_envs  # noqa: F401  (registers the envs)
from tests.helpers import Unicycle, segment_fraction
from verifier.problem import default_grid
from verifier.verification import verify

GRID = (61, 61, 24)
HORIZON = 7.0
BOUND = (0.001, 0.001, 0.001)


def constant(v: float, omega: float):
    return lambda s: np.tile([v, omega], (len(s), 1))


@pytest.fixture(scope="module")
def env() -> gym.Env:
    return gym.make("SafeDubinsNav-v0")


def test_the_default_grid_is_periodic_in_the_heading(env) -> None:
    grid = default_grid(env.unwrapped.geometry, GRID)
    assert grid.periodic_dims == (2,)
    assert grid.lo[2] == pytest.approx(-np.pi) and grid.hi[2] == pytest.approx(np.pi)
    assert grid.axes[2][-1] == pytest.approx(np.pi - 2 * np.pi / GRID[2])  # hi excluded


@pytest.mark.expensive
def test_circling_inside_the_arena_is_safe(env) -> None:
    # v = 0.5, omega = 1: circles of radius 0.5 around points within 1.2 m of S0's centre
    report = verify(env, Unicycle(), constant(0.5, 1.0), BOUND, grid=GRID, horizon=HORIZON)
    assert report.verdict == "safe", report.reasons
    assert report.safe_fraction == 1.0 and report.grid_periodic == [2]


@pytest.mark.expensive
def test_driving_straight_is_unsafe_with_a_heading_dependent_s_safe(env) -> None:
    report = verify(env, Unicycle(), constant(1.0, 0.0), BOUND, grid=GRID, horizon=HORIZON)
    assert report.verdict == "unsafe" and report.counterexample["obstacle"] == 2
    assert 0.0 < report.safe_fraction < 1.0

    def share_safe(theta: float) -> float:
        """The share of an (x, y) slice of S0 at heading theta outside the BRT (no erosion margin)."""
        xs = np.linspace(-0.7, 0.7, 41)
        pts = np.array([(x, y, theta) for x in xs for y in xs if x * x + y * y <= 0.49])
        return float(report.is_safe_start(pts, margin_cells=0, geometry=env.unwrapped.geometry).mean())

    # by hand (straight rays from the disc S0 against obstacle 2 inflated to [2.9, 5.1] x [0.4, 2.6]):
    # heading -pi/4 never meets it; heading 0 meets it iff y0 >= 0.4; heading 0.4 from every start;
    # heading pi/4 iff y0 - x0 <= -0.3. The BRT may only be larger (the bound, about a cell of grid).
    by_hand = {-np.pi / 4: 1.0, 0.0: 1.0 - segment_fraction(0.7, 0.4), 0.4: 0.0,
               np.pi / 4: 1.0 - segment_fraction(0.7, 0.3 / np.sqrt(2))}
    for theta, true_share in by_hand.items():
        assert true_share - 0.2 <= share_safe(theta) <= true_share + 0.01, theta
    # no claimed-safe start meets the obstacle along its ray (checked in closed form)
    rng = np.random.default_rng(0)
    starts = env.unwrapped.geometry.initial_set.sample(rng, 400)
    claimed = report.is_safe_start(starts, geometry=env.unwrapped.geometry)
    t = np.linspace(0.0, HORIZON, 701)[None, :, None]
    path = starts[:, None, :2] + t * np.stack([np.cos(starts[:, 2]), np.sin(starts[:, 2])], axis=1)[:, None]
    in_box = (np.abs(path[..., 0] - 4.0) <= 1.1) & (np.abs(path[..., 1] - 1.5) <= 1.1)
    assert not in_box[claimed].any()
