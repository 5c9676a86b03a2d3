"""Environment configurations as data: frozen dataclasses with JSON-safe ``to_dict`` / ``from_dict``.

Every SafeNav env is configured by one frozen dataclass (``LandNavConfig``, ``AerialNavConfig``,
``DubinsNavConfig``, subclasses of :class:`NavConfig`); its fields are exactly the keyword arguments
of ``gym.make``::

    env = gym.make("SafeLandNav-v0", robot_radius=0.15, friction_depth=0.5, max_episode_steps=80)
    env.unwrapped.config          # the full dict that rebuilds it: gym.make(env_id, **config)

Shapes are given as the classes of :mod:`safe_nav_envs.geometry` or as plain dicts of the same fields,
``{"type": "box", "center": [...], "half_extents": [...]}``, ``{"type": "ball", "center": [...],
"radius": r}``, ``{"type": "cylinder", "base_center": [...], "radius": r, "height": h}``. An invalid
configuration raises ``ValueError`` naming the field and the problem.

The helpers here let a run folder record the configuration of the env it was made for
(:func:`save_env_config`), a CLI read one (:func:`load_env_config`, ``--env-config FILE.json``),
code compare a recorded one with an env (:func:`check_env_config`) or fingerprint it
(:func:`config_hash`), and build an env from one (:func:`make_env`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np

from safe_nav_envs.geometry import Ball, Box, Cylinder, NavGeometry

Shape = Ball | Box | Cylinder
SHAPE_TYPES: dict[str, type] = {"ball": Ball, "box": Box, "cylinder": Cylinder}
C = TypeVar("C", bound="NavConfig")


# ---------------------------------------------------------------- shapes <-> plain dicts
def shape_to_dict(shape: Shape) -> dict[str, Any]:
    """``shape`` as a JSON-safe dict with a ``"type"`` key (plain floats and lists)."""
    for name, cls in SHAPE_TYPES.items():
        if type(shape) is cls:
            out: dict[str, Any] = {"type": name}
            for f in dataclasses.fields(shape):
                value = getattr(shape, f.name)
                out[f.name] = [float(v) for v in value] if isinstance(value, tuple) else float(value)
            return out
    raise TypeError(f"not a SafeNav shape: {shape!r}")


def shape_from_dict(data: Mapping[str, Any] | Shape, where: str = "shape") -> Shape:
    """A shape from its dict (see the module docstring); a shape instance is returned as it is.

    Raises:
        ValueError: naming ``where``, for an unknown type, a missing or unknown field, or a value
            that is not a number (or a list of numbers).
    """
    if isinstance(data, Ball | Box | Cylinder):
        return data
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must be a Box, Ball or Cylinder or a dict with a 'type', got {data!r}")
    kind = data.get("type")
    if kind not in SHAPE_TYPES:
        raise ValueError(f"{where}: 'type' must be one of {sorted(SHAPE_TYPES)}, got {kind!r}")
    cls = SHAPE_TYPES[kind]
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - {"type", *names})
    missing = [n for n in names if n not in data]
    if unknown or missing:
        raise ValueError(
            f"{where} ({kind}): needs exactly the fields {names}; missing {missing}, unknown {unknown}"
        )
    values: dict[str, Any] = {}
    for n in names:
        value = data[n]
        values[n] = (
            _vector(value, f"{where}.{n}")
            if isinstance(value, Sequence | np.ndarray)
            else _number(value, f"{where}.{n}")
        )
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from err


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{where} must be a number, got {value!r}")
    return float(value)


def _vector(value: Any, where: str, length: int | None = None) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ValueError(f"{where} must be a list of numbers, got {value!r}")
    out = tuple(_number(v, f"{where}[{i}]") for i, v in enumerate(value))
    if length is not None and len(out) != length:
        raise ValueError(f"{where} must have {length} entries, got {len(out)}")
    return out


def shape_numbers(shape: Shape) -> dict[str, float]:
    """Every number of ``shape`` by field name (``center[0]``, ``radius``, ...), for checks."""
    out: dict[str, float] = {}
    for f in dataclasses.fields(shape):
        value = getattr(shape, f.name)
        if isinstance(value, tuple):
            out.update({f"{f.name}[{i}]": float(v) for i, v in enumerate(value)})
        else:
            out[f.name] = float(value)
    return out


def check_shape(shape: Shape, where: str, types: tuple[type, ...], dim: int) -> None:
    """Raise ``ValueError`` unless ``shape`` is one of ``types``, of dimension ``dim``, with finite
    numbers and positive sizes (radius, height, half-extents)."""
    if not isinstance(shape, types):
        names = " or ".join(t.__name__ for t in types)
        raise ValueError(f"{where} must be a {names}, got a {type(shape).__name__}")
    if shape.dim != dim:
        raise ValueError(f"{where} must be {dim}-D, got a {shape.dim}-D {type(shape).__name__}")
    for name, value in shape_numbers(shape).items():
        if not math.isfinite(value):
            raise ValueError(f"{where}.{name} must be finite, got {value}")
    sizes = {
        k: v
        for k, v in shape_numbers(shape).items()
        if k.split("[")[0] in ("radius", "height", "half_extents")
    }
    for name, value in sizes.items():
        if value <= 0.0:
            raise ValueError(f"{where}.{name} must be positive (a size), got {value}")


def shape_distance(a: Shape, b: Shape) -> float:
    """Euclidean distance between two shapes (0.0 where they intersect), exact for the pairs used:
    a ball and anything, two boxes, a box and a cylinder."""
    if isinstance(b, Ball) and not isinstance(a, Ball):
        a, b = b, a
    if isinstance(a, Ball):  # the distance from the centre to b, less the radius
        return max(float(b.signed_distance(np.asarray(a.center, dtype=np.float64))) - a.radius, 0.0)
    if isinstance(a, Cylinder) and isinstance(b, Box):
        a, b = b, a
    if isinstance(a, Box) and isinstance(b, Box):
        gap = np.abs(np.subtract(a.center, b.center)) - np.add(a.half_extents, b.half_extents)
        return float(np.linalg.norm(np.maximum(gap, 0.0)))
    if isinstance(a, Box) and isinstance(b, Cylinder):  # a product of a rectangle and an interval each
        cx, cy, z0 = b.base_center
        rect = Box(a.center[:2], a.half_extents[:2])
        radial = max(float(rect.signed_distance(np.array([cx, cy]))) - b.radius, 0.0)
        lo, hi = a.lo[2], a.hi[2]
        axial = max(z0 - hi, lo - (z0 + b.height), 0.0)
        return float(math.hypot(radial, axial))
    raise TypeError(f"no distance between a {type(a).__name__} and a {type(b).__name__}")


# ---------------------------------------------------------------- physical ranges
# The dynamics parameters' physical ranges: a value outside is a configuration error (a drift of 1e9 m/s
# moves the robot 1e8 m in one step), refused before any env, grid or solve is built. The robots'
# commanded speed is at most 1 m/s; a drift or wind ten times that is already beyond any task here.
PHYSICAL_RANGES: dict[str, tuple[float, float, str]] = {
    "drift_speed": (0.0, 10.0, "m/s"),
    "wind_speed": (0.0, 10.0, "m/s"),
    "wind_scale_height": (1e-3, 1e4, "m"),
    "friction_patch_width": (1e-3, 1e4, "m"),
    "robot_radius": (0.0, 100.0, "m"),
    "max_episode_steps": (1, 1_000_000, "steps"),
}
ARENA_LIMIT = 1e6  # m: every arena bound lies within +-ARENA_LIMIT (the observation space stays finite)


def check_physical_ranges(config: Any) -> None:
    """Raise ``ValueError`` naming the field, its range and unit, for a parameter of ``config`` (a
    :class:`NavConfig`) outside :data:`PHYSICAL_RANGES`, or an arena bound beyond ``ARENA_LIMIT``."""
    for name, (lo, hi, unit) in PHYSICAL_RANGES.items():
        value = getattr(config, name, None)
        if value is not None and not lo <= value <= hi:
            raise ValueError(f"{name} = {value!r} is outside its physical range [{lo:g}, {hi:g}] {unit}: a "
                             "configuration error")
    for name in ("arena_lo", "arena_hi"):
        bounds = getattr(config, name, None)
        if bounds is not None and any(abs(b) > ARENA_LIMIT for b in bounds):
            raise ValueError(f"{name} = {list(bounds)} lies beyond +-{ARENA_LIMIT:g} m: configuration error")


# ---------------------------------------------------------------- the configuration base class
def _kind(default: Any) -> str:
    if isinstance(default, Ball | Box | Cylinder):
        return "shape"
    if isinstance(default, tuple) and default and all(isinstance(v, Ball | Box | Cylinder) for v in default):
        return "shapes"
    if isinstance(default, tuple):
        return "vector"
    if isinstance(default, bool):
        raise TypeError("bool config fields are not supported")
    if isinstance(default, int):
        return "int"
    return "float"


@dataclasses.dataclass(frozen=True)
class NavConfig:
    """Base class of the env configurations; subclasses declare the fields, all with defaults.

    Each field's kind is read from its default: a shape, a tuple of shapes, a tuple of numbers (of
    fixed length), an int or a float. Values are coerced on construction (dicts to shapes, lists to
    tuples, numbers to float) and then checked by :meth:`validate`; every problem raises
    ``ValueError`` naming the field.
    """

    env_id: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            kind = _kind(f.default)
            if kind == "shape":
                value = shape_from_dict(value, f.name)
            elif kind == "shapes":
                if isinstance(value, Mapping | Ball | Box | Cylinder) or not isinstance(value, Sequence):
                    raise ValueError(f"{f.name} must be a list of shapes, got {value!r}")
                value = tuple(shape_from_dict(v, f"{f.name}[{i}]") for i, v in enumerate(value))
            elif kind == "vector":
                value = _vector(value, f.name, len(f.default))
            elif kind == "int":
                if isinstance(value, bool) or not isinstance(value, int | np.integer):
                    raise ValueError(f"{f.name} must be an integer, got {value!r}")
                value = int(value)
            else:
                value = _number(value, f.name)
            object.__setattr__(self, f.name, value)
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            numbers = value if isinstance(value, tuple) and _kind(f.default) == "vector" else (value,)
            for v in numbers:
                if isinstance(v, float) and not math.isfinite(v):
                    raise ValueError(f"{f.name} must be finite, got {value}")
        self.validate()
        check_physical_ranges(self)

    # ---------------------------------------------------------------- checks
    def validate(self) -> None:
        """Check the configuration; subclasses extend it (call ``super().validate()``)."""

    def check_common(
        self,
        obstacle_types: tuple[type, ...],
        dim: int,
        margin: float,
    ) -> None:
        """The checks every navigation task shares, for the fields ``obstacles``, ``initial_set``,
        ``goal``, ``arena_lo``, ``arena_hi``, ``robot_radius`` and ``max_episode_steps``.

        ``margin`` is the robot radius: S0 and the goal must keep more than it from every obstacle
        (they must not overlap the unsafe set C, the obstacles inflated by the robot radius).
        """
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        lo, hi = np.asarray(values["arena_lo"]), np.asarray(values["arena_hi"])
        if lo.size != dim or hi.size != dim:
            raise ValueError(f"arena_lo and arena_hi must have {dim} entries")
        if not np.all(lo < hi):
            raise ValueError(
                f"arena_lo must lie below arena_hi in every dimension, got {lo.tolist()} and {hi.tolist()}"
            )
        if not values["robot_radius"] > 0.0:
            raise ValueError(f"robot_radius must be positive (a size), got {values['robot_radius']}")
        if values["max_episode_steps"] < 1:
            raise ValueError(f"max_episode_steps must be at least 1, got {values['max_episode_steps']}")
        if not values["obstacles"]:
            raise ValueError("obstacles must hold at least one obstacle")
        for i, ob in enumerate(values["obstacles"]):
            check_shape(ob, f"obstacles[{i}]", obstacle_types, dim)
        for name, what in (("initial_set", "S0"), ("goal", "the goal")):
            shape = values[name]
            check_shape(shape, name, (Ball, Box), dim)
            s_lo, s_hi = shape.lo, shape.hi
            if not (np.all(s_lo >= lo) and np.all(s_hi <= hi)):
                raise ValueError(
                    f"{name}: {what} (bounds {s_lo.tolist()} to {s_hi.tolist()}) is not inside the arena "
                    f"[{lo.tolist()}, {hi.tolist()}]"
                )
            if name == "goal" and shape_distance(shape, values["initial_set"]) <= 0.0:
                raise ValueError("goal: the goal overlaps S0 (initial_set): an episode starting there would "
                                 "end at its first step; move the goal out of S0")
            for i, ob in enumerate(values["obstacles"]):
                gap = shape_distance(shape, ob)
                if gap <= margin:
                    raise ValueError(
                        f"{name}: {what} overlaps obstacles[{i}] inflated by the robot radius {margin} "
                        f"(distance {gap:.4f} <= {margin}); it must lie in free space"
                    )

    # ---------------------------------------------------------------- (de)serialisation
    def to_dict(self) -> dict[str, Any]:
        """The configuration as a JSON-safe dict: plain floats, ints and lists, shapes as dicts."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            kind = _kind(f.default)
            if kind == "shape":
                out[f.name] = shape_to_dict(value)
            elif kind == "shapes":
                out[f.name] = [shape_to_dict(v) for v in value]
            elif kind == "vector":
                out[f.name] = [float(v) for v in value]
            else:
                out[f.name] = value
        return out

    @classmethod
    def from_dict(cls: type[C], data: Mapping[str, Any] | None = None, **overrides: Any) -> C:
        """Build from a (possibly partial) dict and keyword overrides; missing fields keep their
        defaults. Raises ``ValueError`` for an unknown key (naming it) or an invalid value."""
        merged = {**(data or {}), **overrides}
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(merged) - set(names))
        if unknown:
            raise ValueError(f"unknown {cls.env_id or cls.__name__} parameter(s) {unknown}; known: {names}")
        return cls(**merged)

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    def geometry(self) -> NavGeometry:
        """The task geometry this configuration describes."""
        raise NotImplementedError

    def geometry_from(self, template: NavGeometry) -> NavGeometry:
        """``template`` with this configuration's fields of the same names (the arena, S0, the goal,
        the obstacles, the robot radius, the time limit); ``template`` itself when nothing differs."""
        names = {f.name for f in dataclasses.fields(template)} & set(self.parameter_names())
        g = dataclasses.replace(template, **{n: getattr(self, n) for n in names})
        return template if g == template else g


# ---------------------------------------------------------------- env ids, files and run folders
def config_class(env_id: str) -> type[NavConfig]:
    """The configuration class of a registered SafeNav env id (``"pkg:Id-v0"`` accepted)."""
    import gymnasium as gym

    from safe_nav_envs.registration import register_envs

    register_envs()
    spec = gym.spec(env_id)
    entry = spec.entry_point
    if isinstance(entry, str):
        from gymnasium.envs.registration import load_env_creator

        entry = load_env_creator(entry)
    cls = getattr(entry, "config_class", None)
    if not (isinstance(cls, type) and issubclass(cls, NavConfig)):
        raise ValueError(f"{env_id} is not a configurable SafeNav env")
    return cls


def env_config(
    env_id: str, config: Mapping[str, Any] | NavConfig | None = None, **overrides: Any
) -> dict[str, Any]:
    """The full, validated, JSON-safe configuration of ``env_id`` with ``config`` and ``overrides``
    applied over the defaults (what ``gym.make(env_id, **env_config(...))`` builds)."""
    cls = config_class(env_id)
    if isinstance(config, NavConfig):
        if not isinstance(config, cls):
            raise ValueError(f"a {type(config).__name__} does not configure {env_id}")
        config = config.to_dict()
    return cls.from_dict(config, **overrides).to_dict()


def config_hash(env_id: str, config: Mapping[str, Any] | NavConfig | None = None) -> str:
    """A short, stable fingerprint (16 hex digits of a SHA-256) of ``env_id`` and its full
    configuration: equal for equal envs, whatever the order or spelling (dicts or shapes, partial or
    full) the configuration was given in. For run folders and reports that must match their env."""
    canonical = json.dumps({"env_id": env_id, "config": env_config(env_id, config)}, sort_keys=True)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:16]


def make_env(env_id: str, config: Mapping[str, Any] | NavConfig | None = None, **kwargs: Any) -> Any:
    """``gym.make(env_id, **config, **kwargs)`` with the configuration validated first; other
    ``gym.make`` arguments (``render_mode``, ``disable_env_checker``) may be among ``kwargs``.

    ``config`` None, or the env's default configuration, with no parameter among ``kwargs``: exactly
    ``gym.make(env_id, **kwargs)``. An env id that is not a configurable SafeNav env (an env registered
    by a user): ``gym.make(env_id, **config, **kwargs)`` as given."""
    import gymnasium as gym

    try:
        cls = config_class(env_id)
    except (ValueError, gym.error.Error):
        return gym.make(env_id, **dict(config or {}), **kwargs)
    names = set(cls.parameter_names())
    params = {k: v for k, v in kwargs.items() if k in names}
    rest = {k: v for k, v in kwargs.items() if k not in names}
    if not params and (config is None or config_hash(env_id, config) == config_hash(env_id)):
        return gym.make(env_id, **rest)
    return gym.make(env_id, **env_config(env_id, config, **params), **rest)


def save_env_config(
    path: str | os.PathLike[str], env_id: str, config: Mapping[str, Any] | NavConfig | None = None
) -> dict[str, Any]:
    """Write ``{"env_id": ..., "config": {...full configuration...}}`` to ``path`` (JSON); returns it."""
    record = {"env_id": env_id, "config": env_config(env_id, config)}
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(record, fh, indent=2)
        fh.write("\n")
    return record


def load_env_config(
    path: str | os.PathLike[str], env_id: str | None = None
) -> tuple[str | None, dict[str, Any]]:
    """Read an env configuration file: ``{"env_id": ..., "config": {...}}`` (what
    :func:`save_env_config` writes) or a plain dict of parameters (``--env-config FILE.json``).

    Returns ``(env_id, config)``: the file's env id (or ``env_id`` when it has none), and the
    parameters, validated against that env (the full configuration) when the env id is known.

    Raises:
        ValueError: a file that is not JSON or not an object, a file for another env than ``env_id``,
            or an invalid configuration.
    """
    from safe_nav_core.limits import MAX_JSON_BYTES, regular_file

    if not regular_file(path, "env configuration file", MAX_JSON_BYTES):
        raise FileNotFoundError(f"env configuration file not found: {path}")
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not a JSON file ({err})") from err
    except RecursionError:
        raise ValueError(f"{path}: the env configuration file is nested too deeply to be read (JSON arrays "
                         "or objects inside each other thousands of levels deep): not a configuration"
                         ) from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: an env configuration must be a JSON object, got {type(data).__name__}")
    file_env = None
    if "config" in data and set(data) <= {"env_id", "config"}:
        file_env, data = data.get("env_id"), data["config"]
        if not isinstance(data, dict):
            raise ValueError(f"{path}: 'config' must be a JSON object")
    if file_env is not None and env_id is not None and file_env != env_id:
        raise ValueError(f"{path}: configuration of {file_env!r}, not {env_id!r}")
    chosen = file_env or env_id
    if chosen is None:
        return None, dict(data)
    try:
        return chosen, env_config(chosen, data)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err


def check_env_config(recorded: Mapping[str, Any], env: Any, what: str = "this file") -> None:
    """Raise ``ValueError`` unless ``env`` (a SafeNav env, wrapped or not) has exactly the
    configuration ``recorded`` (a full dict, or ``{"env_id", "config"}`` as saved); names the fields
    that differ."""
    unwrapped = getattr(env, "unwrapped", env)
    config = recorded.get("config", recorded) if set(recorded) <= {"env_id", "config"} else recorded
    env_id = recorded.get("env_id") if "config" in recorded else None
    own_id = unwrapped.geometry.name
    if env_id is not None and env_id != own_id:
        raise ValueError(f"{what} was made for {env_id!r}, not {own_id!r}")
    full = env_config(own_id, config)
    differ = sorted(k for k in full if full[k] != unwrapped.config.get(k))
    if differ:
        raise ValueError(f"{what} was made for another configuration of {own_id}: {differ} differ")
