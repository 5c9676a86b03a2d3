"""Geometry of the navigation tasks as data: sets, signed distances, arenas.

Every set offers ``signed_distance(points)``: negative inside, zero on the boundary, positive outside,
vectorised over arrays of shape ``(..., n)`` (``n`` the state dimension) and returning ``(...)``.
The exact Euclidean signed distance is used for every shape, so that a level ``-r`` of a shape's
signed distance is the shape inflated by ``r`` (a rounded rectangle for a box).

Names from the paper (Safety Verification of Model Based RL Controllers):

- ``S0`` (``initial_set``): the set of initial states the controller is started from;
- ``C`` (the unsafe set): the obstacles inflated by the robot's own radius, so that "the robot's body
  touches an obstacle" and "the state lies in C" mean the same thing.

A state may hold a heading (SafeDubinsNav-v0: ``(x, y, theta)``): its sets are :class:`PoseSet` instances,
a planar set of positions times an arc of headings, with theta treated periodically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _as_points(points: np.ndarray, dim: int) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (dim,):
        raise ValueError(f"points must have a last axis of size {dim}, got shape {p.shape}")
    return p


@dataclass(frozen=True)
class Ball:
    """Euclidean ball (a disc in 2-D): ``|s - center| <= radius``, a region of the state space (an
    obstacle, S0, the goal). A bound on the model's error is ``verifier.DisturbanceBall`` instead."""

    center: tuple[float, ...]
    radius: float

    @property
    def dim(self) -> int:
        return len(self.center)

    @property
    def lo(self) -> np.ndarray:
        """Lower corner of the bounding box (every shape has ``lo`` and ``hi``)."""
        return np.asarray(self.center, dtype=np.float64) - self.radius

    @property
    def hi(self) -> np.ndarray:
        return np.asarray(self.center, dtype=np.float64) + self.radius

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
    """Axis-aligned box (rectangle in 2-D, cuboid in 3-D): ``|s_i - center_i| <= half_extents_i``, a region
    of the state space (an obstacle, S0, the goal). A bound on the model's error is
    ``verifier.DisturbanceBox`` instead."""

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

    @property
    def lo(self) -> np.ndarray:
        """Lower corner of the bounding box."""
        cx, cy, z0 = self.base_center
        return np.array([cx - self.radius, cy - self.radius, z0], dtype=np.float64)

    @property
    def hi(self) -> np.ndarray:
        cx, cy, z0 = self.base_center
        return np.array([cx + self.radius, cy + self.radius, z0 + self.height], dtype=np.float64)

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


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Angles wrapped into ``[-pi, pi)``."""
    t = np.mod(np.asarray(theta, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(t >= np.pi, t - 2.0 * np.pi, t)  # np.mod may round up to exactly 2 pi


@dataclass(frozen=True)
class PoseSet:
    """Poses ``(p, theta)``: the position ``p`` in ``position`` (a ball or box) and the heading theta
    in the arc ``[heading_lo, heading_hi]`` taken modulo 2 pi.

    An arc of width 2 pi or more is every heading: the position set extruded over theta (an obstacle
    or a goal of a robot with a heading), whose signed distance is the position's alone. Otherwise the
    signed distance is the exact one of the product set in ``(p, theta)``, with the periodic distance
    ``|wrap(theta - mid)| - half_width`` along theta (metres and radians mixed, as on a grid).
    """

    position: Ball | Box
    heading_lo: float = -np.pi
    heading_hi: float = np.pi

    def __post_init__(self) -> None:
        if not self.heading_lo <= self.heading_hi:
            raise ValueError(
                f"PoseSet needs heading_lo <= heading_hi, got {self.heading_lo}, {self.heading_hi}"
            )

    @property
    def dim(self) -> int:
        return self.position.dim + 1

    @property
    def all_headings(self) -> bool:
        return self.heading_hi - self.heading_lo >= 2.0 * np.pi

    @property
    def lo(self) -> np.ndarray:
        """Lower corner of the bounding box; the heading bound is ``heading_lo`` as given (not
        wrapped: an arc across pi has ``hi > pi``), ``-pi`` for every heading."""
        return np.append(self.position.lo, -np.pi if self.all_headings else self.heading_lo)

    @property
    def hi(self) -> np.ndarray:
        return np.append(self.position.hi, np.pi if self.all_headings else self.heading_hi)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        p = _as_points(points, self.dim)
        d_pos = self.position.signed_distance(p[..., :-1])
        if self.all_headings:
            return d_pos
        mid, half = (self.heading_lo + self.heading_hi) / 2, (self.heading_hi - self.heading_lo) / 2
        d_ang = np.abs(wrap_angle(p[..., -1] - mid)) - half
        outside = np.hypot(np.maximum(d_pos, 0.0), np.maximum(d_ang, 0.0))
        return outside + np.minimum(np.maximum(d_pos, d_ang), 0.0)

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Uniform samples, shape ``(count, dim)``, headings wrapped into ``[-pi, pi)``."""
        pos = self.position.sample(rng, count)
        theta = wrap_angle(rng.uniform(self.heading_lo, self.heading_hi, size=count))
        return np.concatenate([pos, theta[:, None]], axis=-1)

    def volume(self) -> float:
        return self.position.volume() * min(self.heading_hi - self.heading_lo, 2.0 * np.pi)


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
        periodic_dims: the state dimensions that are angles (the heading of SafeDubinsNav-v0). Such a
            dimension is never clamped and never "left": its arena interval ``[lo, hi)`` is one period,
            states are wrapped into it (:meth:`wrap_states`), and a domain over it is periodic.
    """

    name: str
    state_names: tuple[str, ...]
    arena_lo: tuple[float, ...]
    arena_hi: tuple[float, ...]
    initial_set: Ball | Box | PoseSet
    goal: Ball | Box | PoseSet
    obstacles: tuple[Box | Cylinder | PoseSet, ...]
    robot_radius: float
    dt: float
    max_episode_steps: int
    state_lo: tuple[float, ...] | None = None
    state_hi: tuple[float, ...] | None = None
    periodic_dims: tuple[int, ...] = ()

    @property
    def dim(self) -> int:
        return len(self.state_names)

    @property
    def position_dims(self) -> tuple[int, ...]:
        """The state dimensions that are not periodic (positions), in order."""
        return tuple(i for i in range(self.dim) if i not in self.periodic_dims)

    def wrap_states(self, states: np.ndarray) -> np.ndarray:
        """``states`` with every periodic dimension wrapped into its period ``[arena_lo, arena_hi)``
        (a new float64 array; the other dimensions unchanged)."""
        p = np.array(_as_points(states, self.dim), dtype=np.float64)
        for i in self.periodic_dims:
            lo, hi = self.arena_lo[i], self.arena_hi[i]
            t = np.mod(p[..., i] - lo, hi - lo) + lo
            p[..., i] = np.where(t >= hi, t - (hi - lo), t)
        return p

    def workspace(self) -> NavGeometry:
        """The geometry over the position dimensions only (``self`` when nothing is periodic): the
        pose sets replaced by their position sets, e.g. for drawing SafeDubinsNav-v0 in the plane."""
        if not self.periodic_dims:
            return self
        keep = list(self.position_dims)

        def planar(shape: Ball | Box | Cylinder | PoseSet) -> Ball | Box | Cylinder:
            return shape.position if isinstance(shape, PoseSet) else shape

        return NavGeometry(
            name=self.name,
            state_names=tuple(self.state_names[i] for i in keep),
            arena_lo=tuple(self.arena_lo[i] for i in keep),
            arena_hi=tuple(self.arena_hi[i] for i in keep),
            initial_set=planar(self.initial_set),
            goal=planar(self.goal),
            obstacles=tuple(planar(ob) for ob in self.obstacles),
            robot_radius=self.robot_radius,
            dt=self.dt,
            max_episode_steps=self.max_episode_steps,
            state_lo=None if self.state_lo is None else tuple(self.state_lo[i] for i in keep),
            state_hi=None if self.state_hi is None else tuple(self.state_hi[i] for i in keep),
        )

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
        """Inside the arena in every position dimension (a periodic dimension is never left)."""
        p = _as_points(states, self.dim)
        keep = list(self.position_dims)
        lo, hi = np.asarray(self.arena_lo)[keep], np.asarray(self.arena_hi)[keep]
        return np.all((p[..., keep] >= lo) & (p[..., keep] <= hi), axis=-1)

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

# SafeDubinsNav-v0: the land task for a unicycle robot, state (x, y, theta); S0 is the land disc times
# the headings [-pi/4, pi/4]; the obstacles and the goal are the land ones for every heading.
DUBINS_GEOMETRY = NavGeometry(
    name="SafeDubinsNav-v0",
    state_names=("x", "y", "theta"),
    arena_lo=(*LAND_GEOMETRY.arena_lo, -np.pi),
    arena_hi=(*LAND_GEOMETRY.arena_hi, np.pi),
    initial_set=PoseSet(LAND_GEOMETRY.initial_set, -np.pi / 4, np.pi / 4),
    goal=PoseSet(LAND_GEOMETRY.goal),
    obstacles=tuple(PoseSet(box) for box in LAND_GEOMETRY.obstacles),
    robot_radius=LAND_GEOMETRY.robot_radius,
    dt=LAND_GEOMETRY.dt,
    max_episode_steps=100,
    periodic_dims=(2,),
)
