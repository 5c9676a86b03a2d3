"""Geometry of the navigation tasks as data: sets, signed distances, arenas.

Every set offers ``signed_distance(points)``: negative inside, zero on the boundary, positive outside,
vectorised over arrays of shape ``(..., n)`` (``n`` the state dimension) and returning ``(...)``.
The exact Euclidean signed distance is used for every shape, so that a level ``-r`` of a shape's
signed distance is the shape inflated by ``r`` (a rounded rectangle for a box).

Names from the paper (Safety Verification of Model Based RL Controllers):

- ``S0`` (``initial_set``): the set of initial states the controller is started from;
- ``C`` (the unsafe set): the obstacles inflated by the robot's own radius, so that "the robot's body
  touches an obstacle" and "the state lies in C" mean the same thing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


def _as_points(points: np.ndarray, dim: int) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (dim,):
        raise ValueError(f"points must have a last axis of size {dim}, got shape {p.shape}")
    return p


@runtime_checkable
class Shape(Protocol):
    """A closed set with an exact signed-distance function."""

    @property
    def dim(self) -> int: ...

    def signed_distance(self, points: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Ball:
    """Euclidean ball (a disc in 2-D): ``|s - center| <= radius``."""

    center: tuple[float, ...]
    radius: float

    @property
    def dim(self) -> int:
        return len(self.center)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        p = _as_points(points, self.dim)
        return np.linalg.norm(p - np.asarray(self.center), axis=-1) - self.radius

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Uniform samples inside the ball, shape ``(count, dim)``."""
        direction = rng.standard_normal((count, self.dim))
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        radius = self.radius * rng.random(count) ** (1.0 / self.dim)
        return np.asarray(self.center) + direction * radius[:, None]

    def volume(self) -> float:
        from math import gamma, pi

        return pi ** (self.dim / 2) / gamma(self.dim / 2 + 1) * self.radius**self.dim


@dataclass(frozen=True)
class Box:
    """Axis-aligned box (rectangle in 2-D, cuboid in 3-D): ``|s_i - center_i| <= half_extents_i``."""

    center: tuple[float, ...]
    half_extents: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.center) != len(self.half_extents):
            raise ValueError("Box center and half_extents must have the same length")
        if min(self.half_extents) <= 0:
            raise ValueError(f"Box half_extents must be positive, got {self.half_extents}")

    @classmethod
    def from_size(cls, center: tuple[float, ...], size: tuple[float, ...]) -> Box:
        return cls(tuple(map(float, center)), tuple(float(s) / 2 for s in size))

    @property
    def dim(self) -> int:
        return len(self.center)

    @property
    def lo(self) -> np.ndarray:
        return np.asarray(self.center) - np.asarray(self.half_extents)

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.center) + np.asarray(self.half_extents)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        # q = |p - c| - h;  sd = |max(q, 0)| + min(max_i q_i, 0)
        p = _as_points(points, self.dim)
        q = np.abs(p - np.asarray(self.center)) - np.asarray(self.half_extents)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        inside = np.minimum(q.max(axis=-1), 0.0)
        return outside + inside

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Uniform samples inside the box, shape ``(count, dim)``."""
        return rng.uniform(self.lo, self.hi, size=(count, self.dim))

    def volume(self) -> float:
        return float(np.prod(2 * np.asarray(self.half_extents)))


@dataclass(frozen=True)
class Cylinder:
    """Vertical solid cylinder in 3-D: base centre ``(x, y, z0)``, ``radius``, ``height`` along +z."""

    base_center: tuple[float, float, float]
    radius: float
    height: float

    @property
    def dim(self) -> int:
        return 3

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        # Exact SDF of a capped cylinder: d = (radial, axial) distances to the side and the caps.
        p = _as_points(points, 3)
        cx, cy, z0 = self.base_center
        half = self.height / 2
        radial = np.hypot(p[..., 0] - cx, p[..., 1] - cy) - self.radius
        axial = np.abs(p[..., 2] - (z0 + half)) - half
        outside = np.hypot(np.maximum(radial, 0.0), np.maximum(axial, 0.0))
        inside = np.minimum(np.maximum(radial, axial), 0.0)
        return outside + inside


@dataclass(frozen=True)
class NavGeometry:
    """Everything the verifier and the tests need to know about a navigation task.

    Attributes:
        name: the environment id this geometry belongs to.
        state_names: names of the state dimensions, e.g. ``("x", "y")``.
        arena_lo, arena_hi: the state bounds; leaving them ends an episode.
        initial_set: S0, the set the controller starts from.
        goal: the goal set.
        obstacles: the obstacles as drawn (not inflated).
        robot_radius: the robot's own radius; the unsafe set C is the obstacles inflated by it.
        dt: the environment's time step in seconds.
        max_episode_steps: the time limit of an episode (the verifier's default horizon).
        state_lo, state_hi: hard state constraints the simulator enforces by clamping (the ground,
            z >= 0, of the aerial task); ``None`` means none, else one bound per dimension with
            ``-inf`` / ``+inf`` where a dimension is unconstrained. Unlike the arena, these bounds can
            never be crossed: the verifier's domain and its closed-loop field respect them.
    """

    name: str
    state_names: tuple[str, ...]
    arena_lo: tuple[float, ...]
    arena_hi: tuple[float, ...]
    initial_set: Ball | Box
    goal: Ball | Box
    obstacles: tuple[Box | Cylinder, ...]
    robot_radius: float
    dt: float
    max_episode_steps: int
    state_lo: tuple[float, ...] | None = None
    state_hi: tuple[float, ...] | None = None

    @property
    def dim(self) -> int:
        return len(self.state_names)

    @property
    def hard_lo(self) -> np.ndarray:
        """Per dimension the hard lower state bound (``-inf`` where there is none)."""
        return np.full(self.dim, -np.inf) if self.state_lo is None else np.asarray(self.state_lo, float)

    @property
    def hard_hi(self) -> np.ndarray:
        """Per dimension the hard upper state bound (``+inf`` where there is none)."""
        return np.full(self.dim, np.inf) if self.state_hi is None else np.asarray(self.state_hi, float)

    def clamp_states(self, states: np.ndarray) -> np.ndarray:
        """``states`` clamped into the hard state bounds, as the simulator clamps them (a new array)."""
        p = _as_points(states, self.dim)
        return np.clip(p, self.hard_lo, self.hard_hi)

    @property
    def horizon(self) -> float:
        """Length of an episode in seconds."""
        return self.max_episode_steps * self.dt

    def sdf_initial(self, states: np.ndarray) -> np.ndarray:
        """Signed distance to S0 (l_0 in the paper)."""
        return self.initial_set.signed_distance(states)

    def sdf_goal(self, states: np.ndarray) -> np.ndarray:
        return self.goal.signed_distance(states)

    def sdf_obstacle(self, states: np.ndarray, index: int) -> np.ndarray:
        """Signed distance to obstacle ``index`` inflated by the robot radius (one part of C)."""
        return self.obstacles[index].signed_distance(states) - self.robot_radius

    def sdf_unsafe(self, states: np.ndarray) -> np.ndarray:
        """Signed distance to the unsafe set C (l_C in the paper): the union of inflated obstacles."""
        return np.min([self.sdf_obstacle(states, i) for i in range(len(self.obstacles))], axis=0)

    def in_arena(self, states: np.ndarray) -> np.ndarray:
        p = _as_points(states, self.dim)
        return np.all((p >= np.asarray(self.arena_lo)) & (p <= np.asarray(self.arena_hi)), axis=-1)

    def in_collision(self, states: np.ndarray) -> np.ndarray:
        return self.sdf_unsafe(states) <= 0.0

    def in_goal(self, states: np.ndarray) -> np.ndarray:
        return self.sdf_goal(states) <= 0.0


# The two domains of the paper (Appendix A.4-A.5); the numbers are asserted in tests/test_geometry.py.
LAND_GEOMETRY = NavGeometry(
    name="SafeLandNav-v0",
    state_names=("x", "y"),
    arena_lo=(-1.5, -1.5),
    arena_hi=(7.5, 6.5),
    initial_set=Ball((0.0, 0.0), 0.7),
    goal=Ball((6.0, 4.5), 0.5),
    obstacles=(
        Box.from_size((1.5, 4.5), (1.5, 1.0)),
        Box.from_size((4.0, 1.5), (2.0, 2.0)),
    ),
    robot_radius=0.1,
    dt=0.1,
    max_episode_steps=100,
)

# S0 and the goal are cuboids of half-extent 0.5 about their centres, clipped at the ground z = 0.
AERIAL_GEOMETRY = NavGeometry(
    name="SafeAerialNav-v0",
    state_names=("x", "y", "z"),
    arena_lo=(-1.5, -1.5, 0.0),
    arena_hi=(6.0, 6.0, 7.0),
    initial_set=Box((0.0, 0.0, 0.25), (0.5, 0.5, 0.25)),
    goal=Box((3.8, 4.5, 4.5), (0.5, 0.5, 0.5)),
    obstacles=(
        Cylinder((2.0, 4.0, 0.0), 0.5, 6.0),
        Cylinder((4.0, 3.0, 0.0), 0.5, 6.0),
    ),
    robot_radius=0.1,
    dt=0.1,
    max_episode_steps=100,
    state_lo=(-np.inf, -np.inf, 0.0),  # the ground: z is clamped at 0
)
