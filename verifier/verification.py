"""Safety verification of a closed loop (paper section 3.2): a three-valued verdict, the BRT and S_safe.

Names from the paper, defined once here:

- S0: the set of initial states; C: the unsafe set (obstacles inflated by the robot's radius);
- FRT (forward reachable tube): every state the augmented closed loop can reach from S0 within the
  horizon T under some disturbance within the error bound. The controller is safe iff FRT n C = {}.
- BRT (backward reachable tube) of C: every state from which some disturbance drives the closed loop
  into C within T. S_unsafe = BRT n S0 and S_safe = S0 minus S_unsafe: the starts from which even an
  unsafe controller stays safe.

The verdict, as verification tools report it (proved / falsified / unknown):

- ``"unsafe"``: a concrete counterexample exists, a start in S0 and a disturbance sequence within the
  bound whose augmented learnt-model rollout, at the env's dt, enters C within T (stored, replayable);
- ``"safe"``: one of the two routes proves it (``verifier.verdict``): the FRT route (the FRT misses C by
  more than its resolution band and every rollout stays in it) or the BRT route (S0 keeps from the BRT by
  more than the BRT's band, and the BRT's self-checks pass), with no counterexample and no contradiction
  from the other tube; ``report.route`` names the route, ``report.routes`` both, with clearances and bands;
- ``"inconclusive"``: anything else; ``reasons`` says why and what to do, ``safe_fraction`` how much of
  S0 is still verified safe (S_safe).

The search for counterexamples (``verifier.counterexample``) rolls the closed loop out under nominal,
corner, switching and value-guided disturbances (``verifier.value_adversary``: the BRT's own worst case),
then a gradient attack. S_safe agrees with every rollout seen: a colliding start that the BRT called safe
removes its traced sliver, widened by the band, from S_safe (``verifier.exclusions``).

Level sets: ``l_C`` and ``l_0`` are the signed distances to C and S0 (negative inside); the FRT is
``{W <= 0}`` and the BRT ``{V <= 0}`` (solver conventions in ``verifier.levelset.solver``). The closed
loop is the one the env executes (``verifier.closed_loop.ClosedLoop``): actions processed as the env
processes them, states clamped at the env's hard bounds, and the grid never extends past those bounds.
"""

from __future__ import annotations

import copy
import json
import logging
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav_core.interfaces import DynamicsModel, StatePolicy
from safe_nav_core.io import atomic_write, atomic_write_text
from safe_nav_core.progress import phase
from safe_nav_envs.geometry import NavGeometry
from verifier import counterexample as cex_search
from verifier import exclusions as excl
from verifier import fingerprint as fp
from verifier import report_checks, solve_cost
from verifier.arguments import check_verify_arguments
from verifier.closed_loop import ClosedLoop, TrueStep, disturbance_from_bound, periodic_difference
from verifier.ground_truth import sample_starts
from verifier.levelset.grid import Grid
from verifier.levelset.solver import GridTooLargeError, NonFiniteValueError, brt, estimate_memory, frt
from verifier.rollouts import corner_signs
from verifier.self_checks import brt_completeness, brt_value_consistency, frt_containment
from verifier.value_adversary import ValueAdversary, save_times
from verifier.verdict import (
    TubeCheck,
    brt_clearance,
    brt_resolution_band,
    brt_route,
    clearance,
    frt_route,
    judge,
    resolution_band,
    tube_check,
)

log = logging.getLogger(__name__)

REPORT_VERSION = 2
VERDICTS = ("safe", "unsafe", "inconclusive")
GRID_MARGIN_CELLS = 4  # grid = arena grown by this many cells on every side without a hard bound
DEFAULT_RESOLUTION = {2: 201, 3: 81}
AUTO_RESOLUTIONS = {2: (201, 301, 401, 601, 801), 3: (81, 121, 161)}
SEARCH_STARTS = 256  # S0 samples the counterexample search and the self-checks start from
BRT_STARTS = 64  # plus up to this many S0 grid nodes inside the BRT (the likeliest counterexamples)
ADVERSARY_CELLS = 3  # the value adversary starts from every S0 node within this many cells of the BRT ...
ADVERSARY_NODES = 256  # ... and from at least (at most, subsampled) this many S0 nodes nearest it
FIELD_CHUNK = 65536  # states per batched policy/model evaluation
DEFAULT_MAX_SECONDS = 900.0
# Seconds per grid node, per time step and per state dimension of one solve (measured on the 2-core
# project machine, benchmarks/solver.py); used only to refuse a verification that would run for hours.
NODE_STEP_COST = {"first": 2e-9, "eno2": 4e-9, "weno3": 5e-9, "weno5": 8e-9}


@dataclass
class SafetyReport:
    """The answer of :func:`verify`, serialised to ``report.json`` with the value functions in ``.npz``.

    ``verdict`` is "safe", "unsafe" or "inconclusive" (module docstring); ``reasons`` lists why a verdict
    is not "safe"; ``counterexample`` the replayable proof of "unsafe"; ``self_checks`` the tube checks;
    ``frt_true`` the same FRT analysis over the true dynamics (no disturbance). ``brt_unsafe_fraction``
    has one entry per obstacle (1-based keys) and ``"union"``. ``safe_fraction`` is the share of S0 (by
    grid nodes inside S0) in S_safe, the union BRT eroded by ``safe_start_margin_cells`` cells: the one
    set that ``is_safe_start``, ``safe_mask``, the figures and ``VerifiedPolicy`` use.
    ``fingerprints`` bind the report to the policy, model, bound and env it verified.
    """

    env_id: str
    verdict: str
    margin: float
    hit_obstacles: list[int]
    frt_true: dict[str, Any] | None
    brt_unsafe_fraction: dict[str, float]
    safe_fraction: float
    s0_measure: float
    safe_measure: float
    consistent: bool
    error_bound: list[float]
    bound_kind: str
    disturbance: list[float]
    grid_lo: list[float]
    grid_hi: list[float]
    grid_shape: list[int]
    scheme: str
    horizon: float
    dt: float
    safe_start_margin_cells: float = 1.0
    grid_periodic: list[int] = field(default_factory=list)  # periodic axes (hi excluded on those)
    clearance: float = 0.0
    resolution_band: float = 0.0
    reasons: list[str] = field(default_factory=list)
    counterexample: dict[str, Any] | None = None
    search: dict[str, Any] = field(default_factory=dict)
    self_checks: list[dict[str, Any]] = field(default_factory=list)
    fingerprints: dict[str, str] = field(default_factory=dict)
    bound: dict[str, Any] = field(default_factory=dict)
    executed: dict[str, Any] = field(default_factory=dict)
    refinement: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    ground_truth: dict[str, Any] | None = None
    adversarial: dict[str, Any] | None = None
    route: str | None = None  # "frt" or "brt": the route that proved "safe" (verifier.verdict)
    routes: dict[str, Any] = field(default_factory=dict)  # both routes: proves, clearance, band, why
    s_safe_exclusions: list[dict[str, list[float]]] = field(default_factory=list)  # verifier.exclusions
    report_version: int = REPORT_VERSION
    values: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)
    _eroded: dict[float, np.ndarray] = field(default_factory=dict, init=False, repr=False, compare=False)

    # -- derived ---------------------------------------------------------------------------------
    @property
    def safe(self) -> bool:
        """True only for the verdict "safe"."""
        return self.verdict == "safe"

    @property
    def conclusive(self) -> bool:
        return self.verdict != "inconclusive"

    @property
    def grid(self) -> Grid:
        return Grid.from_bounds(lo=self.grid_lo, hi=self.grid_hi, shape=tuple(self.grid_shape),
                                periodic_dims=tuple(self.grid_periodic))

    @property
    def s_safe_trusted(self) -> bool:
        """False when a colliding rollout starts inside S_safe: the BRT self-check failed and the region
        of those starts was not excluded from S_safe (``s_safe_exclusions``)."""
        checks = [c for c in self.self_checks if c.get("name") == "brt_contains_colliding_starts"]
        return all(c.get("passed", True) or c.get("excluded", False) for c in checks)

    def excluded(self, states: np.ndarray) -> np.ndarray:
        """Whether each state lies in a region S_safe leaves out (``verifier.exclusions``)."""
        grid = self.grid
        return excl.excluded(states, self.s_safe_exclusions, tuple(self.grid_periodic),
                             lambda i: float(grid.hi[i] - grid.lo[i]))

    def is_safe_start(
        self,
        states: np.ndarray,
        margin_cells: float | None = None,
        geometry: NavGeometry | None = None,
    ) -> np.ndarray:
        """Whether each state lies in S_safe, erring towards unsafe; ``(M, n) -> (M,)`` bools.

        A state is a safe start iff it lies in S0 and the union BRT's value, lowered to its minimum over
        the ``margin_cells`` grid cells around each node (default ``safe_start_margin_cells``, one cell),
        is positive there (multilinear interpolation), and no excluded region (``s_safe_exclusions``: the
        traced slivers of colliding starts) holds it. S0 membership uses ``geometry``'s exact signed
        distance when given, else the stored level set of S0. Non-finite states raise ``ValueError``.
        """
        k = self.safe_start_margin_cells if margin_cells is None else float(margin_cells)
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        if states.shape[-1] != len(self.grid_shape) or states.ndim != 2:
            raise ValueError(f"states must have shape (M, {len(self.grid_shape)}), got {states.shape}")
        if not np.all(np.isfinite(states)):
            bad = states[~np.isfinite(states).all(axis=1)]
            raise ValueError(f"states must be finite (no NaN or inf), got {bad[:3].tolist()}")
        grid = self.grid
        if geometry is not None:
            in_s0 = geometry.sdf_initial(states) <= 0
        else:
            in_s0 = grid.interpolate(self.values["l_initial"], states) <= 0
        return in_s0 & (grid.interpolate(self.eroded_brt(k), states) > 0) & ~self.excluded(states)

    def eroded_brt(self, margin_cells: float | None = None) -> np.ndarray:
        """The union BRT's values lowered to their minimum over ``margin_cells`` cells (cached)."""
        k = self.safe_start_margin_cells if margin_cells is None else float(margin_cells)
        if k not in self._eroded:
            self._eroded[k] = eroded_values(self.values["brt_union"], k, self.grid_periodic)
        return self._eroded[k]

    def safe_mask(self) -> np.ndarray:
        """The grid nodes of S_safe: inside S0, outside the eroded union BRT and outside the excluded
        regions (bool, ``grid.shape``)."""
        mask = (self.values["l_initial"] <= 0) & (self.eroded_brt() > 0)
        if self.s_safe_exclusions and mask.any():
            grid = self.grid
            nodes = grid.points[mask]
            keep = ~self.excluded(nodes)
            mask[mask] = keep
        return mask

    # -- persistence -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The JSON part of the report (everything but the value functions)."""
        skip = ("values", "_eroded")
        out = copy.deepcopy({f.name: getattr(self, f.name) for f in fields(self) if f.name not in skip})
        return out | {report_checks.DIGEST_KEY: report_checks.array_manifest(self.values)}

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``path`` (JSON) and the value functions beside it (same name, ``.npz``), atomically."""
        path = Path(path)
        atomic_write(path.with_suffix(".npz"), lambda tmp: np.savez_compressed(tmp, **self.values))
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SafetyReport:
        """Read a report and its value functions, validating every field and array (no pickle is ever
        loaded); every error names the file."""
        path = Path(path)
        report, values = read_report_files(cls, path, "safety report", REPORT_VERSION, _validate_fields)
        npz = path.with_suffix(".npz")
        shape = tuple(report.grid_shape)
        required = ["l_initial", "l_unsafe", "frt_learnt", "brt_union"]
        required += [f"brt_obstacle{k}" for k in report.brt_unsafe_fraction if k != "union"]
        for name in required:
            if name not in values:
                raise ValueError(f"{npz}: the value function {name!r} is missing")
        for name, arr in values.items():
            if arr.shape != shape:
                raise ValueError(f"{npz}: array {name!r} has shape {arr.shape}, the grid is {list(shape)}")
            if arr.dtype.kind != "f":
                raise ValueError(f"{npz}: array {name!r} has dtype {arr.dtype}, expected floats")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{npz}: array {name!r} contains non-finite values")
        report.values = values
        report_checks.check_safety_report(report, path)  # claims against the arrays
        return report


def read_report_files(cls: type, path: Path, what: str, version: int, validate) -> tuple[Any, dict]:
    """A report dataclass from ``path`` (JSON, checked by ``validate(data, path)``) and its arrays from the
    ``.npz`` beside it, read without pickle; every error is a ``ValueError`` naming the file."""
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read {what} {path}: {err}") from err
    if not isinstance(data, dict) or data.get("report_version") != version:
        raise ValueError(f"{path} is not a SafeNav {what} of version {version}")
    validate(data, path)
    values = report_checks.read_report_arrays(data, path)  # bounded, digest-checked, manifest only
    known = {f.name for f in fields(cls) if f.init} - {"values"}
    try:
        report = cls(**{k: v for k, v in data.items() if k in known})
    except TypeError as err:
        raise ValueError(f"{path}: {err}") from err
    return report, values


_FIELD_TYPES: dict[str, tuple[type, ...]] = {
    "env_id": (str,), "verdict": (str,), "margin": (int, float), "hit_obstacles": (list,),
    "brt_unsafe_fraction": (dict,), "safe_fraction": (int, float), "s0_measure": (int, float),
    "safe_measure": (int, float), "consistent": (bool,), "error_bound": (list,), "bound_kind": (str,),
    "disturbance": (list,), "grid_lo": (list,), "grid_hi": (list,), "grid_shape": (list,), "scheme": (str,),
    "horizon": (int, float), "dt": (int, float), "reasons": (list,), "fingerprints": (dict,),
}


def _validate_fields(data: dict[str, Any], path: Path) -> None:
    for name, types in _FIELD_TYPES.items():
        if name not in data:
            raise ValueError(f"{path}: field {name!r} is missing")
        value = data[name]
        if not isinstance(value, types) or (bool in (type(value),) and bool not in types):
            raise ValueError(f"{path}: field {name!r} has type {type(value).__name__}")
    if data["verdict"] not in VERDICTS:
        raise ValueError(f"{path}: verdict {data['verdict']!r} is not one of {', '.join(VERDICTS)}")
    shape, lo, hi = data["grid_shape"], data["grid_lo"], data["grid_hi"]
    if not (len(shape) == len(lo) == len(hi)) or not all(isinstance(s, int) and s >= 3 for s in shape):
        raise ValueError(f"{path}: grid_shape/grid_lo/grid_hi are inconsistent: {shape}, {lo}, {hi}")
    if not 0.0 <= float(data["safe_fraction"]) <= 1.0:
        raise ValueError(f"{path}: safe_fraction {data['safe_fraction']} is not in [0, 1]")
    for box in data.get("s_safe_exclusions") or []:
        ok = isinstance(box, dict) and all(
            isinstance(box.get(k), list) and len(box[k]) == len(shape)
            and all(isinstance(x, (int, float)) and np.isfinite(x) for x in box[k])
            for k in ("center", "half_width"))
        if not ok:
            raise ValueError(f"{path}: s_safe_exclusions holds a malformed box {box!r}")
    if data.get("route") not in (None, "frt", "brt"):
        raise ValueError(f"{path}: route {data.get('route')!r} is not one of frt, brt")
    if data.get("counterexample") is not None:
        try:
            cex_search.Counterexample.from_dict(data["counterexample"])
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from err


def eroded_values(values: np.ndarray, margin_cells: float, periodic_dims: Sequence[int] = ()) -> np.ndarray:
    """``values`` lowered to their minimum over a ``(2k+1)^n`` neighbourhood, ``k = ceil(margin_cells)``
    (wrapping around on the ``periodic_dims`` axes, clamped at the edges of the others)."""
    k = int(np.ceil(margin_cells))
    if k <= 0:
        return values
    from scipy.ndimage import minimum_filter

    modes = ["wrap" if i in periodic_dims else "nearest" for i in range(values.ndim)]
    return minimum_filter(values, size=2 * k + 1, mode=modes)


def default_grid(geometry: NavGeometry, resolution: int | Sequence[int] | None = None) -> Grid:
    """A node-centred grid over the arena, grown by a few cells on every side that has no hard state bound
    (on a side with one, the ground of the aerial task, the grid ends exactly at the bound)."""
    n = geometry.dim
    if resolution is None:
        resolution = DEFAULT_RESOLUTION.get(n, 41)
    shape = (int(resolution),) * n if np.isscalar(resolution) else tuple(int(r) for r in resolution)
    if len(shape) != n or min(shape) < 8:
        raise ValueError(f"grid resolution must give {n} sizes of at least 8, got {shape}")
    lo, hi = np.asarray(geometry.arena_lo, float), np.asarray(geometry.arena_hi, float)
    periodic = np.zeros(n, dtype=bool)
    periodic[list(geometry.periodic_dims)] = True
    hard_lo, hard_hi = np.isfinite(geometry.hard_lo) | periodic, np.isfinite(geometry.hard_hi) | periodic
    lo = np.where(np.isfinite(geometry.hard_lo), np.maximum(lo, geometry.hard_lo), lo)
    hi = np.where(np.isfinite(geometry.hard_hi), np.minimum(hi, geometry.hard_hi), hi)
    m_lo = np.where(hard_lo, 0, GRID_MARGIN_CELLS)
    m_hi = np.where(hard_hi, 0, GRID_MARGIN_CELLS)
    # a periodic axis (a heading) is its period [lo, hi) with N nodes, hi excluded
    cells = np.asarray(shape) - np.where(periodic, 0, 1) - m_lo - m_hi
    h = (hi - lo) / cells
    return Grid.from_bounds(lo=lo - m_lo * h, hi=hi + m_hi * h, shape=shape,
                            periodic_dims=tuple(geometry.periodic_dims))


def check_grid_bounds(grid: Grid, geometry: NavGeometry) -> None:
    """A grid must not extend past the env's hard state bounds (states the env can never reach)."""
    tol = 1e-9
    if tuple(grid.periodic_dims) != tuple(geometry.periodic_dims):
        raise ValueError(f"the grid's periodic axes {list(grid.periodic_dims)} differ from the env's "
                         f"{list(geometry.periodic_dims)} (a heading axis must be periodic)")
    for k, (a, b) in enumerate(zip(grid.lo, grid.hi, strict=True)):
        if a < geometry.hard_lo[k] - tol or b > geometry.hard_hi[k] + tol:
            raise ValueError(
                f"grid axis {geometry.state_names[k]} spans [{a:.4g}, {b:.4g}] but the env constrains it to "
                f"[{geometry.hard_lo[k]:.4g}, {geometry.hard_hi[k]:.4g}]: start the grid at the bound "
                "(default_grid does)"
            )


def check_problem(geometry: NavGeometry, model: DynamicsModel, grid: Any, horizon: float | None,
                  make_grid: Any = None) -> tuple[Grid, float]:
    """The checks of every reachability computation on a learnt model: the model's dt is the env's, the
    grid (built by ``make_grid(geometry, resolution)``, default :func:`default_grid`, unless a ``Grid`` is
    given) has the state's dimensions and stays within the hard state bounds, and the horizon (default
    the env's time limit) is finite and positive. Returns the grid and the horizon."""
    if abs(float(model.dt) - geometry.dt) > 1e-12:
        raise ValueError(f"model dt {model.dt} differs from the env's dt {geometry.dt}")
    if not isinstance(grid, Grid):
        grid = (make_grid or default_grid)(geometry, grid)
    if grid.ndim != geometry.dim:
        raise ValueError(f"grid has {grid.ndim} dimensions, the env's state has {geometry.dim}")
    check_grid_bounds(grid, geometry)
    horizon = geometry.horizon if horizon is None else float(horizon)
    if not np.isfinite(horizon) or horizon <= 0:
        raise ValueError(f"horizon must be finite and > 0, got {horizon}")
    return grid, horizon


def bound_values(error_bound: Any, dim: int) -> tuple[np.ndarray, str]:
    """The per-dimension bound d and its kind from an ``ErrorBound`` or a plain sequence."""
    kind = str(getattr(error_bound, "kind", "given"))
    raw = getattr(error_bound, "d", error_bound)  # training.error_bound.ErrorBound keeps d in .d
    d = np.asarray(raw, dtype=np.float64).reshape(-1)
    if d.size == 1:
        d = np.repeat(d, dim)
    if d.shape != (dim,):
        raise ValueError(f"error bound has {d.size} values, the state has {dim} dimensions")
    if np.any(~np.isfinite(d)) or np.any(d < 0):
        raise ValueError(f"error bound must be finite and non-negative, got {d.tolist()}")
    return d, kind


def bound_summary(error_bound: Any, kind: str, d: np.ndarray, local: bool) -> dict[str, Any]:
    """What the report states about the bound: kind, level, calibration source and size, and the coverage
    measured on held-out transitions when the bound file has it (``training.error_bound``)."""
    out: dict[str, Any] = {"kind": kind, "state_dependent": local,
                           "d" if not local else "d_envelope": [float(x) for x in d]}
    for name in ("alpha", "source", "n", "n_episodes", "q", "coverage"):
        value = getattr(error_bound, name, None)
        if value is not None:
            out[name] = value
    return out


def _bound_values_for_print(error_bound: Any, geometry: NavGeometry, env: Any, d: np.ndarray,
                            local: bool) -> np.ndarray:
    """The bound's values for its fingerprint: ``d``, or ``d(s, a)`` at the fixed probe pairs."""
    if not local or env.action_low is None:
        return d
    states = fp.probe_states(geometry)
    return np.asarray(error_bound.at(states, fp.probe_actions(env.action_low, env.action_high, len(states))))


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("safe-nav", "numpy", "numba", "torch", "stable-baselines3", "gymnasium"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


@dataclass(frozen=True)
class _Env:
    """What verify() reads of the env: geometry, true dynamics, action processing, configuration."""

    geometry: NavGeometry
    true_step: TrueStep | None
    process: Any
    action_low: Any
    action_high: Any
    config: Any


def _env_of(env_or_geometry: Any) -> _Env:
    if isinstance(env_or_geometry, NavGeometry):
        return _Env(env_or_geometry, None, None, None, None, None)
    unwrapped = getattr(env_or_geometry, "unwrapped", env_or_geometry)
    geometry = getattr(unwrapped, "geometry", None)
    if not isinstance(geometry, NavGeometry):
        raise TypeError("verify() needs a NavGeometry or a SafeNav env (whose unwrapped env has .geometry)")
    space = getattr(unwrapped, "action_space", None)
    return _Env(geometry, getattr(unwrapped, "true_step", None), getattr(unwrapped, "process_actions", None),
                getattr(space, "low", None), getattr(space, "high", None), getattr(unwrapped, "config", None))


def fingerprints_of(env_or_geometry: Any, model: DynamicsModel | None, policy: StatePolicy | None,
                    bound: tuple[np.ndarray, str] | None) -> dict[str, str]:
    """The fingerprints of what a report verifies (see ``verifier.fingerprint``)."""
    e = _env_of(env_or_geometry)
    out = {"env": fp.env_fingerprint(e.geometry)}
    if e.action_low is not None:
        out["env_config"] = fp.env_config_fingerprint(e.action_low, e.action_high, e.config)
    if policy is not None:
        out["policy"] = fp.policy_fingerprint(policy, e.geometry)
    if model is not None and e.action_low is not None:
        out["model"] = fp.model_fingerprint(model, e.geometry, fp.probe_actions(e.action_low, e.action_high))
    if bound is not None:
        out["bound"] = fp.bound_fingerprint(bound[0], bound[1])
    return out


def estimate_cost(grid: Grid, geometry: NavGeometry, loop: ClosedLoop, horizon: float, scheme: str,
                  cfl: float, dtype: str, with_true: bool, true_step: TrueStep | None = None
                  ) -> tuple[int, float]:
    """Bytes and seconds the whole verification will take, before any grid-sized allocation.

    Memory: the grid points, both fields, the level sets and every stored value function, plus one
    solve's working set. Time: CFL steps x (nodes x ``NODE_STEP_COST`` + ``STEP_OVERHEAD``) summed over
    the solves, the step counts from the speeds on 4096 probe states (``verifier.solve_cost``: the learnt
    field and the bound for the learnt solves, the true field, given ``true_step``, for the true FRT);
    the time is indicative, the memory an upper estimate.
    """
    n, size = grid.ndim, grid.size
    k = len(geometry.obstacles)
    solves = k + 2 + int(with_true)
    per_node = n * 8 * 3 + 8 * (k + 2) + 4 * (solves + 1)
    memory = size * per_node + estimate_memory(grid.shape, n, dtype, 0, callables=False)
    speed = solve_cost.speeds(grid, geometry, loop, true_step if with_true else None)
    steps = solve_cost.solve_steps(speed, grid.spacing, horizon, cfl, k + 2)
    if with_true and true_step is None:
        steps += solve_cost.cfl_steps(speed.field, grid.spacing, horizon, cfl)
    seconds = steps * (size * n * NODE_STEP_COST.get(scheme, 8e-9) + solve_cost.STEP_OVERHEAD)
    return int(memory), float(seconds)


def _batched(fn, points: np.ndarray) -> np.ndarray:
    return np.concatenate([fn(points[i:i + FIELD_CHUNK]) for i in range(0, len(points), FIELD_CHUNK)], axis=0)


class _TrueModel:
    """The true one-step map as a ``DynamicsModel``, for rollouts of the true closed loop (the change of
    a periodic dimension taken the short way round)."""

    def __init__(self, true_step: TrueStep, geometry: NavGeometry) -> None:
        self._step, self.dt, self._geometry = true_step, geometry.dt, geometry

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        g = self._geometry
        nxt = np.asarray(self._step(states, actions), dtype=np.float64)
        return periodic_difference(nxt, states, g.periodic_dims, g.arena_lo, g.arena_hi)


def verify(
    env_or_geometry: Any,
    model: DynamicsModel,
    policy: StatePolicy,
    error_bound: Any,
    grid: Grid | int | Sequence[int] | str | None = None,
    horizon: float | None = None,
    scheme: str = "weno5",
    *,
    true_step: TrueStep | None = None,
    with_true_dynamics: bool = True,
    safe_start_margin_cells: float = 1.0,
    cfl: float = 0.75,
    dtype: str = "float32",
    device: str = "cpu",
    progress: bool = False,
    rng: np.random.Generator | None = None,
    search_starts: int = SEARCH_STARTS,
    max_seconds: float | None = DEFAULT_MAX_SECONDS,
    max_memory: int | None = None,
) -> SafetyReport:
    """Verify ``policy`` on ``model`` augmented by ``error_bound`` (see the module docstring).

    Args:
        env_or_geometry: a SafeNav env (its geometry, ``true_step``, action processing and configuration
            are used) or a bare ``NavGeometry`` (then actions are used unprocessed; the report says so).
        model: the learnt model (``predict(states, actions) -> Delta s``, ``dt``).
        policy: the controller, batched over states.
        error_bound: per-dimension per-step bound ``d`` (an ``ErrorBound`` or a sequence).
        grid: a ``Grid``; the number of nodes per dimension; ``None`` for the default (201 per dimension
            in 2-D, 81 in 3-D) over the arena; or ``"auto"``: refine 201 -> 301 -> 401 -> 601 -> 801
            (2-D) or 81 -> 121 -> 161 (3-D) until the verdict is conclusive and S_safe agrees with every
            rollout, or the cost estimate of the next grid exceeds the memory cap or the time left of
            ``max_seconds`` (``report.refinement`` says what each step gave).
        horizon: T in seconds; default the env's time limit.
        scheme: the solver's upwind scheme ("weno5" default, "weno3", "eno2", "first").
        true_step: the true one-step map; default the env's ``true_step``.
        rng: the generator of the counterexample search (default seeded 0: the same inputs give the
            same report).
        search_starts: S0 samples for the counterexample search and the self-checks.
        max_seconds, max_memory: refuse (``GridTooLargeError``, with the estimate) a verification
            estimated to take longer or to need more bytes (default: 90 % of the available memory).
            ``None`` for no time cap.
    """
    check_verify_arguments(model=model, policy=policy, error_bound=error_bound, cfl=cfl,
                           search_starts=search_starts, max_seconds=max_seconds)
    kw = dict(true_step=true_step, with_true_dynamics=with_true_dynamics,
              safe_start_margin_cells=safe_start_margin_cells, cfl=cfl, dtype=dtype, device=device,
              progress=progress, rng=rng, search_starts=search_starts, max_seconds=max_seconds,
              max_memory=max_memory)
    if isinstance(grid, str):
        if grid != "auto":
            raise ValueError(f"grid must be a Grid, a number of nodes, None or 'auto', got {grid!r}")
        return _verify_auto(env_or_geometry, model, policy, error_bound, horizon, scheme, **kw)
    return _verify_finite(env_or_geometry, model, policy, error_bound, grid, horizon, scheme, **kw)


def _verify_finite(*args: Any, **kw: Any) -> SafetyReport:
    """``_verify_once``; when a float32 solve becomes non-finite (a value overflowed: with a large
    per-node disturbance the edge extrapolation can grow a positive value geometrically, see
    ``verifier.levelset.boundary``), the whole verification is redone in float64, with the same generator
    state, and the report says so in its notes. Any other dtype re-raises the ``NonFiniteValueError``."""
    retry_rng = copy.deepcopy(kw.get("rng"))
    try:
        return _verify_once(*args, **kw)
    except NonFiniteValueError as err:
        if kw.get("dtype", "float32") != "float32":
            raise
        log.warning("verify: the float32 solve became non-finite (%s); redoing it in float64", err)
        report = _verify_once(*args, **(kw | {"dtype": "float64", "rng": retry_rng}))
        report.notes.append(f"the float32 solves became non-finite ({err}); the verification was redone in "
                            "float64")
        return report


def _verify_auto(env_or_geometry, model, policy, error_bound, horizon, scheme, **kw) -> SafetyReport:
    """``grid="auto"``: verify on ever finer grids (``AUTO_RESOLUTIONS``) until the verdict is conclusive
    and S_safe agrees with every rollout, or the next grid's cost estimate exceeds the memory cap or the
    time left of ``max_seconds`` (all steps together). Each step records its verdict, the route that came
    closer to proving (the larger ``clearance / band``) and both routes' clearances and bands."""
    geometry = _env_of(env_or_geometry).geometry
    budget = kw.get("max_seconds")
    start = time.perf_counter()
    steps: list[dict[str, Any]] = []
    report = None
    for res in AUTO_RESOLUTIONS.get(geometry.dim, (DEFAULT_RESOLUTION.get(geometry.dim, 41),)):
        t0 = time.perf_counter()
        left = None if budget is None else budget - (t0 - start)
        try:
            candidate = _verify_finite(env_or_geometry, model, policy, error_bound, res, horizon, scheme,
                                       **(kw | {"max_seconds": left}))
        except GridTooLargeError as err:
            if report is None:
                raise
            steps.append({"grid": res, "skipped": str(err)})
            report.notes.append(f"grid refinement stopped before {res} nodes per axis: {err}")
            break
        report = candidate
        steps.append(_refinement_step(res, report, time.perf_counter() - t0))
        if report.conclusive and report.s_safe_trusted and not report.s_safe_exclusions:
            break
    assert report is not None
    report.refinement = steps
    trail = " -> ".join(f"{s['grid']} ({s.get('verdict', 'skipped')})" for s in steps)
    report.notes.append(f"grid='auto' refined {trail}")
    return report


def _refinement_step(res: int, report: SafetyReport, seconds: float) -> dict[str, Any]:
    """What one step of ``grid="auto"`` gave."""
    routes = {name: {"clearance": r["clearance"], "band": r["band"], "proves": r["proves"]}
              for name, r in report.routes.items()}
    closer = max(report.routes.values(), key=lambda r: r["clearance"] / max(r["band"], 1e-300))["name"] \
        if report.routes else None
    return {"grid": res, "verdict": report.verdict, "route": report.route, "closer_route": closer,
            "routes": routes, "s_safe_exclusions": len(report.s_safe_exclusions),
            "seconds": round(seconds, 3), "reasons": list(report.reasons)}


@dataclass
class _Tubes:
    """What the solve phase gives the later phases (grid-sized arrays and the tubes' analysis)."""

    grid: Grid
    field: np.ndarray
    l_0: np.ndarray
    l_c: np.ndarray
    check: TubeCheck
    adversary: ValueAdversary
    n_s0: int
    starts: np.ndarray | None = None  # the search's S0 samples (phase 2), reused by phase 3


def _verify_once(
    env_or_geometry: Any,
    model: DynamicsModel,
    policy: StatePolicy,
    error_bound: Any,
    grid: Grid | int | Sequence[int] | None,
    horizon: float | None,
    scheme: str,
    *,
    true_step: TrueStep | None,
    with_true_dynamics: bool,
    safe_start_margin_cells: float,
    cfl: float,
    dtype: str,
    device: str,
    progress: bool,
    rng: np.random.Generator | None,
    search_starts: int,
    max_seconds: float | None,
    max_memory: int | None,
) -> SafetyReport:
    """One verification on one grid, in three phases: solve the tubes (:func:`_solve_tubes`), search and
    self-check with rollouts of the same augmented model (:func:`_search_and_judge`), then the same
    analysis over the true dynamics (:func:`_true_dynamics`)."""
    from verifier.levelset.solver import _available_memory, _fmt_bytes

    env = _env_of(env_or_geometry)
    geometry = env.geometry
    true_step = true_step or env.true_step
    rng = np.random.default_rng(0) if rng is None else rng
    if policy is None or not callable(policy):
        raise TypeError(f"policy must be a callable (M, n) -> (M, m), got {type(policy).__name__}")
    grid, horizon = check_problem(geometry, model, grid, horizon)
    d, kind = bound_values(error_bound, geometry.dim)
    local = bool(getattr(error_bound, "is_local", False))
    hard = bool(np.isfinite(geometry.hard_lo).any() or np.isfinite(geometry.hard_hi).any())
    loop = ClosedLoop(model, policy, bound=error_bound.at if local else (lambda s, a: d), process=env.process,
                      clamp=geometry.clamp_states if hard else None, action_low=env.action_low,
                      action_high=env.action_high, state_lo=geometry.hard_lo, state_hi=geometry.hard_hi,
                      wrap=geometry.wrap_states if geometry.periodic_dims else None)
    steps = int(round(horizon / geometry.dt))

    # -- the cost, before anything grid-sized is allocated
    with_true = with_true_dynamics and true_step is not None
    memory, seconds = estimate_cost(grid, geometry, loop, horizon, scheme, cfl, dtype, with_true, true_step)
    cap = 0.9 * _available_memory() if max_memory is None else float(max_memory)
    if memory > cap:
        raise GridTooLargeError(f"verifying on grid {grid.shape} would need about {_fmt_bytes(memory)} but "
                                f"{_fmt_bytes(cap)} is allowed: use a coarser grid")
    if max_seconds is not None and seconds > max_seconds:
        speed = solve_cost.speeds(grid, geometry, loop, true_step if with_true else None)
        raise GridTooLargeError(f"verifying on grid {grid.shape} would take about {seconds:.3g} s "
                                f"(> max_seconds={max_seconds:g}): "
                                f"{solve_cost.slow_advice(speed, grid.spacing, geometry.dt)}")

    timings: dict[str, float] = {}
    solve = dict(scheme=scheme, cfl=cfl, dtype=dtype, device=device, progress=progress)
    report, tubes = _solve_tubes(geometry, loop, grid, horizon, d, kind, local, solve,
                                 safe_start_margin_cells, timings)
    with phase("counterexample search and self-checks (learnt model)", enabled=bool(progress)):
        _search_and_judge(report, tubes, loop, geometry, steps, rng, true_step, search_starts, timings)
    if with_true:
        _true_dynamics(report, tubes, policy, env, geometry, true_step, horizon, steps, rng, solve, timings)
    del tubes
    _notes(report, env, geometry, hard, steps, seconds, memory)
    report.bound = bound_summary(error_bound, kind, d, local)
    report.fingerprints = fingerprints_of(env_or_geometry, model, policy, (_bound_values_for_print(
        error_bound, geometry, env, d, local), kind))
    timings["total"] = sum(timings.values())
    report.timings = timings
    report.versions = _versions()
    log.debug("verify %s: %s (route %s) on a %s grid, S_safe %.3f of S0 (%.1f s)", geometry.name,
              report.verdict, report.route, "x".join(map(str, report.grid_shape)), report.safe_fraction,
              timings["total"])
    for stage, seconds_taken in timings.items():
        log.debug("verify %s: %-24s %.3f s", geometry.name, stage, seconds_taken)
    for reason in report.reasons:
        log.debug("verify %s: reason: %s", geometry.name, reason)
    return report


def _shown(solve: dict[str, Any], label: str) -> dict[str, Any]:
    """The solver's options for one solve, its progress named by what it computes."""
    return {**solve, "progress": label if solve.get("progress") else False}


def _solve_tubes(geometry: NavGeometry, loop: ClosedLoop, grid: Grid, horizon: float, d: np.ndarray,
                 kind: str, local: bool, solve: dict[str, Any], margin_cells: float,
                 timings: dict[str, float]) -> tuple[SafetyReport, _Tubes]:
    """Phase 1: the field once per node, the FRT from S0, the BRT of each obstacle and of C (the union's
    slices kept for the value adversary), and the report's tube fields."""
    t0 = time.perf_counter()
    points = grid.points.reshape(-1, grid.ndim)
    field_learnt = _batched(loop.field, points).reshape(grid.points.shape)
    if local:  # delta(s) = d(s, pi(s)) / dt per node, from the same executed actions as the field
        delta = _batched(loop.bound_at, points).reshape(grid.points.shape) / geometry.dt
    else:
        delta = disturbance_from_bound(d, geometry.dt)
    timings["field_learnt"] = time.perf_counter() - t0

    l_0 = geometry.sdf_initial(grid.points)
    l_obstacles = [geometry.sdf_obstacle(grid.points, i) for i in range(len(geometry.obstacles))]
    l_c = np.min(l_obstacles, axis=0)
    in_s0 = l_0 <= 0
    n_s0 = int(in_s0.sum())
    if n_s0 == 0:
        raise ValueError("no grid node lies inside S0: refine the grid")

    t0 = time.perf_counter()
    w_learnt = frt(grid, field_learnt, l_0, horizon, disturbance=delta,
                   **_shown(solve, "FRT learnt model")).values
    timings["frt_learnt"] = time.perf_counter() - t0
    check = tube_check(w_learnt, geometry, grid.points)
    values: dict[str, np.ndarray] = {"frt_learnt": w_learnt, "l_unsafe": l_c, "l_initial": l_0}
    fractions: dict[str, float] = {}
    for i, l_i in enumerate(l_obstacles):
        t0 = time.perf_counter()
        v = brt(grid, field_learnt, l_i, horizon, disturbance=delta,
                **_shown(solve, f"BRT obstacle {i + 1}, learnt model")).values
        timings[f"brt_obstacle{i + 1}"] = time.perf_counter() - t0
        values[f"brt_obstacle{i + 1}"] = v
        eroded = eroded_values(v, margin_cells, grid.periodic_dims)
        fractions[str(i + 1)] = float((in_s0 & (eroded <= 0)).sum() / n_s0)
    t0 = time.perf_counter()
    union = brt(grid, field_learnt, l_c, horizon, disturbance=delta, save_times=save_times(horizon),
                **_shown(solve, "BRT union of obstacles, learnt model"))
    timings["brt_union"] = time.perf_counter() - t0
    values["brt_union"] = union.values
    adversary = ValueAdversary.from_saved(grid, union.saved, horizon, geometry.dt,
                                          lambda s: cex_search.sdf_gradient(geometry, s))

    report = SafetyReport(
        env_id=geometry.name, verdict="inconclusive", margin=check.margin, hit_obstacles=check.hit_obstacles,
        frt_true=None, brt_unsafe_fraction=fractions, safe_fraction=0.0,
        s0_measure=float(geometry.initial_set.volume()), safe_measure=0.0, consistent=True,
        error_bound=d.tolist(), bound_kind=kind,
        disturbance=(delta.reshape(-1, geometry.dim).max(axis=0) if local else delta).tolist(),
        grid_lo=[float(x) for x in grid.lo], grid_hi=[float(x) for x in grid.hi],
        grid_shape=list(grid.shape), grid_periodic=[int(i) for i in grid.periodic_dims],
        scheme=solve["scheme"],
        horizon=horizon, dt=geometry.dt, safe_start_margin_cells=margin_cells, values=values,
    )
    _set_safe_fraction(report, n_s0)
    return report, _Tubes(grid, field_learnt, l_0, l_c, check, adversary, n_s0)


def _set_safe_fraction(report: SafetyReport, n_s0: int) -> None:
    report.safe_fraction = float(report.safe_mask().sum() / n_s0)
    report.brt_unsafe_fraction["union"] = 1.0 - report.safe_fraction
    report.safe_measure = report.safe_fraction * report.s0_measure


def _search_and_judge(report: SafetyReport, tubes: _Tubes, loop: ClosedLoop, geometry: NavGeometry,
                      steps: int, rng: np.random.Generator, true_step: TrueStep | None, search_starts: int,
                      timings: dict[str, float]) -> None:
    """Phase 2: the counterexample search (corners, then the value adversary, then the gradient attack),
    the self-checks of both tubes, S_safe's exclusions, both routes and the verdict."""
    grid, values = tubes.grid, report.values
    v_union, w_learnt = values["brt_union"], values["frt_learnt"]
    in_s0 = tubes.l_0 <= 0
    t0 = time.perf_counter()
    starts = tubes.starts = _search_starts(geometry, grid, v_union, in_s0, search_starts, rng)
    guided_starts = _adversary_starts(grid, v_union, in_s0)
    found = cex_search.search(loop, geometry, starts, steps, rng, true_step=true_step,
                              adversary=tubes.adversary, adversary_starts=guided_starts)
    timings["counterexample_search"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    frt_ok = frt_containment(grid, eroded_values(w_learnt, 1, grid.periodic_dims), found.rollouts,
                             found.kinds, geometry.dt)
    c_b = brt_clearance(v_union, tubes.l_0, grid)
    band_b, gap_b, slope_b = brt_resolution_band(grid, tubes.field, v_union, tubes.l_0, tubes.l_c,
                                                 geometry.dt)
    value_ok = brt_value_consistency(grid, v_union, found.rollouts, found.kinds, band_b)
    claimed = (report.is_safe_start(found.colliding_starts, geometry=geometry)
               if len(found.colliding_starts) else np.zeros(0, bool))
    complete_ok = brt_completeness(found.colliding_starts, claimed)
    complete = complete_ok.to_dict()
    if not complete_ok.passed:
        # the band in state-space metres: V's band over its slope near S0 (at least l_C's, 1)
        _exclude_slivers(report, tubes, loop, geometry, steps, rng, found.colliding_starts[claimed],
                         band_b / max(1.0, slope_b))
        complete["excluded"] = True
    timings["self_checks"] = time.perf_counter() - t0

    band_f, gap_f = resolution_band(grid, tubes.field, w_learnt, tubes.l_c, geometry.dt)
    report.clearance = clearance(w_learnt, tubes.l_c)
    report.resolution_band = band_f
    report.search = {**found.stats, "discretisation_gap": gap_f, "brt_discretisation_gap": gap_b,
                     "brt_value_slope": slope_b, "value_adversary_starts": int(len(guided_starts))}
    report.self_checks = [frt_ok.to_dict(), complete, value_ok.to_dict()]
    report.counterexample = None if found.counterexample is None else found.counterexample.to_dict()
    unsafe = 1.0 - report.safe_fraction
    f_route = frt_route(tubes.check, report.clearance, band_f, frt_ok, unsafe)
    b_route = brt_route(unsafe, c_b, band_b, [complete_ok, value_ok], f_route, not tubes.check.safe)
    report.verdict, report.reasons, report.route, notes = judge(f_route, b_route, found.counterexample,
                                                                complete_ok)
    report.routes = {"frt": f_route.to_dict(), "brt": b_route.to_dict()}
    report.notes += notes
    report.consistent = tubes.check.safe == (report.safe_fraction == 1.0)


def _exclude_slivers(report: SafetyReport, tubes: _Tubes, loop: ClosedLoop, geometry: NavGeometry, steps: int,
                     rng: np.random.Generator, seeds: np.ndarray, band: float) -> None:
    """S_safe leaves out the traced slivers of colliding starts it held (``verifier.exclusions``),
    widened by ``band`` (state-space metres)."""
    grid = tubes.grid
    sequences = [seq for _, seq in corner_signs(geometry.dim, steps, rng)] + [tubes.adversary]
    sliver = excl.trace(loop, geometry, seeds, np.asarray(grid.spacing), sequences, steps)
    inside = report.is_safe_start(sliver, geometry=geometry)
    boxes = excl.boxes(sliver[inside], np.asarray(grid.spacing), report.safe_start_margin_cells, band,
                       tuple(grid.periodic_dims))
    report.s_safe_exclusions = boxes
    _set_safe_fraction(report, tubes.n_s0)
    report.notes.append(
        f"{len(seeds)} colliding start(s) lay in the BRT's S_safe (first {np.round(seeds[0], 4).tolist()}): "
        f"the BRT is under-resolved there; S_safe leaves out {len(boxes)} box(es) around the {len(sliver)} "
        f"colliding start(s) traced on that sliver, widened by the band {band:.4g} m (S_safe is now "
        f"{100 * report.safe_fraction:.1f} % of S0); refine the grid to resolve it")


def _true_dynamics(report: SafetyReport, tubes: _Tubes, policy: StatePolicy, env: _Env, geometry: NavGeometry,
                   true_step: TrueStep, horizon: float, steps: int, rng: np.random.Generator,
                   solve: dict[str, Any], timings: dict[str, float]) -> None:
    """Phase 3: the FRT analysis over the true dynamics (no disturbance, no BRT: the FRT route only)."""
    grid = tubes.grid
    points = grid.points.reshape(-1, grid.ndim)
    true_loop = ClosedLoop(_TrueModel(true_step, geometry), policy, bound=lambda s, a: np.zeros_like(s),
                           process=env.process, wrap=geometry.wrap_states if geometry.periodic_dims else None)
    t0 = time.perf_counter()
    field_true = _batched(true_loop.field, points).reshape(grid.points.shape)
    timings["field_true"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    w_true = frt(grid, field_true, tubes.l_0, horizon, disturbance=np.zeros(geometry.dim),
                 **_shown(solve, "FRT true dynamics")).values
    timings["frt_true"] = time.perf_counter() - t0
    report.values["frt_true"] = w_true
    t0 = time.perf_counter()
    true_check = tube_check(w_true, geometry, grid.points)
    true_found = cex_search.search(true_loop, geometry, tubes.starts, steps, rng, attack=False,
                                   nominal_only=True)
    true_frt_ok = frt_containment(grid, eroded_values(w_true, 1, grid.periodic_dims), true_found.rollouts,
                                  true_found.kinds, geometry.dt)
    true_band, _ = resolution_band(grid, field_true, w_true, tubes.l_c, geometry.dt)
    true_clearance = clearance(w_true, tubes.l_c)
    route = frt_route(true_check, true_clearance, true_band, true_frt_ok, None)
    verdict, reasons, _, _ = judge(route, None, true_found.counterexample)
    timings["true_checks"] = time.perf_counter() - t0
    report.frt_true = {"verdict": verdict, "margin": true_check.margin, "clearance": true_clearance,
                       "hit_obstacles": true_check.hit_obstacles, "resolution_band": true_band,
                       "reasons": reasons, "self_check": true_frt_ok.to_dict(),
                       "colliding_starts": int(true_found.stats["colliding_rollouts"])}


def _notes(report: SafetyReport, env: _Env, geometry: NavGeometry, hard: bool, steps: int, seconds: float,
           memory: int) -> None:
    """The report's notes on how the tubes relate, and what was executed."""
    values = report.values
    if not report.consistent:
        unresolved = report.route is not None
        report.notes.append(
            f"FRT and BRT disagree: the FRT {'misses' if report.margin > 0 else 'meets'} C "
            f"(margin {report.margin:.4g}) but S_unsafe covers {100 * (1 - report.safe_fraction):.1f} % "
            "of S0" + (f"; the {report.route.upper()} route resolves it" if unresolved else
                       ": the verdict is not 'safe'"))
    k = len(geometry.obstacles)
    per_obstacle_union = np.min([values[f"brt_obstacle{i + 1}"] for i in range(k)], axis=0)
    mismatch = int(((per_obstacle_union <= 0) != (values["brt_union"] <= 0)).sum())
    if mismatch:
        report.notes.append(f"the union BRT and the union of per-obstacle BRTs differ on {mismatch} grid "
                            "nodes")
    if env.process is None:
        report.notes.append("verified without the env's action processing (a bare NavGeometry was given)")
    report.executed = {"actions": "env.process_actions" if env.process is not None else "unprocessed",
                       "state_clamp": [list(map(float, geometry.hard_lo)), list(map(float, geometry.hard_hi))]
                       if hard else None, "steps": steps, "estimated_seconds": round(seconds, 3),
                       "estimated_bytes": memory}


def _adversary_starts(grid: Grid, v_union: np.ndarray, in_s0: np.ndarray) -> np.ndarray:
    """The S0 nodes within ``ADVERSARY_CELLS`` cells of the BRT, and at least the ``ADVERSARY_NODES`` S0
    nodes of least V (nearest the BRT); evenly subsampled to ``4 ADVERSARY_NODES`` at most."""
    flat_v = v_union.reshape(-1)
    s0 = np.flatnonzero(in_s0.reshape(-1))
    near = np.flatnonzero((in_s0 & (eroded_values(v_union, ADVERSARY_CELLS, grid.periodic_dims) <= 0)
                           ).reshape(-1))
    least = s0[np.argsort(flat_v[s0], kind="stable")[:ADVERSARY_NODES]]
    chosen = np.union1d(near, least)
    if len(chosen) > 4 * ADVERSARY_NODES:
        chosen = chosen[np.linspace(0, len(chosen) - 1, 4 * ADVERSARY_NODES).astype(np.int64)]
    return grid.points.reshape(-1, grid.ndim)[chosen]


def _search_starts(geometry, grid, v_union, in_s0, count, rng) -> np.ndarray:
    """S0 samples plus the S0 grid nodes deepest in the BRT (the likeliest counterexamples)."""
    starts = [sample_starts(geometry, max(2, count), rng)]
    inside = np.flatnonzero((in_s0 & (v_union <= 0)).reshape(-1))
    if inside.size:
        order = inside[np.argsort(v_union.reshape(-1)[inside])[:BRT_STARTS]]
        nodes = grid.points.reshape(-1, grid.ndim)[order]
        starts.append(nodes[geometry.sdf_initial(nodes) <= 0])
    return np.concatenate(starts, axis=0)
