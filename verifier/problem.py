"""The reachability problem a verification or a safe set solves, set up and checked before any solve:
the grid (its defaults and bounds), the problem checks, the env's parts, the error bound as the
solver and the report need it, the fingerprints of what is verified, and the cost estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, is_dataclass
from typing import Any

import numpy as np

from safe_nav_core.interfaces import ConstantBound, DynamicsModel, ErrorBound, StatePolicy
from safe_nav_envs.geometry import NavGeometry
from verifier import fingerprint as fp
from verifier import solve_cost
from verifier.closed_loop import ClosedLoop, TrueStep
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.levelset.solver import estimate_memory

GRID_MARGIN_CELLS = 4  # grid = arena grown by this many cells on every side without a hard bound
DEFAULT_RESOLUTION = {2: 201, 3: 81}
AUTO_RESOLUTIONS = {2: (201, 301, 401, 601, 801), 3: (81, 121, 161)}
FIELD_CHUNK = 65536  # states per batched policy/model evaluation
# Seconds per grid node, per time step and per state dimension of one solve (measured on the 2-core
# project machine, benchmarks/solver.py); used only to refuse a verification that would run for hours.
NODE_STEP_COST = {"first": 2e-9, "eno2": 4e-9, "weno3": 5e-9, "weno5": 8e-9}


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
        check_grid_argument(grid, geometry.dim)
        grid = (make_grid or default_grid)(geometry, grid)
    if grid.ndim != geometry.dim:
        raise ValueError(f"grid has {grid.ndim} dimensions, the env's state has {geometry.dim}")
    check_grid_bounds(grid, geometry)
    horizon = geometry.horizon if horizon is None else _number(horizon, "horizon")
    if not np.isfinite(horizon) or horizon <= 0:
        raise ValueError(f"horizon must be finite and > 0, got {horizon}")
    if horizon < geometry.dt:
        raise ValueError(f"horizon = {horizon:g} s is shorter than one step of the env (dt = "
                         f"{geometry.dt:g} s): the closed loop is verified step by step; give at least one "
                         "step")
    return grid, horizon


def _number(value: Any, name: str) -> float:
    """``value`` as a float; ValueError naming ``name`` when it is not a number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number of seconds, got {value!r}")
    return float(value)


def _whole(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def check_grid_argument(grid: Any, dim: int) -> None:
    """Refuse a ``grid`` argument that is none of the accepted kinds, in one message that names them (a
    float such as 41.7 is never truncated to 41)."""
    if grid is None or _whole(grid):
        return
    if isinstance(grid, (list, tuple, np.ndarray)) and len(grid) == dim and all(_whole(v) for v in grid):
        return
    raise ValueError(f"grid must be a whole number of nodes per axis (e.g. 201), {dim} such numbers (one per "
                     f"axis), a verifier Grid, 'auto' (verify only) or None (the default); got {grid!r}")


def is_local(error_bound: ErrorBound | Sequence[float]) -> bool:
    """Whether the bound depends on the state or the action (a local ``ErrorBound``)."""
    return isinstance(error_bound, ErrorBound) and bool(error_bound.is_local)


def bound_values(error_bound: ErrorBound | Sequence[float], dim: int) -> tuple[np.ndarray, str]:
    """The per-dimension bound d and its kind from an ``ErrorBound`` or plain numbers (kind "given")."""
    bound = error_bound if isinstance(error_bound, ErrorBound) else ConstantBound(error_bound)
    kind = str(bound.kind)
    d = np.asarray(bound.d, dtype=np.float64).reshape(-1)
    if d.size == 1:
        d = np.repeat(d, dim)
    if d.shape != (dim,):
        raise ValueError(f"error bound has {d.size} values, the state has {dim} dimensions")
    if np.any(~np.isfinite(d)) or np.any(d < 0):
        raise ValueError(f"error bound must be finite and non-negative, got {d.tolist()}")
    return d, kind


def bound_summary(error_bound: ErrorBound | Sequence[float], kind: str, d: np.ndarray, local: bool
                  ) -> dict[str, Any]:
    """What the report states about the bound: kind, level, calibration source and size, and the coverage
    measured on held-out transitions, from those fields of a bound dataclass that has them (as
    ``training.error_bound.ErrorBound``)."""
    out: dict[str, Any] = {"kind": kind, "state_dependent": local,
                           "d" if not local else "d_envelope": [float(x) for x in d]}
    recorded = {f.name for f in fields(error_bound)} if is_dataclass(error_bound) else set()
    for name in ("alpha", "source", "n", "n_episodes", "q", "q_time", "score", "q_path", "coverage"):
        value = getattr(error_bound, name) if name in recorded else None
        if value is not None:
            out[name] = value
    return out


def bound_print_values(error_bound: ErrorBound | Sequence[float], geometry: NavGeometry, env: Any,
                       d: np.ndarray, local: bool) -> np.ndarray:
    """The bound's values for its fingerprint: ``d``, or ``d(s, a)`` at the fixed probe pairs."""
    if not local or env.action_low is None:
        return d
    states = fp.probe_states(geometry)
    return np.asarray(error_bound.at(states, fp.probe_actions(env.action_low, env.action_high, len(states))))


@dataclass(frozen=True)
class EnvParts:
    """What verify() reads of the env: geometry, true dynamics, action processing, configuration."""

    geometry: NavGeometry
    true_step: TrueStep | None
    process: Any
    action_low: Any
    action_high: Any
    config: Any


def env_parts(env_or_geometry: Any) -> EnvParts:
    """The parts of a SafeNav env (or a bare ``NavGeometry``) that a verification reads."""
    if isinstance(env_or_geometry, NavGeometry):
        return EnvParts(env_or_geometry, None, None, None, None, None)
    unwrapped = getattr(env_or_geometry, "unwrapped", env_or_geometry)
    geometry = getattr(unwrapped, "geometry", None)
    if not isinstance(geometry, NavGeometry):
        raise TypeError("verify() needs a NavGeometry or a SafeNav env (whose unwrapped env has .geometry)")
    space = getattr(unwrapped, "action_space", None)
    return EnvParts(geometry, getattr(unwrapped, "true_step", None),
                    getattr(unwrapped, "process_actions", None), getattr(space, "low", None),
                    getattr(space, "high", None), getattr(unwrapped, "config", None))


def fingerprints_of(env_or_geometry: Any, model: DynamicsModel | None, policy: StatePolicy | None,
                    bound: tuple[np.ndarray, str] | None) -> dict[str, str]:
    """The fingerprints of what a report verifies (see ``verifier.fingerprint``)."""
    e = env_parts(env_or_geometry)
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


def estimate_cost(grid: Grid, geometry: NavGeometry, loop: ClosedLoop, horizon: float,
                  solver: SolverSettings, with_true: bool, true_step: TrueStep | None = None,
                  speed: solve_cost.Speeds | None = None) -> tuple[int, float]:
    """Bytes and seconds the whole verification will take, before any grid-sized allocation.

    Memory: the grid points, both fields, the level sets and every stored value function, plus one
    solve's working set. Time: CFL steps x (nodes x ``NODE_STEP_COST`` + ``STEP_OVERHEAD``) summed over
    the solves, the step counts from the speeds on 4096 probe states (``verifier.solve_cost``: the learnt
    field and the bound for the learnt solves, the true field, given ``true_step``, for the true FRT);
    the time is indicative, the memory an upper estimate. ``speed``: those speeds when already probed
    (``solve_cost.speeds`` with the same ``true_step``).
    """
    n, size = grid.ndim, grid.size
    k = len(geometry.obstacles)
    solves = k + 2 + int(with_true)
    per_node = n * 8 * 3 + 8 * (k + 2) + 4 * (solves + 1)
    memory = size * per_node + estimate_memory(grid.shape, n, solver.dtype, 0, callables=False)
    if speed is None:
        speed = solve_cost.speeds(grid, geometry, loop, true_step if with_true else None)
    steps = solve_cost.solve_steps(speed, grid.spacing, horizon, solver.cfl, k + 2)
    if with_true and true_step is None:
        steps += solve_cost.cfl_steps(speed.field, grid.spacing, horizon, solver.cfl)
    seconds = steps * (size * n * NODE_STEP_COST.get(solver.scheme, 8e-9) + solve_cost.STEP_OVERHEAD)
    return int(memory), float(seconds)


def batched(fn, points: np.ndarray) -> np.ndarray:
    """``fn`` on ``points`` in batches of ``FIELD_CHUNK`` states, concatenated."""
    return np.concatenate([fn(points[i:i + FIELD_CHUNK]) for i in range(0, len(points), FIELD_CHUNK)], axis=0)



__all__ = [
    "AUTO_RESOLUTIONS", "DEFAULT_RESOLUTION", "FIELD_CHUNK", "GRID_MARGIN_CELLS", "NODE_STEP_COST",
    "EnvParts",
    "batched", "bound_print_values", "bound_summary", "bound_values", "check_grid_bounds", "check_problem",
    "default_grid", "env_parts", "estimate_cost", "fingerprints_of", "is_local",
]
