"""Safety verification of a closed loop (paper section 3.2): the FRT verdict, the BRT and S_safe.

Names from the paper, defined once here:

- S0: the set of initial states; C: the unsafe set (obstacles inflated by the robot's radius);
- FRT (forward reachable tube): every state the augmented closed loop can reach from S0 within the
  horizon T under some disturbance within the error bound. The controller is *safe* iff FRT n C = {}.
- BRT (backward reachable tube) of C: every state from which some disturbance drives the closed loop
  into C within T. S_unsafe = BRT n S0 and S_safe = S0 minus S_unsafe: the starts from which even an
  unsafe controller stays safe.

Level sets: ``l_C`` and ``l_0`` are the signed distances to C and S0 (negative inside); the FRT is
``{W <= 0}`` and the BRT ``{V <= 0}`` (solver conventions in ``verifier.solver``).
"""

from __future__ import annotations

import copy
import json
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav_envs.geometry import NavGeometry
from training.interfaces import DynamicsModel, StatePolicy
from training.io import atomic_write, atomic_write_text
from verifier.closed_loop import TrueStep, disturbance_from_bound, learnt_field, true_field
from verifier.grid import Grid
from verifier.solver import brt, frt

REPORT_VERSION = 1
GRID_MARGIN_CELLS = 4  # grid = arena grown by this many cells on every side
DEFAULT_RESOLUTION = {2: 201, 3: 81}


@dataclass(frozen=True)
class TubeCheck:
    """How a tube meets a set: ``margin = min_s max(tube(s), set(s))``; they meet iff margin <= 0."""

    safe: bool
    margin: float
    hit_obstacles: list[int]  # numbered from 1, as in the paper's figures


@dataclass
class SafetyReport:
    """The answer of :func:`verify`, serialised to ``report.json`` with the value functions in ``.npz``.

    ``verdict`` is the FRT's answer over the augmented learnt model; ``frt_true`` the same over the true
    dynamics (no disturbance). ``brt_unsafe_fraction`` has one entry per obstacle (1-based keys) and
    ``"union"``. ``safe_fraction`` is the share of S0 (by grid nodes inside S0) outside the union BRT.
    ``consistent`` says whether "FRT misses C" and "S_unsafe is empty" agree; when not, ``notes`` says how.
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
    timings: dict[str, float] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    ground_truth: dict[str, Any] | None = None
    adversarial: dict[str, Any] | None = None
    report_version: int = REPORT_VERSION
    values: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)
    _eroded: dict[float, np.ndarray] = field(default_factory=dict, init=False, repr=False, compare=False)

    # -- derived ---------------------------------------------------------------------------------
    @property
    def safe(self) -> bool:
        return self.verdict == "safe"

    @property
    def grid(self) -> Grid:
        return Grid.from_bounds(lo=self.grid_lo, hi=self.grid_hi, shape=tuple(self.grid_shape))

    def is_safe_start(
        self,
        states: np.ndarray,
        margin_cells: float | None = None,
        geometry: NavGeometry | None = None,
    ) -> np.ndarray:
        """Whether each state lies in S_safe, erring towards unsafe; ``(M, n) -> (M,)`` bools.

        A state is a safe start iff it lies in S0 and the union BRT's value, lowered to its minimum over
        the ``margin_cells`` grid cells around each node (default ``safe_start_margin_cells``, one cell),
        is positive there (multilinear interpolation). S0 membership uses ``geometry``'s exact signed
        distance when given, else the stored level set of S0.
        """
        k = self.safe_start_margin_cells if margin_cells is None else float(margin_cells)
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        if states.shape[-1] != len(self.grid_shape) or states.ndim != 2:
            raise ValueError(f"states must have shape (M, {len(self.grid_shape)}), got {states.shape}")
        grid = self.grid
        if geometry is not None:
            in_s0 = geometry.sdf_initial(states) <= 0
        else:
            in_s0 = grid.interpolate(self.values["l_initial"], states) <= 0
        return in_s0 & (grid.interpolate(self.eroded_brt(k), states) > 0)

    def eroded_brt(self, margin_cells: float | None = None) -> np.ndarray:
        """The union BRT's values lowered to their minimum over ``margin_cells`` cells (cached)."""
        k = self.safe_start_margin_cells if margin_cells is None else float(margin_cells)
        if k not in self._eroded:
            self._eroded[k] = eroded_values(self.values["brt_union"], k)
        return self._eroded[k]

    # -- persistence -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The JSON part of the report (everything but the value functions)."""
        skip = ("values", "_eroded")
        return copy.deepcopy({f.name: getattr(self, f.name) for f in fields(self) if f.name not in skip})

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``path`` (JSON) and the value functions beside it (same name, ``.npz``), atomically."""
        path = Path(path)
        atomic_write(path.with_suffix(".npz"), lambda tmp: np.savez_compressed(tmp, **self.values))
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> SafetyReport:
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"cannot read safety report {path}: {err}") from err
        if data.get("report_version") != REPORT_VERSION:
            raise ValueError(f"{path} is not a SafeNav safety report of version {REPORT_VERSION}")
        npz = path.with_suffix(".npz")
        try:
            with np.load(npz) as z:
                values = {k: z[k] for k in z.files}
        except (OSError, ValueError) as err:
            raise ValueError(f"cannot read the value functions {npz}: {err}") from err
        known = set(cls.__dataclass_fields__)
        report = cls(**{k: v for k, v in data.items() if k in known})
        report.values = values
        for name, arr in values.items():
            if arr.shape != tuple(report.grid_shape):
                raise ValueError(f"{npz}: array {name!r} has shape {arr.shape}, grid is {report.grid_shape}")
        return report


def eroded_values(values: np.ndarray, margin_cells: float) -> np.ndarray:
    """``values`` lowered to their minimum over a ``(2k+1)^n`` neighbourhood, ``k = ceil(margin_cells)``."""
    k = int(np.ceil(margin_cells))
    if k <= 0:
        return values
    from scipy.ndimage import minimum_filter

    return minimum_filter(values, size=2 * k + 1, mode="nearest")


def default_grid(geometry: NavGeometry, resolution: int | Sequence[int] | None = None) -> Grid:
    """A node-centred grid over the arena grown by a few cells on every side."""
    n = geometry.dim
    if resolution is None:
        resolution = DEFAULT_RESOLUTION.get(n, 41)
    shape = (int(resolution),) * n if np.isscalar(resolution) else tuple(int(r) for r in resolution)
    if len(shape) != n or min(shape) < 8:
        raise ValueError(f"grid resolution must give {n} sizes of at least 8, got {shape}")
    lo, hi = np.asarray(geometry.arena_lo, float), np.asarray(geometry.arena_hi, float)
    cells = np.asarray(shape) - 1 - 2 * GRID_MARGIN_CELLS
    h = (hi - lo) / cells
    return Grid.from_bounds(lo=lo - GRID_MARGIN_CELLS * h, hi=hi + GRID_MARGIN_CELLS * h, shape=shape)


def bound_values(error_bound: Any, dim: int) -> tuple[np.ndarray, str]:
    """The per-dimension bound d and its kind from an ``ErrorBound`` or a plain sequence."""
    kind = str(getattr(error_bound, "kind", "given"))
    raw = getattr(error_bound, "d", error_bound)  # training.error_bound.ErrorBound keeps d in .d
    d = np.asarray(raw, dtype=np.float64).reshape(-1)
    if d.size == 1:
        d = np.repeat(d, dim)
    if d.shape != (dim,):
        raise ValueError(f"error bound has {d.size} values, the state has {dim} dimensions")
    return d, kind


def tube_check(tube: np.ndarray, geometry: NavGeometry, points: np.ndarray) -> TubeCheck:
    """Where the tube ``{tube <= 0}`` meets each inflated obstacle (``max(tube, l_Ci) <= 0``)."""
    margins = [float(np.max([tube, geometry.sdf_obstacle(points, i)], axis=0).min())
               for i in range(len(geometry.obstacles))]
    hits = [i + 1 for i, m in enumerate(margins) if m <= 0]
    return TubeCheck(safe=not hits, margin=min(margins), hit_obstacles=hits)


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("safe-nav", "numpy", "numba", "torch", "stable-baselines3", "gymnasium"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def _geometry_of(env_or_geometry: Any) -> tuple[NavGeometry, TrueStep | None]:
    if isinstance(env_or_geometry, NavGeometry):
        return env_or_geometry, None
    unwrapped = getattr(env_or_geometry, "unwrapped", env_or_geometry)
    geometry = getattr(unwrapped, "geometry", None)
    if not isinstance(geometry, NavGeometry):
        raise TypeError("verify() needs a NavGeometry or a SafeNav env (whose unwrapped env has .geometry)")
    return geometry, getattr(unwrapped, "true_step", None)


def verify(
    env_or_geometry: Any,
    model: DynamicsModel,
    policy: StatePolicy,
    error_bound: Any,
    grid: Grid | int | Sequence[int] | None = None,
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
) -> SafetyReport:
    """Verify ``policy`` on ``model`` augmented by ``error_bound`` (see the module docstring).

    Args:
        env_or_geometry: a SafeNav env (its geometry and ``true_step`` are used) or a ``NavGeometry``.
        model: the learnt model (``predict(states, actions) -> Delta s``, ``dt``).
        policy: the controller, batched over states.
        error_bound: per-dimension per-step bound ``d`` (an ``ErrorBound`` or a sequence).
        grid: a ``Grid``, or the number of nodes per dimension, or ``None`` for the default
            (201 per dimension in 2-D, 81 in 3-D) over the arena with a margin.
        horizon: T in seconds; default the env's time limit.
        scheme: the solver's upwind scheme ("weno5" default, "weno3", "eno2", "first").
        true_step: the true one-step map; default the env's ``true_step``. Used for the FRT over the
            true dynamics (skipped when absent or ``with_true_dynamics`` is false).
    """
    geometry, env_true_step = _geometry_of(env_or_geometry)
    true_step = true_step or env_true_step
    timings: dict[str, float] = {}
    if abs(float(model.dt) - geometry.dt) > 1e-12:
        raise ValueError(f"model dt {model.dt} differs from the env's dt {geometry.dt}")
    if not isinstance(grid, Grid):
        grid = default_grid(geometry, grid)
    if grid.ndim != geometry.dim:
        raise ValueError(f"grid has {grid.ndim} dimensions, the env's state has {geometry.dim}")
    horizon = geometry.horizon if horizon is None else float(horizon)
    d, kind = bound_values(error_bound, geometry.dim)
    delta = disturbance_from_bound(d, geometry.dt)

    t0 = time.perf_counter()
    points = grid.points.reshape(-1, grid.ndim)
    field_learnt = learnt_field(points, model, policy).reshape(grid.points.shape)
    timings["field_learnt"] = time.perf_counter() - t0

    l_0 = geometry.sdf_initial(grid.points)
    l_obstacles = [geometry.sdf_obstacle(grid.points, i) for i in range(len(geometry.obstacles))]
    l_c = np.min(l_obstacles, axis=0)
    solve = dict(scheme=scheme, cfl=cfl, dtype=dtype, device=device, progress=progress)

    t0 = time.perf_counter()
    w_learnt = frt(grid, field_learnt, l_0, horizon, disturbance=delta, **solve).values
    timings["frt_learnt"] = time.perf_counter() - t0
    check = tube_check(w_learnt, geometry, grid.points)
    values: dict[str, np.ndarray] = {"frt_learnt": w_learnt, "l_unsafe": l_c, "l_initial": l_0}

    frt_true = None
    if with_true_dynamics and true_step is not None:
        t0 = time.perf_counter()
        field_true = true_field(points, true_step, policy, geometry.dt).reshape(grid.points.shape)
        timings["field_true"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        w_true = frt(grid, field_true, l_0, horizon, disturbance=np.zeros(geometry.dim), **solve).values
        timings["frt_true"] = time.perf_counter() - t0
        values["frt_true"] = w_true
        true_check = tube_check(w_true, geometry, grid.points)
        frt_true = {"verdict": "safe" if true_check.safe else "unsafe", "margin": true_check.margin,
                    "hit_obstacles": true_check.hit_obstacles}

    in_s0 = l_0 <= 0
    n_s0 = int(in_s0.sum())
    if n_s0 == 0:
        raise ValueError("no grid node lies inside S0: refine the grid")
    fractions: dict[str, float] = {}
    for i, l_i in enumerate(l_obstacles):
        t0 = time.perf_counter()
        v = brt(grid, field_learnt, l_i, horizon, disturbance=delta, **solve).values
        timings[f"brt_obstacle{i + 1}"] = time.perf_counter() - t0
        values[f"brt_obstacle{i + 1}"] = v
        fractions[str(i + 1)] = float((in_s0 & (v <= 0)).sum() / n_s0)
    t0 = time.perf_counter()
    v_union = brt(grid, field_learnt, l_c, horizon, disturbance=delta, **solve).values
    timings["brt_union"] = time.perf_counter() - t0
    values["brt_union"] = v_union
    unsafe = in_s0 & (v_union <= 0)
    fractions["union"] = float(unsafe.sum() / n_s0)

    notes: list[str] = []
    s_unsafe_empty = not unsafe.any()
    consistent = check.safe == s_unsafe_empty
    if not consistent:
        notes.append(
            f"FRT and BRT disagree: the FRT says {'safe' if check.safe else 'unsafe'} "
            f"(margin {check.margin:.4g}) but S_unsafe has {int(unsafe.sum())} of {n_s0} S0 grid nodes; "
            "refine the grid to resolve it"
        )
    per_obstacle_union = np.min([values[f"brt_obstacle{i + 1}"] for i in range(len(l_obstacles))], axis=0)
    mismatch = int(((per_obstacle_union <= 0) != (v_union <= 0)).sum())
    if mismatch:
        notes.append(f"the union BRT and the union of per-obstacle BRTs differ on {mismatch} grid nodes")

    s0_measure = float(geometry.initial_set.volume())
    safe_fraction = 1.0 - fractions["union"]
    timings["total"] = sum(timings.values())
    return SafetyReport(
        env_id=geometry.name,
        verdict="safe" if check.safe else "unsafe",
        margin=check.margin,
        hit_obstacles=check.hit_obstacles,
        frt_true=frt_true,
        brt_unsafe_fraction=fractions,
        safe_fraction=safe_fraction,
        s0_measure=s0_measure,
        safe_measure=safe_fraction * s0_measure,
        consistent=consistent,
        error_bound=d.tolist(),
        bound_kind=kind,
        disturbance=delta.tolist(),
        grid_lo=[float(a[0]) for a in grid.axes],
        grid_hi=[float(a[-1]) for a in grid.axes],
        grid_shape=list(grid.shape),
        scheme=scheme,
        horizon=horizon,
        dt=geometry.dt,
        safe_start_margin_cells=safe_start_margin_cells,
        timings=timings,
        versions=_versions(),
        notes=notes,
        values=values,
    )
