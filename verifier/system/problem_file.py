"""The problem file: YAML that runs no code, read into a :class:`~verifier.system.verify_system.
VerificationProblem` (issue 27, item 6).

    name: pendulum-window
    states: [theta, omega]
    controls: [torque]
    time: continuous            # or discrete: each dynamics line gives the next state
    dynamics: {theta: omega, omega: 2*sin(theta) + 8*torque}
    period: 0.05                # u is held over each period
    steps: 20                   # T = steps * period
    initial: {theta: [1.0, 1.175], omega: [0.0, 0.2]}   # every state: [lo, hi] or one number (a point)
    domain:  {theta: [0.5, 1.3],   omega: [-0.8, 0.3]}   # the grid's box, every state
    periodic: []                # optional
    disturbance: {omega: [-0.01, 0.01]}                 # optional: a box added to dx/dt (discrete: x_k+1)
    controller:
      file: controller.onnx     # relative to this file; .onnx, or an SB3 zip
      input:  {offset: [0.0, 0.0], scale: [1.0, 1.0]}   # optional: N reads (x - offset) * scale
      output: {scale: 1.0, offset: 0.0}                 # optional: u = scale * (N - offset)
    spec:
      type: in_box_on_window    # avoid | stay_in | in_box_on_window | goal_at_end | reach_avoid
      set: {theta: [0.0, 1.0]}  # a box over some states, the others unconstrained
      window: [0.5, 1.0]        # in_box_on_window only
      # reach_avoid: goal: SET, avoid: SET or [SET, ...];  avoid: set: SET or [SET, ...]

A SET is a box (as above), a ball ``{ball: {center: {x: 0, y: 0}, radius: 1}}`` over the states it names,
or a level set ``{level: "x**2 + y**2 - 1"}`` (negative inside). More keys: ``grid`` (nodes per axis or
"auto", the default of ``--grid``) and ``description``. A key that looks like a misspelt known key is
refused; other unknown keys are ignored with a warning.

The file is read with ``yaml.safe_load`` (no tags that build objects), and its node tree with
``yaml.compose`` for the line of every key; expressions go through the whitelisted reader of
:mod:`verifier.system.expressions`; the controller file is parsed, not executed. Every check (unknown
spec type, a state missing from ``initial`` or ``domain``, an initial box outside the domain, a function
outside the list, a controller whose sizes do not match) is done here, before any work; an error names
the key and its line.
"""

from __future__ import annotations

import difflib
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from verifier.system.controllers import Controller, read_onnx_network
from verifier.system.expressions import CONSTANTS, FUNCTIONS, ExpressionError, parse_expression
from verifier.system.plant import TIMES, Plant
from verifier.system.sets import Ball, Box, LevelSet, Union
from verifier.system.specs import SPEC_TYPES, Spec
from verifier.system.verify_system import VerificationProblem

__all__ = ["ProblemFileError", "load_problem", "read_problem", "KEYS", "MAX_FILE_BYTES"]

log = logging.getLogger(__name__)

KEYS = ("name", "states", "controls", "time", "dynamics", "period", "steps", "initial", "domain", "periodic",
        "disturbance", "controller", "spec")
EXTRA_KEYS = ("grid", "description")
REQUIRED = ("states", "controls", "dynamics", "period", "steps", "initial", "domain", "controller", "spec")
SPEC_KEYS = ("type", "set", "window", "goal", "avoid")
MAX_FILE_BYTES = 1 << 20


class ProblemFileError(ValueError):
    """A malformed problem file; the message names the file, the line and the key."""


class _Reader:
    """Checks on the loaded data, with the line of every key path from the composed node tree."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines: dict[tuple, int] = {}
        try:
            node = yaml.compose(text, Loader=yaml.SafeLoader)
            self.data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f"line {mark.line + 1}: " if mark is not None else ""
            raise ProblemFileError(f"{path}: {where}not valid YAML: {getattr(err, 'problem', err)}") from None
        if node is not None:
            self._index(node, ())

    def _index(self, node: Any, key: tuple) -> None:
        self.lines[key] = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                self.lines[(*key, str(k.value))] = k.start_mark.line + 1
                self._index(v, (*key, str(k.value)))
                self.lines[(*key, str(k.value))] = k.start_mark.line + 1
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                self._index(v, (*key, i))

    def fail(self, key: tuple, message: str) -> ProblemFileError:
        line = None
        for n in range(len(key), -1, -1):
            if key[:n] in self.lines:
                line = self.lines[key[:n]]
                break
        dotted = ".".join(str(k) for k in key) or "(top level)"
        where = f"line {line}: " if line else ""
        return ProblemFileError(f"{self.path}: {where}{dotted}: {message}")

    def get(self, key: tuple, required: bool = True) -> Any:
        value: Any = self.data
        for k in key:
            if not isinstance(value, dict) or k not in value:
                if required:
                    raise self.fail(key[:-1], f"missing the key {key[-1]!r}")
                return None
            value = value[k]
        return value

    def number(self, key: tuple, value: Any, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {value!r}")
        v = float(value)
        if np.isnan(v) or (positive and not (np.isfinite(v) and v > 0)):
            raise self.fail(key, f"expected a {'positive finite ' if positive else ''}number, got {value!r}")
        return v

    def names(self, key: tuple, required: bool = True) -> list[str]:
        value = self.get(key, required)
        if value is None:
            return []
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(key, f"expected a list of names, got {value!r}")
        for v in value:
            if not v.isidentifier() or v in FUNCTIONS or v in CONSTANTS or v.startswith("_"):
                raise self.fail(key, f"{v!r} cannot be a name (an identifier, not a function, pi or e)")
        if len(set(value)) != len(value):
            raise self.fail(key, f"names must be distinct, got {value}")
        return value

    def interval(self, key: tuple, value: Any, allow_point: bool) -> tuple[float, float]:
        if allow_point and not isinstance(value, (list, bool)) and isinstance(value, (int, float)):
            v = self.number(key, value)
            return v, v
        if not isinstance(value, list) or len(value) != 2:
            raise self.fail(key, f"expected [lo, hi]{' or a number' if allow_point else ''}, got {value!r}")
        lo, hi = (self.number((*key, i), v) for i, v in enumerate(value))
        if lo > hi:
            raise self.fail(key, f"lo ({lo:g}) > hi ({hi:g})")
        return lo, hi

    def box(self, key: tuple, value: Any, states: list[str], every: bool, allow_point: bool = False,
            periods: np.ndarray | None = None) -> Box:
        if not isinstance(value, dict):
            raise self.fail(key, f"expected a box {{state: [lo, hi], ...}}, got {value!r}")
        unknown = [k for k in value if k not in states]
        if unknown:
            raise self.fail((*key, str(unknown[0])), f"{unknown[0]!r} is not a state ({', '.join(states)})")
        missing = [s for s in states if s not in value]
        if every and missing:
            raise self.fail(key, f"the box must name every state; missing: {', '.join(missing)}")
        lo, hi = np.full(len(states), -np.inf), np.full(len(states), np.inf)
        for k, s in enumerate(states):
            if s in value:
                lo[k], hi[k] = self.interval((*key, s), value[s], allow_point)
                if every and not (np.isfinite(lo[k]) and np.isfinite(hi[k])):
                    raise self.fail((*key, s), "bounds must be finite")
        return Box(lo, hi, periods if periods is not None else np.zeros(0))

    def set(self, key: tuple, value: Any, states: list[str], periods: np.ndarray, union: bool) -> Any:
        if union and isinstance(value, list):
            if not value:
                raise self.fail(key, "an empty list of sets")
            return Union(tuple(self.set((*key, i), v, states, periods, False) for i, v in enumerate(value)))
        if isinstance(value, dict) and "ball" in value:
            ball = value["ball"]
            if not isinstance(ball, dict) or set(ball) != {"center", "radius"} or not isinstance(
                    ball["center"], dict) or not ball["center"]:
                raise self.fail((*key, "ball"), "expected {center: {state: value, ...}, radius: r}")
            dims = []
            for s in ball["center"]:
                if s not in states:
                    raise self.fail((*key, "ball", "center", str(s)), f"{s!r} is not a state")
                dims.append(states.index(s))
            centre = np.array([self.number((*key, "ball", "center", s), ball["center"][s])
                               for s in ball["center"]])
            return Ball(centre, self.number((*key, "ball", "radius"), ball["radius"], positive=True),
                        tuple(dims), periods)
        if isinstance(value, dict) and "level" in value:
            try:
                return LevelSet(parse_expression(value["level"], states))
            except ExpressionError as err:
                raise self.fail((*key, "level"), str(err)) from None
        box = self.box(key, value, states, every=False, periods=periods)
        if not box.constrained.any():
            raise self.fail(key, "a box over at least one state")
        return box


def _controller(r: _Reader, base: Path, n: int, m: int, zip_loader: Callable[[Path], Any] | None,
                probe: np.ndarray) -> Controller:
    spec = r.get(("controller",))
    if not isinstance(spec, dict):
        raise r.fail(("controller",), "expected {file: ..., input: ..., output: ...}")
    for k in spec:
        if k not in ("file", "input", "output"):
            raise r.fail(("controller", str(k)), "unknown key; valid: file, input, output")
    file = r.get(("controller", "file"))
    if not isinstance(file, str):
        raise r.fail(("controller", "file"), f"expected a file name, got {file!r}")
    path = (base / file).resolve()
    if not path.is_file():
        raise r.fail(("controller", "file"), f"no such file: {path}")

    def vec(key: tuple, size: int, default: float) -> np.ndarray:
        value = r.get(key, required=False)
        if value is None:
            return np.full(size, default)
        if isinstance(value, list):
            if len(value) != size:
                raise r.fail(key, f"expected {size} numbers, got {len(value)}")
            return np.array([r.number((*key, i), v) for i, v in enumerate(value)])
        return np.full(size, r.number(key, value))

    maps = {}
    for side, size in (("input", n), ("output", m)):
        value = r.get(("controller", side), required=False)
        if value is not None and (not isinstance(value, dict) or set(value) - {"offset", "scale"}):
            raise r.fail(("controller", side), "expected {offset: ..., scale: ...}")
        maps[side] = (vec(("controller", side, "offset"), size, 0.0),
                      vec(("controller", side, "scale"), size, 1.0))
    suffix = path.suffix.lower()
    try:
        if suffix == ".onnx":
            network = read_onnx_network(path)
            if network.n_in != n:
                raise ValueError(f"the network reads {network.n_in} inputs; the plant has {n} states")
        elif suffix == ".zip":
            if zip_loader is None:
                raise ValueError("an SB3 zip needs a loader (the CLI gives one)")
            network = zip_loader(path)
        else:
            raise ValueError(f"controller files are .onnx or an SB3 .zip, got {path.name}")
        ctrl = Controller(network, maps["input"][0], maps["input"][1], maps["output"][1], maps["output"][0],
                          source=str(path))
        ctrl.check(n, m, probe)
    except (ValueError, OSError, ImportError) as err:
        raise r.fail(("controller", "file"), str(err)) from None
    return ctrl


def read_problem(path: str | os.PathLike[str], *, zip_loader: Callable[[Path], Any] | None = None
                 ) -> tuple[VerificationProblem, dict[str, Any]]:
    """The problem of the file and its extra keys (``grid``, ``description``); see the module docstring.
    ``zip_loader`` maps an SB3 zip's path to a vectorised policy (the CLI passes the safe loader)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"problem file not found: {path}")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise ProblemFileError(f"{path}: larger than {MAX_FILE_BYTES} bytes")
    r = _Reader(path, path.read_text(encoding="utf-8"))
    if not isinstance(r.data, dict):
        raise ProblemFileError(f"{path}: expected a mapping of keys at the top level")
    for k in r.data:
        if k in KEYS or k in EXTRA_KEYS:
            continue
        close = difflib.get_close_matches(str(k), KEYS + EXTRA_KEYS, n=1, cutoff=0.75)
        if close:
            raise r.fail((str(k),), f"unknown key; did you mean {close[0]!r}?")
        log.warning("%s: ignoring the unknown key %r", path, k)
    for k in REQUIRED:
        r.get((k,))
    states, controls = r.names(("states",)), r.names(("controls",))
    if not states:
        raise r.fail(("states",), "at least one state")
    if set(states) & set(controls):
        raise r.fail(("controls",), f"a name is both a state and a control: {set(states) & set(controls)}")
    time_kind = r.get(("time",), required=False) or "continuous"
    if time_kind not in TIMES:
        raise r.fail(("time",), f"expected one of {', '.join(TIMES)}, got {time_kind!r}")
    dyn = r.get(("dynamics",))
    if not isinstance(dyn, dict):
        raise r.fail(("dynamics",), "expected one expression per state, {state: expression}")
    for k in dyn:
        if k not in states:
            raise r.fail(("dynamics", str(k)), f"{k!r} is not a state ({', '.join(states)})")
    exprs = []
    for s in states:
        if s not in dyn:
            raise r.fail(("dynamics",), f"missing the expression of {s!r}")
        try:
            exprs.append(parse_expression(dyn[s], [*states, *controls]))
        except ExpressionError as err:
            raise r.fail(("dynamics", s), str(err)) from None
    period = r.number(("period",), r.get(("period",)), positive=True)
    steps_v = r.get(("steps",))
    if isinstance(steps_v, bool) or not isinstance(steps_v, int) or steps_v < 1:
        raise r.fail(("steps",), f"expected an integer >= 1, got {steps_v!r}")
    periodic = r.names(("periodic",), required=False)
    for p in periodic:
        if p not in states:
            raise r.fail(("periodic",), f"{p!r} is not a state")
    domain = r.box(("domain",), r.get(("domain",)), states, every=True)
    for k, s in enumerate(states):
        if domain.lo[k] >= domain.hi[k]:
            raise r.fail(("domain", s), "the domain needs lo < hi")
    per_idx = tuple(states.index(p) for p in periodic)
    periods = np.zeros(len(states))
    for d in per_idx:
        periods[d] = domain.hi[d] - domain.lo[d]
    initial = r.box(("initial",), r.get(("initial",)), states, every=True, allow_point=True)
    for k, s in enumerate(states):
        if initial.lo[k] < domain.lo[k] or initial.hi[k] > domain.hi[k]:
            raise r.fail(("initial", s), f"[{initial.lo[k]:g}, {initial.hi[k]:g}] is outside the domain "
                                         f"[{domain.lo[k]:g}, {domain.hi[k]:g}]")
    dist = r.get(("disturbance",), required=False)
    d_lo, d_hi = np.zeros(len(states)), np.zeros(len(states))
    if dist is not None:
        dbox = r.box(("disturbance",), dist, states, every=False)
        finite = np.isfinite(dbox.lo) & np.isfinite(dbox.hi)
        d_lo, d_hi = np.where(finite, dbox.lo, 0.0), np.where(finite, dbox.hi, 0.0)
    plant = Plant.from_expressions(states, controls, exprs, Box(domain.lo, domain.hi), time=time_kind,
                                   periodic=per_idx, disturbance_lo=d_lo, disturbance_hi=d_hi)
    spec = _spec(r, states, periods, steps_v * period)
    corners = np.array([[domain.hi[k] if (c >> k) & 1 else domain.lo[k] for k in range(len(states))]
                        for c in range(2 ** len(states))])
    probe = np.concatenate([corners, 0.5 * (domain.lo + domain.hi)[None, :], initial.lo[None, :]])
    controller = _controller(r, path.parent, len(states), len(controls), zip_loader, probe)
    try:
        u = controller(probe)
        xdot = plant.rhs(probe, u)
    except Exception as err:  # noqa: BLE001 - any failure of the user's functions is reported with its key
        raise r.fail(("dynamics",), f"evaluating the dynamics failed: {err}") from None
    if not np.all(np.isfinite(xdot[-2:])):
        raise r.fail(("dynamics",), "the dynamics are not finite at the domain's centre or X0's corner")
    name = r.get(("name",), required=False) or path.stem
    extras = {"grid": _grid(r), "description": r.get(("description",), required=False)}
    try:
        problem = VerificationProblem(plant, controller, initial, spec, period, steps_v, name=str(name))
    except ValueError as err:
        raise ProblemFileError(f"{path}: {err}") from None
    return problem, extras


def _grid(r: _Reader) -> Any:
    g = r.get(("grid",), required=False)
    if g is None or g == "auto":
        return g
    if isinstance(g, int) and not isinstance(g, bool) and g >= 3:
        return g
    if isinstance(g, list) and all(isinstance(v, int) and not isinstance(v, bool) and v >= 3 for v in g):
        return tuple(g)
    raise r.fail(("grid",), f"expected 'auto', an integer >= 3 or a list of them, got {g!r}")


def _spec(r: _Reader, states: list[str], periods: np.ndarray, horizon: float) -> Spec:
    spec = r.get(("spec",))
    if not isinstance(spec, dict):
        raise r.fail(("spec",), "expected {type: ..., set: ...}")
    for k in spec:
        if k not in SPEC_KEYS:
            raise r.fail(("spec", str(k)), f"unknown key; valid: {', '.join(SPEC_KEYS)}")
    kind = r.get(("spec", "type"))
    if kind not in SPEC_TYPES:
        raise r.fail(("spec", "type"), f"unknown spec type {kind!r}; valid: {', '.join(SPEC_TYPES)}")
    need = {"reach_avoid": ("goal", "avoid"), "in_box_on_window": ("set", "window")}.get(kind, ("set",))
    for k in spec:
        if k != "type" and k not in need:
            raise r.fail(("spec", str(k)), f"a {kind} spec takes {', '.join(need)}, not {k!r}")
    sets = {}
    for k in need:
        value = r.get(("spec", k))
        if k == "window":
            t1, t2 = r.interval(("spec", "window"), value, allow_point=False)
            if t1 < 0 or t2 > horizon + 1e-12:
                raise r.fail(("spec", "window"), f"[{t1:g}, {t2:g}] is not inside [0, T = {horizon:g}]")
            sets["window"] = (t1, t2)
        else:
            sets[k] = r.set(("spec", k), value, states, periods, union=(k == "avoid" or kind == "avoid"))
    return Spec(kind, **sets)


def load_problem(path: str | os.PathLike[str], *,
                 zip_loader: Callable[[Path], Any] | None = None) -> VerificationProblem:
    """The :class:`VerificationProblem` of a problem file (see :func:`read_problem`)."""
    return read_problem(path, zip_loader=zip_loader)[0]
