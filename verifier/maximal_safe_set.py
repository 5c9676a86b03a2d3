"""The maximal safe set S* of the learnt model: the states from which SOME controller stays out of C.

Control among a finite action set (design.md sec. 7). The control picks one of K candidate actions
``a_1..a_K`` (a lattice over the env's action box, :func:`action_lattice`); each gives the executed one-step
field of the learnt model

    F_k(s) = (clamp(s + f_theta(s, a_k)) - s) / dt,        a_k processed as the env processes actions,

evaluated ONCE on the grid (batched), and the model error is the disturbance box ``delta = d / dt``
(per node, ``delta_i(s) = max_k d_i(s, a_k) / dt``, when the bound is local and has ``.at``). The BRT of
C with the control avoiding it and the disturbance helping to reach it:

    dV/dt + min{0, H(s, grad V)} = 0,   V(s, 0) = l_C(s),   t from 0 to -T,
    H(s, p) = max_k p . F_k(s) - sum_i delta_i(s) |p_i|,

    V*(s) = V(s, -T),   S* = {V* > 0}.

S* is the largest set any controller choosing among the K actions can be kept safe from for the horizon,
whatever the model error within the bound; ``S_safe(pi)`` of a verified policy
(``verifier.verification``) lies inside it, and :func:`coverage` measures how much of ``S* n S0`` a
controller secures.
``control_index`` is the best action per node (the solver's argmax_k grad V* . F_k at the final time).

Files: ``SafeSetReport.save(path)`` writes ``path`` (JSON) and ``path.npz`` (V*, l_C, l_0, the best index);
``load`` validates every field and array and never unpickles.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from safe_nav_core.interfaces import DynamicsModel, ErrorBound
from safe_nav_core.system import format_bytes, memory_cap, versions
from safe_nav_envs.geometry import NavGeometry
from verifier import report_checks
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.levelset.solver import GridTooLargeError, brt, estimate_memory
from verifier.problem import FIELD_CHUNK, bound_values, check_problem, default_grid, fingerprints_of
from verifier.report import ArrayReport

SAFE_SET_VERSION = 1
DEFAULT_SPEEDS = 3  # values of a non-angle action dimension: low, mid, high ({0, 0.5, 1} for a speed)
DEFAULT_HEADINGS = 16  # values of an angle dimension spanning a full turn (a heading)
DEFAULT_PITCHES = 3  # interior values of an angle dimension spanning less ({-pi/4, 0, pi/4} for a pitch)
SPEED_NAMES = ("v", "speed")  # a non-angle action dimension by these names with low 0 is a speed


# ------------------------------------------------------------------------------------------ the actions
def action_lattice(
    env: Any,
    speeds: int = DEFAULT_SPEEDS,
    headings: int = DEFAULT_HEADINGS,
    pitches: int = DEFAULT_PITCHES,
) -> np.ndarray:
    """The default finite action set over the env's action box, ``(K, m)`` float64.

    Per action dimension (read from ``env.unwrapped``: ``action_space``, ``angle_action_dims``,
    ``action_names``):

    - not an angle: ``speeds`` evenly spaced values over ``[low, high]`` (``{0, 0.5, 1}`` for v);
    - an angle spanning a full turn (``high - low >= 2 pi``): ``headings`` values ``low + k 2pi/headings``;
    - an angle spanning less (a pitch in ``[-pi/2, pi/2]``): ``pitches`` interior values,
      ``linspace(low, high, pitches + 2)[1:-1]`` (``{-pi/4, 0, pi/4}``; the end points, straight up or down,
      make every heading the same).

    The product of these, except that a speed (a dimension named ``v``/``speed`` with ``low = 0``) of 0
    appears once, with every angle at its middle value: standing still has no heading. Land: 2 x 16 + 1 = 33
    actions; aerial: 2 x 16 x 3 + 1 = 97.
    """
    unwrapped = getattr(env, "unwrapped", env)
    space = unwrapped.action_space
    low = np.asarray(space.low, dtype=np.float64).reshape(-1)
    high = np.asarray(space.high, dtype=np.float64).reshape(-1)
    angles = set(int(i) for i in getattr(unwrapped, "angle_action_dims", ()))
    names = tuple(getattr(unwrapped, "action_names", ()) or ())
    for name, count, least in (("speeds", speeds, 2), ("headings", headings, 1), ("pitches", pitches, 1)):
        if int(count) < least:
            raise ValueError(f"{name} must be at least {least}, got {count}")
    values = []
    for i in range(low.size):
        if i not in angles:
            values.append(np.linspace(low[i], high[i], int(speeds)))
        elif high[i] - low[i] >= 2 * np.pi - 1e-9:
            values.append(low[i] + np.arange(int(headings)) * (2 * np.pi / int(headings)))
        else:
            values.append(np.linspace(low[i], high[i], int(pitches) + 2)[1:-1])
    grids = np.meshgrid(*values, indexing="ij")
    lattice = np.stack([g.reshape(-1) for g in grids], axis=-1)
    speed = next((i for i, nm in enumerate(names) if i < low.size and nm in SPEED_NAMES and i not in angles
                  and low[i] == 0.0), None)
    if speed is not None and angles:
        still = lattice[:, speed] == 0.0
        rows = lattice[still].copy()
        for i in angles:
            rows[:, i] = 0.5 * (low[i] + high[i])
        lattice = np.concatenate([np.unique(rows, axis=0), lattice[~still]], axis=0)
    return lattice


def _checked_actions(env: Any, actions: Any) -> np.ndarray:
    unwrapped = getattr(env, "unwrapped", env)
    m = int(np.prod(unwrapped.action_space.shape))
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != m or len(a) == 0:
        raise ValueError(f"actions must be a non-empty array (K, {m}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("actions must be finite")
    process = getattr(unwrapped, "process_actions", None)
    return a if process is None else np.asarray(process(a), dtype=np.float64)


def candidate_fields(
    geometry: NavGeometry, model: DynamicsModel, states: np.ndarray, actions: np.ndarray
) -> np.ndarray:
    """``F_k(s) = (clamp(s + f_theta(s, a_k)) - s) / dt`` for ``(M, n)`` states: ``(K, M, n)`` float64.

    ``actions`` are the executed (processed) ones; the model is queried in batches of ``FIELD_CHUNK``.
    """
    states = np.asarray(states, dtype=np.float64)
    dt = float(model.dt)
    out = np.empty((len(actions), *states.shape), dtype=np.float64)
    for k, a in enumerate(actions):
        for lo in range(0, len(states), FIELD_CHUNK):
            s = states[lo:lo + FIELD_CHUNK]
            delta = np.asarray(model.predict(s, np.tile(a, (len(s), 1))), dtype=np.float64)
            if delta.shape != s.shape or not np.all(np.isfinite(delta)):
                raise ValueError(f"model.predict returned shape {delta.shape} or non-finite values for "
                                 f"action {k} ({a.tolist()})")
            out[k, lo:lo + FIELD_CHUNK] = (geometry.clamp_states(s + delta) - s) / dt
    return out


def node_bound(bound: ErrorBound | Sequence[float], states: np.ndarray, actions: np.ndarray
               ) -> np.ndarray | None:
    """``max_k d(s, a_k)`` per state, ``(M, n)``, for a bound with ``.at`` whose value depends on the state
    or the action (a local bound); None for a constant bound."""
    if not isinstance(bound, ErrorBound) or not bound.is_local:
        return None
    at = bound.at
    out = np.zeros(states.shape, dtype=np.float64)
    for a in actions:
        for lo in range(0, len(states), FIELD_CHUNK):
            s = states[lo:lo + FIELD_CHUNK]
            d = np.asarray(at(s, np.tile(a, (len(s), 1))), dtype=np.float64)
            if d.shape != s.shape or not np.all(np.isfinite(d) & (d >= 0)):
                raise ValueError("the error bound's .at must return finite values >= 0 of shape (M, n)")
            np.maximum(out[lo:lo + FIELD_CHUNK], d, out=out[lo:lo + FIELD_CHUNK])
    if np.ptp(out, axis=0).max() == 0.0:
        return None
    return out


def safe_set_grid(geometry: NavGeometry, resolution: int | Sequence[int] | None = None) -> Grid:
    """``verifier.problem.default_grid``, with every periodic state dimension (a heading) made a periodic
    grid axis over exactly one period ``[arena_lo, arena_hi)``."""
    grid = default_grid(geometry, resolution)
    if not geometry.periodic_dims:
        return grid
    lo, hi = list(grid.lo), list(grid.hi)
    for i in geometry.periodic_dims:
        lo[i], hi[i] = float(geometry.arena_lo[i]), float(geometry.arena_hi[i])
    return Grid.from_bounds(lo=lo, hi=hi, shape=grid.shape, periodic_dims=tuple(geometry.periodic_dims))


# ---------------------------------------------------------------------------------------------- report
@dataclass
class SafeSetReport(ArrayReport):
    """The answer of :func:`safe_set`, serialised as ``safe_set.json`` with the arrays in ``.npz``.

    Arrays (``values``): ``v_star`` (V*), ``l_unsafe`` (l_C), ``l_initial`` (l_0) on the grid, and
    ``control_index``, the best action per node (an index into ``actions``).
    ``s_star_fraction``: the share of the grid nodes in S* = {V* > 0}; ``s0_fraction``: the share of the
    S0 nodes in S* (``|S* n S0| / |S0|``); ``s_star_s0_measure`` its volume (that share times vol(S0)).
    ``disturbance``: delta = d/dt (the largest per-node value when ``per_node_disturbance``).
    """

    WHAT: ClassVar[str] = "safe-set report"
    VERSION: ClassVar[int] = SAFE_SET_VERSION

    env_id: str
    grid_lo: list[float]
    grid_hi: list[float]
    grid_shape: list[int]
    horizon: float
    dt: float
    scheme: str
    error_bound: list[float]
    bound_kind: str
    disturbance: list[float]
    actions: list[list[float]]
    s_star_fraction: float
    s0_fraction: float
    s0_nodes: int
    s_star_s0_nodes: int
    s0_measure: float
    s_star_s0_measure: float
    periodic_dims: list[int] = field(default_factory=list)
    action_names: list[str] = field(default_factory=list)
    per_node_disturbance: bool = False
    steps: int = 0
    fingerprints: dict[str, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    memory_bytes: int = 0
    versions: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    report_version: int = SAFE_SET_VERSION
    values: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    # -- derived ---------------------------------------------------------------------------------
    @property
    def grid(self) -> Grid:
        return Grid.from_bounds(lo=self.grid_lo, hi=self.grid_hi, shape=tuple(self.grid_shape),
                                periodic_dims=tuple(self.periodic_dims))

    @property
    def action_array(self) -> np.ndarray:
        """The action lattice, ``(K, m)`` float64."""
        return np.asarray(self.actions, dtype=np.float64)

    @property
    def v_star(self) -> np.ndarray:
        return self.values["v_star"]

    @property
    def control_index(self) -> np.ndarray:
        return self.values["control_index"]

    def safe_mask(self) -> np.ndarray:
        """The grid nodes of S* = {V* > 0} (bool, ``grid.shape``)."""
        return self.v_star > 0

    def s0_mask(self) -> np.ndarray:
        """The grid nodes of S0 (bool, ``grid.shape``)."""
        return self.values["l_initial"] <= 0

    def eroded_values(self, cells: int = 1) -> np.ndarray:
        """V* lowered to its minimum over the ``(2 cells + 1)^n`` nodes around each node (wrapping on the
        periodic axes): a conservative V* between the nodes, for multilinear interpolation."""
        return self.eroded("v_star", int(cells), self.periodic_dims)

    def value_at(self, states: np.ndarray, cells: int = 1) -> np.ndarray:
        """The (eroded by ``cells``) V* interpolated at ``(M, n)`` states, ``(M,)``."""
        return self.grid.interpolate(self.eroded_values(cells), np.atleast_2d(states))

    def best_action(self, states: np.ndarray) -> np.ndarray:
        """The best lattice action at the nearest grid node of each ``(M, n)`` state, ``(M, m)``."""
        idx = self.grid.nearest_index(np.atleast_2d(states))
        return self.action_array[self.control_index[tuple(idx.T)]]

    # -- persistence -----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> SafeSetReport:
        """Read a report and its arrays, validating every field and array (no pickle is ever loaded);
        every error names the file."""
        path = Path(path)
        report, values = cls.read_files(path, _validate_fields)
        npz = path.with_suffix(".npz")
        _validate_arrays(values, tuple(report.grid_shape), len(report.actions), npz)
        report.values = values
        report_checks.check_safe_set_report(report, path)  # claims against the arrays
        return report


_FIELD_TYPES: dict[str, tuple[type, ...]] = {
    "env_id": (str,), "grid_lo": (list,), "grid_hi": (list,), "grid_shape": (list,),
    "horizon": (int, float), "dt": (int, float), "scheme": (str,), "error_bound": (list,),
    "bound_kind": (str,), "disturbance": (list,),
    "actions": (list,), "s_star_fraction": (int, float), "s0_fraction": (int, float), "s0_nodes": (int,),
    "s_star_s0_nodes": (int,), "s0_measure": (int, float), "s_star_s0_measure": (int, float),
    "fingerprints": (dict,),
}


def _validate_fields(data: dict[str, Any], path: Path) -> None:
    for name, types in _FIELD_TYPES.items():
        if name not in data:
            raise ValueError(f"{path}: field {name!r} is missing")
        value = data[name]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise ValueError(f"{path}: field {name!r} has type {type(value).__name__}")
    shape, lo, hi = data["grid_shape"], data["grid_lo"], data["grid_hi"]
    if not (len(shape) == len(lo) == len(hi)) or not all(isinstance(s, int) and s >= 3 for s in shape):
        raise ValueError(f"{path}: grid_shape/grid_lo/grid_hi are inconsistent: {shape}, {lo}, {hi}")
    if not all(isinstance(x, (int, float)) and np.isfinite(x) for x in lo + hi):
        raise ValueError(f"{path}: grid bounds must be finite numbers")
    for name in ("s_star_fraction", "s0_fraction"):
        if not 0.0 <= float(data[name]) <= 1.0:
            raise ValueError(f"{path}: {name} {data[name]} is not in [0, 1]")
    acts = data["actions"]
    try:
        arr = np.asarray(acts, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: actions are not a (K, m) table of numbers: {err}") from err
    if arr.ndim != 2 or len(arr) == 0 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{path}: actions must be a non-empty (K, m) table of finite numbers")
    if not float(data["horizon"]) > 0 or not float(data["dt"]) > 0:
        raise ValueError(f"{path}: horizon and dt must be > 0")


def _validate_arrays(values: dict[str, np.ndarray], shape: tuple[int, ...], k: int, npz: Path) -> None:
    for name in ("v_star", "l_unsafe", "l_initial", "control_index"):
        if name not in values:
            raise ValueError(f"{npz}: the array {name!r} is missing")
    for name, arr in values.items():
        if arr.shape != shape:
            raise ValueError(f"{npz}: array {name!r} has shape {arr.shape}, the grid is {list(shape)}")
        if name == "control_index":
            if arr.dtype.kind not in "iu" or arr.min() < 0 or arr.max() >= k:
                raise ValueError(f"{npz}: control_index must be integers in [0, {k}) (the action lattice)")
        elif arr.dtype.kind != "f" or not np.all(np.isfinite(arr)):
            raise ValueError(f"{npz}: array {name!r} must hold finite floats")


# ------------------------------------------------------------------------------------------ the solve
DEFAULT_MAX_SECONDS = 900.0  # as verify's: refuse, with the estimate, a safe set that would run for long


def estimate_seconds(geometry: NavGeometry, model: DynamicsModel, error_bound: ErrorBound | Sequence[float],
                     actions: np.ndarray, grid: Grid, horizon: float, solver: SolverSettings
                     ) -> tuple[float, int]:
    """Seconds and CFL steps of the controlled solve, from the candidate fields' and the bound's largest
    speeds on ``verifier.solve_cost``'s probe states: steps x (nodes x actions x the scheme's per-node
    cost + the per-step overhead). Indicative, as verify's estimate."""
    from verifier import solve_cost
    from verifier.problem import NODE_STEP_COST

    probe = solve_cost.probe_states(grid, geometry)
    speed = np.abs(candidate_fields(geometry, model, probe, actions)).max(axis=(0, 1))
    per_node = node_bound(error_bound, probe, actions)
    d = bound_values(error_bound, geometry.dim)[0] if per_node is None else per_node.max(axis=0)
    steps = solve_cost.cfl_steps(speed + d / geometry.dt, grid.spacing, horizon, solver.cfl)
    per_step = grid.size * grid.ndim * len(actions) * NODE_STEP_COST.get(solver.scheme, 8e-9)
    return steps * (per_step + solve_cost.STEP_OVERHEAD), steps


def safe_set(
    env: Any,
    model: DynamicsModel,
    error_bound: ErrorBound | Sequence[float],
    actions: np.ndarray | None = None,
    grid: Grid | int | Sequence[int] | None = None,
    horizon: float | None = None,
    *,
    solver: SolverSettings | None = None,
    progress: bool = False,
    max_memory: int | None = None,
    max_seconds: float | None = DEFAULT_MAX_SECONDS,
) -> SafeSetReport:
    """The maximal safe set S* of ``model`` augmented by ``error_bound`` (see the module docstring).

    Args:
        env: a SafeNav env (its ``unwrapped`` env gives the geometry, the action box and processing).
        model: the learnt model (``predict(states, actions) -> Delta s``, ``dt``).
        error_bound: the per-step bound ``d`` (an ``ErrorBound``, whose ``.at`` gives a per-node box when
            it is local, or a sequence).
        actions: the finite action set ``(K, m)``; default :func:`action_lattice`.
        grid: a ``Grid``, a number of nodes per axis or None (``verifier.problem.default_grid``).
        horizon: T in seconds (default the env's time limit).
        solver: the :class:`SolverSettings` of the solve (default ``SolverSettings()``).
        max_memory: refuse (``GridTooLargeError``) a solve estimated to need more bytes (default
            ``safe_nav_core.system.memory_cap``: 90 % of the available memory).
        max_seconds: refuse (``GridTooLargeError``, with the estimate) a solve estimated to take longer
            (:func:`estimate_seconds`; None: no limit), before anything grid-sized is computed."""
    solver = SolverSettings() if solver is None else solver
    unwrapped = getattr(env, "unwrapped", env)
    geometry = getattr(unwrapped, "geometry", None)
    if not isinstance(geometry, NavGeometry):
        raise TypeError("safe_set() needs a SafeNav env (whose unwrapped env has a NavGeometry .geometry)")
    timings: dict[str, float] = {}
    lattice = _checked_actions(env, action_lattice(env) if actions is None else actions)
    grid, horizon = check_problem(geometry, model, grid, horizon, make_grid=safe_set_grid)
    d, kind = bound_values(error_bound, geometry.dim)
    n, k = grid.ndim, len(lattice)

    memory = estimate_memory(grid.shape, n, solver.dtype, 0, callables=True, n_fields=k, per_node=True,
                             control=True)
    memory += grid.size * (k * n * 8 + 3 * 8)  # the stack as computed here, l_C, l_0 and V* in float64
    cap = memory_cap(max_memory)
    if memory > cap:
        raise GridTooLargeError(f"the safe set on grid {grid.shape} with {k} actions would need about "
                                f"{format_bytes(memory)} but {format_bytes(cap)} is allowed: use a coarser "
                                "grid or fewer actions")
    seconds, steps = estimate_seconds(geometry, model, error_bound, lattice, grid, horizon, solver)
    if max_seconds is not None and seconds > max_seconds:
        raise GridTooLargeError(f"the safe set on grid {grid.shape} with {k} actions over horizon "
                                f"{horizon:g} s would take about {seconds:.3g} s ({steps} solver steps; "
                                f"> max_seconds={max_seconds:g}): use a coarser grid, a shorter horizon or "
                                "fewer actions")

    t0 = time.perf_counter()
    points = grid.points.reshape(-1, n)
    fields_k = candidate_fields(geometry, model, points, lattice).reshape(k, *grid.shape, n)
    timings["fields"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    per_node = node_bound(error_bound, points, lattice)
    if per_node is None:
        delta = d / geometry.dt
    else:
        delta = (per_node / geometry.dt).reshape(*grid.shape, n)
    timings["bound"] = time.perf_counter() - t0

    l_c = geometry.sdf_unsafe(grid.points)
    l_0 = geometry.sdf_initial(grid.points)
    t0 = time.perf_counter()
    label = f"controlled BRT of C, V* ({k} actions, learnt model)"
    res = brt(grid, fields_k, l_c, horizon, disturbance=delta, solver=solver,
              progress=label if progress else False, control="max")
    timings["solve"] = time.perf_counter() - t0
    del fields_k
    v_star = np.asarray(res.values, dtype=np.float64)
    index = np.asarray(res.control_index, dtype=np.int64)

    in_s0 = l_0 <= 0
    s_star = v_star > 0
    n_s0 = int(in_s0.sum())
    n_both = int((in_s0 & s_star).sum())
    s0_measure = float(geometry.initial_set.volume())
    s0_fraction = n_both / n_s0 if n_s0 else 0.0
    notes = []
    if n_s0 == 0:
        notes.append("no grid node lies inside S0: refine the grid")
    timings["total"] = sum(timings.values())
    names = list(getattr(unwrapped, "action_names", ()) or ())
    return SafeSetReport(
        env_id=geometry.name, grid_lo=[float(x) for x in grid.lo], grid_hi=[float(x) for x in grid.hi],
        grid_shape=list(grid.shape), periodic_dims=list(grid.periodic_dims), horizon=horizon,
        dt=geometry.dt, scheme=solver.scheme, error_bound=d.tolist(), bound_kind=kind,
        disturbance=(np.max(delta.reshape(-1, n), axis=0) if per_node is not None else delta).tolist(),
        actions=lattice.tolist(), action_names=names, per_node_disturbance=per_node is not None,
        s_star_fraction=float(s_star.mean()), s0_fraction=float(s0_fraction), s0_nodes=n_s0,
        s_star_s0_nodes=n_both, s0_measure=s0_measure, s_star_s0_measure=float(s0_fraction * s0_measure),
        steps=int(res.steps), fingerprints=fingerprints_of(env, model, None, (d, kind)), timings=timings,
        memory_bytes=int(memory), versions=versions(), notes=notes,
        values={"v_star": v_star, "l_unsafe": l_c, "l_initial": l_0, "control_index": index},
    )


# ------------------------------------------------------------------------------------------- coverage
def coverage_details(safety_report: Any, safe_set_report: SafeSetReport, *, check_bound: bool = True
                     ) -> dict[str, Any]:
    """How much of ``S* n S0`` a verified controller's ``S_safe`` covers, by grid nodes (the grid is
    uniform, so node counts are volumes): ``coverage = |S_safe n S*| / |S* n S0|``, NaN when ``S* n S0``
    is empty. ``outside`` counts the nodes of S_safe outside S* (0 in exact arithmetic, where
    S_safe(pi) is a subset of S*; a few near the boundary from the different erosions).

    Refuses (ValueError) reports on different grids or of different envs, models or (``check_bound``)
    error bounds, as told by their fingerprints.
    """
    a, b = safety_report, safe_set_report
    same_grid = (list(a.grid_shape) == list(b.grid_shape)
                 and np.allclose(a.grid_lo, b.grid_lo, rtol=0, atol=1e-9)
                 and np.allclose(a.grid_hi, b.grid_hi, rtol=0, atol=1e-9))
    if not same_grid:
        raise ValueError(f"the reports are on different grids: {a.grid_shape} on [{a.grid_lo}, {a.grid_hi}] "
                         f"and {b.grid_shape} on [{b.grid_lo}, {b.grid_hi}]: compute the safe set on the "
                         "verification's grid")
    if a.env_id != b.env_id:
        raise ValueError(f"the reports are of different envs: {a.env_id} and {b.env_id}")
    keys = ["env", "env_config", "model"] + (["bound"] if check_bound else [])
    fa, fb = a.fingerprints or {}, b.fingerprints or {}
    for key in keys:
        if key in fa and key in fb and fa[key] != fb[key]:
            raise ValueError(f"the reports were made for different {key}s ({key} fingerprints {fa[key]} and "
                             f"{fb[key]})")
    s_safe = np.asarray(a.safe_mask(), dtype=bool)
    target = b.safe_mask() & b.s0_mask()
    n_target = int(target.sum())
    covered = int((s_safe & target).sum())
    return {
        "coverage": covered / n_target if n_target else float("nan"),
        "s_safe_nodes": int(s_safe.sum()),
        "s_star_s0_nodes": n_target,
        "covered_nodes": covered,
        "outside": int((s_safe & ~b.safe_mask()).sum()),
    }


def coverage(safety_report: Any, safe_set_report: SafeSetReport, *, check_bound: bool = True) -> float:
    """``vol(S_safe(pi)) / vol(S* n S0)`` on the common grid (``coverage_details``' ``coverage``)."""
    return float(coverage_details(safety_report, safe_set_report, check_bound=check_bound)["coverage"])
