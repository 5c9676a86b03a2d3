"""The reports of the verifier and how they are stored: :class:`SafetyReport` (the answer of ``verify``)
and the base it shares with ``verifier.maximal_safe_set.SafeSetReport``.

A report is a dataclass: its fields are written as JSON (``report.json``), its arrays (the value
functions) into the ``.npz`` beside it, with a digest of each array in the JSON. ``load`` reads both
without pickle, checks every field's type, every array's shape, dtype and digest, and the report's
claims against its arrays (``verifier.report_checks``); every error names the file.
"""

from __future__ import annotations

import copy
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from safe_nav_core.io import atomic_write, atomic_write_text
from safe_nav_envs.geometry import NavGeometry
from verifier import counterexample as cex_search
from verifier import exclusions as excl
from verifier import report_checks
from verifier.levelset.grid import Grid
from verifier.s0_lattice import LATTICE_ARRAY, S0Lattice

__all__ = ["ArrayReport", "SafeStarts", "SafetyReport", "in_exclusions", "REPORT_VERSION", "VERDICTS",
           "eroded_values", "read_report_files"]

REPORT_VERSION = 2
VERDICTS = ("safe", "unsafe", "inconclusive")


def eroded_values(values: np.ndarray, margin_cells: float, periodic_dims: Sequence[int] = ()) -> np.ndarray:
    """``values`` lowered to their minimum over a ``(2k+1)^n`` neighbourhood, ``k = ceil(margin_cells)``
    (wrapping around on the ``periodic_dims`` axes, clamped at the edges of the others)."""
    k = int(np.ceil(margin_cells))
    if k <= 0:
        return values
    from scipy.ndimage import minimum_filter

    modes = ["wrap" if i in periodic_dims else "nearest" for i in range(values.ndim)]
    return minimum_filter(values, size=2 * k + 1, mode=modes)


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


def in_exclusions(states: np.ndarray, exclusions: list[dict[str, list[float]]], grid: Grid) -> np.ndarray:
    """Whether each state lies in one of the boxes S_safe leaves out (``verifier.exclusions``)."""
    return excl.excluded(states, exclusions, tuple(int(i) for i in grid.periodic_dims),
                         lambda i: float(grid.hi[i] - grid.lo[i]))


@dataclass
class SafeStarts:
    """S_safe on a grid: the states of S0 where the union BRT, eroded by some cells (``eroded_brt``), is
    positive, or (the trajectory route) that the finer lattice of S0 holds (``lattice``,
    ``verifier.s0_lattice``), less the excluded boxes. What a :class:`SafetyReport` answers with, and
    what the verification asks before its report exists."""

    grid: Grid
    l_initial: np.ndarray
    eroded_brt: np.ndarray
    exclusions: list[dict[str, list[float]]] = field(default_factory=list)
    lattice: S0Lattice | None = None

    def contains(self, states: np.ndarray, geometry: NavGeometry | None = None) -> np.ndarray:
        """Whether each of ``(M, n)`` finite states lies in S_safe (multilinear interpolation; S0 by
        ``geometry``'s exact signed distance when given, else by the level set ``l_initial``)."""
        if geometry is not None:
            in_s0 = geometry.sdf_initial(states) <= 0
        else:
            in_s0 = self.grid.interpolate(self.l_initial, states) <= 0
        held = self.grid.interpolate(self.eroded_brt, states) > 0
        if self.lattice is not None:
            held |= self.lattice.contains(states)
        return in_s0 & held & ~in_exclusions(states, self.exclusions, self.grid)

    def mask(self) -> np.ndarray:
        """The grid nodes of S_safe (bool, ``grid.shape``)."""
        mask = (self.l_initial <= 0) & (self.eroded_brt > 0)
        if self.lattice is not None:
            s0 = self.l_initial <= 0
            mask[s0] |= self.lattice.contains(self.grid.points[s0])
        if self.exclusions and mask.any():
            nodes = self.grid.points[mask]
            mask[mask] = ~in_exclusions(nodes, self.exclusions, self.grid)
        return mask

    def fraction(self) -> float:
        """The share of S0 in S_safe: of the grid's S0 nodes, or of the lattice's when there is one (S0
        there by the interpolated ``l_initial``)."""
        if self.lattice is None:
            return float(self.mask().sum() / max(int((self.l_initial <= 0).sum()), 1))
        nodes = self.lattice.grid.points.reshape(-1, self.grid.ndim)
        s0 = nodes[self.grid.interpolate(self.l_initial, nodes) <= 0]
        return float(self.contains(s0).mean()) if len(s0) else 0.0


class ArrayReport:
    """What :class:`SafetyReport` and ``verifier.maximal_safe_set.SafeSetReport`` share: JSON fields
    (the dataclass fields but ``NOT_SAVED``) and the arrays in ``values``, written to ``path`` and
    ``path.npz`` atomically, read back without pickle and validated, and the arrays eroded by some cells.

    A subclass is a dataclass with a ``values`` field and sets ``WHAT`` (its name in error messages),
    ``VERSION`` (its ``report_version``) and ``NOT_SAVED``.
    """

    WHAT: ClassVar[str] = "report"
    VERSION: ClassVar[int] = 0
    NOT_SAVED: ClassVar[tuple[str, ...]] = ("values",)
    values: dict[str, np.ndarray]

    def to_dict(self) -> dict[str, Any]:
        """The JSON part of the report (everything but the arrays)."""
        saved = [f.name for f in fields(self) if f.name not in self.NOT_SAVED]
        out = copy.deepcopy({name: getattr(self, name) for name in saved})
        return out | {report_checks.DIGEST_KEY: report_checks.array_manifest(self.values)}

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``path`` (JSON) and the arrays beside it (same name, ``.npz``), atomically."""
        path = Path(path)
        atomic_write(path.with_suffix(".npz"), lambda tmp: np.savez_compressed(tmp, **self.values),
                     suffix=".npz")
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2))
        return path

    @classmethod
    def read_files(cls, path: Path, validate: Callable[[dict[str, Any], Path], None]) -> tuple[Any, dict]:
        """The report from ``path`` (JSON, checked by ``validate(data, path)``) and its arrays from the
        ``.npz`` beside it (:func:`read_report_files`); the caller validates the arrays."""
        return read_report_files(cls, path, cls.WHAT, cls.VERSION, validate)

    def eroded(self, name: str, cells: float, periodic_dims: Sequence[int]) -> np.ndarray:
        """The array ``name`` lowered to its minimum over the cells around each node
        (:func:`eroded_values`)."""
        return eroded_values(self.values[name], cells, periodic_dims)


@dataclass
class SafetyReport(ArrayReport):
    """The answer of :func:`verify`, serialised to ``report.json`` with the value functions in ``.npz``.

    ``verdict`` is "safe", "unsafe" or "inconclusive" (module docstring); ``reasons`` lists why a verdict
    is not "safe"; ``counterexample`` the replayable proof of "unsafe"; ``self_checks`` the tube checks;
    ``frt_true`` the same FRT analysis over the true dynamics (no disturbance). ``brt_unsafe_fraction``
    has one entry per obstacle (1-based keys) and ``"union"``. ``safe_fraction`` is the share of S0 (by
    grid nodes inside S0) in S_safe, the union BRT eroded by ``safe_start_margin_cells`` cells: the one
    set that ``is_safe_start``, ``safe_mask``, the figures and ``VerifiedPolicy`` use.
    ``fingerprints`` bind the report to the policy, model, bound and env it verified.
    """

    WHAT: ClassVar[str] = "safety report"
    VERSION: ClassVar[int] = REPORT_VERSION
    NOT_SAVED: ClassVar[tuple[str, ...]] = ("values", "_eroded")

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
    # what the verdict rests on: the per-step box (robust) or the trajectory bound (probabilistic, alpha)
    guarantee: dict[str, Any] = field(default_factory=dict)
    # what real episodes say of the real system (verifier.real_system): episodes, collisions, epsilon_95
    real_system: dict[str, Any] | None = None
    # the trajectory route's finer lattice of S0 (verifier.s0_lattice): its grid, refinement and checks;
    # the margins at its nodes are the array "s_safe_lattice"
    s_safe_lattice: dict[str, Any] | None = None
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
        return in_exclusions(states, self.s_safe_exclusions, self.grid)

    def s_safe(self, margin_cells: float | None = None) -> SafeStarts:
        """S_safe with the union BRT eroded by ``margin_cells`` (default ``safe_start_margin_cells``), and
        the lattice part when the report has one."""
        lattice = None if self.s_safe_lattice is None else \
            S0Lattice.from_spec(self.s_safe_lattice, self.values[LATTICE_ARRAY])
        return SafeStarts(self.grid, self.values["l_initial"], self.eroded_brt(margin_cells),
                          self.s_safe_exclusions, lattice)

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
        return self.s_safe(k).contains(states, geometry)

    def eroded_brt(self, margin_cells: float | None = None) -> np.ndarray:
        """The union BRT's values lowered to their minimum over ``margin_cells`` cells (cached)."""
        k = self.safe_start_margin_cells if margin_cells is None else float(margin_cells)
        if k not in self._eroded:
            self._eroded[k] = self.eroded("brt_union", k, self.grid_periodic)
        return self._eroded[k]

    def safe_mask(self) -> np.ndarray:
        """The grid nodes of S_safe: inside S0, outside the eroded union BRT and outside the excluded
        regions (bool, ``grid.shape``)."""
        return self.s_safe().mask()

    # -- persistence -----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> SafetyReport:
        """Read a report and its value functions, validating every field and array (no pickle is ever
        loaded); every error names the file."""
        path = Path(path)
        report, values = cls.read_files(path, _validate_fields)
        npz = path.with_suffix(".npz")
        shape = tuple(report.grid_shape)
        required = ["l_initial", "l_unsafe", "frt_learnt", "brt_union"]
        required += [f"brt_obstacle{k}" for k in report.brt_unsafe_fraction if k != "union"]
        for name in required:
            if name not in values:
                raise ValueError(f"{npz}: the value function {name!r} is missing")
        lattice = _lattice_shape(report.s_safe_lattice, values, npz)
        for name, arr in values.items():
            if arr.shape != (lattice if name == LATTICE_ARRAY else shape):
                raise ValueError(f"{npz}: array {name!r} has shape {arr.shape}, the grid is {list(shape)}")
            if arr.dtype.kind != "f":
                raise ValueError(f"{npz}: array {name!r} has dtype {arr.dtype}, expected floats")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{npz}: array {name!r} contains non-finite values")
        report.values = values
        report_checks.check_safety_report(report, path)  # claims against the arrays
        return report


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
    _validate_real_system(data.get("real_system"), path)
    if data.get("route") not in (None, "frt", "brt"):
        raise ValueError(f"{path}: route {data.get('route')!r} is not one of frt, brt")
    if data.get("counterexample") is not None:
        try:
            cex_search.Counterexample.from_dict(data["counterexample"])
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from err


def _lattice_shape(spec: Any, values: dict[str, np.ndarray], npz: Path) -> tuple[int, ...] | None:
    """The lattice's shape from its stored spec (``verifier.s0_lattice``), which must come with its array,
    and the array with it; None when the report has no lattice."""
    if spec is None:
        if LATTICE_ARRAY in values:
            raise ValueError(f"{npz}: array {LATTICE_ARRAY!r} without the report's s_safe_lattice")
        return None
    ok = isinstance(spec, dict) and all(isinstance(spec.get(k), list) for k in ("lo", "hi", "shape"))
    if not ok or LATTICE_ARRAY not in values:
        raise ValueError(f"{npz}: s_safe_lattice needs lo, hi and shape lists and the array "
                         f"{LATTICE_ARRAY!r}")
    try:
        grid = S0Lattice.from_spec(spec, values[LATTICE_ARRAY]).grid
    except (TypeError, ValueError) as err:
        raise ValueError(f"{npz}: s_safe_lattice is malformed ({err})") from err
    return tuple(grid.shape)


def _validate_real_system(claim: Any, path: Path) -> None:
    """A stored real-system statement must be the one its counts give (``verifier.real_system``)."""
    if claim is None:
        return
    from verifier.real_system import clopper_pearson_upper

    ok = isinstance(claim, dict) and all(isinstance(claim.get(k), int) and not isinstance(claim.get(k), bool)
                                         for k in ("episodes", "collisions"))
    if not ok or not 0 <= claim["collisions"] <= claim["episodes"] or claim["episodes"] < 1:
        raise ValueError(f"{path}: real_system {claim!r} needs integer episodes >= 1 and 0 <= collisions <= "
                         "episodes")
    expected = clopper_pearson_upper(claim["collisions"], claim["episodes"])
    if not isinstance(claim.get("epsilon_95"), (int, float)) or abs(claim["epsilon_95"] - expected) > 1e-9:
        raise ValueError(f"{path}: real_system epsilon_95 {claim.get('epsilon_95')!r} is not the bound its "
                         f"counts give ({expected:.6g} for {claim['collisions']} of {claim['episodes']})")

