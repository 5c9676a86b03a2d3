"""``verify_system(problem, options) -> SystemReport``: a user's closed loop against a spec.

The route is backward (design.md sec. 9): the sampled-data value iteration
(:mod:`verifier.system.sampled_data`) gives V_0 and its band B_0 on the grid, a lower bound of the worst
robustness from every node (the spec holds from x iff V*_0(x) > 0):

    V*_0(x) >= I[V_0](x) - B~_0(x) - eps_0(x)    (B~ the cell's largest band, eps the interpolation error)

Over X0 the interpolant I[V_0] is multilinear in each cell, so its minimum over X0 is its minimum over the
samples {X0's bounds and the grid lines between them}^n (a point dimension of X0 is its one value: a
measure-zero initial set is handled as sample points, not widened). Verdicts:

- "unsafe": a counterexample, found by :func:`verifier.system.falsify.falsify` and replayed by
  ``solve_ivp`` (:mod:`verifier.system.replay`), violates the spec;
- "safe": the margin min_X0 (I[V_0] - B~_0 - eps_0) > 0, no trajectory from X0 may leave the domain, and
  the self-check holds (every simulated start's robustness is >= the grid's lower bound there);
- "inconclusive" otherwise, with the numbers in ``reasons``.

``safe_fraction`` is the fraction of X0 (by volume over its interval dimensions, on a uniform sample)
where that lower bound is > 0: the backward route's S_safe.

Before any work the grid's memory and time are estimated (:func:`verifier.system.sampled_data.
estimate_cost`); a grid that does not fit is refused with the numbers and the largest grid that fits.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from safe_nav_core.system import format_bytes, memory_cap
from verifier.levelset.grid import Grid
from verifier.system.controllers import Controller
from verifier.system.falsify import falsify
from verifier.system.plant import Plant
from verifier.system.sampled_data import (
    BIG,
    SampledDataResult,
    cell_weights,
    estimate_cost,
    solve_sampled_data,
    substeps_for,
)
from verifier.system.sets import Box, with_estimated_lipschitz
from verifier.system.specs import Spec

__all__ = ["VerificationProblem", "SystemOptions", "SystemReport", "SystemTooLarge", "verify_system",
           "RESULTS", "DEFAULT_NODES"]

RESULTS = {"safe": "verified", "unsafe": "falsified", "inconclusive": "unknown"}
DEFAULT_NODES = {1: 801, 2: 201, 3: 71, 4: 31}  # nodes per axis of the "auto" grid, by dimension
MAX_SAMPLES = 2_000_000  # X0 samples for the exact minimum
FRACTION_SAMPLES = 100_000  # uniform X0 samples for safe_fraction


class SystemTooLarge(ValueError, MemoryError):
    """The grid would not fit the memory or time budget (checked before any work)."""


@dataclass(frozen=True)
class VerificationProblem:
    """A closed loop and its spec: ``u_k = controller(x(t_k))`` held for ``period``, ``steps`` periods
    (T = steps * period), from every x0 in ``initial``."""

    plant: Plant
    controller: Controller
    initial: Box
    spec: Spec
    period: float
    steps: int
    name: str = "problem"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.period) and self.period > 0):
            raise ValueError(f"period must be > 0, got {self.period}")
        if int(self.steps) != self.steps or self.steps < 1:
            raise ValueError(f"steps must be an integer >= 1, got {self.steps}")
        n = self.plant.n
        if self.initial.ndim != n or not np.all(np.isfinite(self.initial.lo) & np.isfinite(self.initial.hi)):
            raise ValueError(f"the initial set must be a finite box over the {n} states")
        dom = self.plant.domain
        out = (self.initial.lo < dom.lo) | (self.initial.hi > dom.hi)
        if np.any(out):
            k = int(np.argmax(out))
            raise ValueError(f"the initial box leaves the domain on {self.plant.states[k]}: "
                             f"[{self.initial.lo[k]:g}, {self.initial.hi[k]:g}] is not inside "
                             f"[{dom.lo[k]:g}, {dom.hi[k]:g}]")

    @property
    def horizon(self) -> float:
        return self.period * self.steps


@dataclass(frozen=True)
class SystemOptions:
    """How ``verify_system`` works (none of it changes what is claimed, only how precisely or fast).

    grid: nodes per axis, an int, a tuple (one per state) or "auto" (:data:`DEFAULT_NODES`, coarsened
    until it fits); max_memory: bytes (None: 90 % of the available memory); max_seconds: the time
    budget of the estimate; substeps: RK4 sub-steps per period (None: :func:`substeps_for`); seed: the
    falsifier's numpy Generator seed; n_random: its random starts; falsify: run the counterexample search.
    """

    grid: int | tuple[int, ...] | str = "auto"
    max_memory: float | None = None
    max_seconds: float = 600.0
    substeps: int | None = None
    seed: int = 0
    n_random: int = 256
    falsify: bool = True

    def __post_init__(self) -> None:
        g = self.grid
        if isinstance(g, str):
            if g != "auto":
                raise ValueError(f"grid must be an int, a tuple of ints or 'auto', got {g!r}")
        else:
            shape = (g,) if isinstance(g, (int, np.integer)) else tuple(g)
            if not all(isinstance(s, (int, np.integer)) and s >= 3 for s in shape):
                raise ValueError(f"grid needs at least 3 nodes per axis, got {g!r}")
            object.__setattr__(self, "grid", shape[0] if len(shape) == 1 else tuple(int(s) for s in shape))
        if self.max_seconds <= 0:
            raise ValueError(f"max_seconds must be > 0, got {self.max_seconds}")
        if self.substeps is not None and (int(self.substeps) != self.substeps or self.substeps < 2):
            raise ValueError(f"substeps must be an integer >= 2, got {self.substeps}")

    def replace(self, **changes: Any) -> SystemOptions:
        return dataclasses.replace(self, **changes)


@dataclass
class SystemReport:
    """What ``verify_system`` found. ``counterexample``: {x0, t, x, t_enter, rho, what} or None;
    ``clearance``: min over X0 of the grid value; ``band``: the largest B~ + eps over X0; ``margin``:
    min over X0 of value - band (> 0 proves safe). The arrays (``result``) feed the figure."""

    name: str
    verdict: str
    route: str
    reasons: list[str]
    counterexample: dict[str, Any] | None
    safe_fraction: float
    clearance: float
    band: float
    margin: float
    grid: tuple[int, ...]
    substeps: int
    disturbance_box: list[float]
    estimate: dict[str, float]
    time_s: float
    timings: dict[str, float] = field(default_factory=dict)
    spec: str = ""
    result: SampledDataResult | None = field(default=None, repr=False)
    trajectory: dict[str, Any] | None = field(default=None, repr=False)

    @property
    def result_line(self) -> str:
        """The field's line ``name,result,time`` (verified / falsified / unknown)."""
        return f"{self.name},{RESULTS[self.verdict]},{self.time_s:.2f}"

    def to_dict(self) -> dict[str, Any]:
        keys = ("name", "verdict", "route", "reasons", "counterexample", "safe_fraction", "clearance", "band",
                "margin", "grid", "substeps", "disturbance_box", "estimate", "time_s", "timings", "spec")
        out = {k: getattr(self, k) for k in keys}
        out["result"] = RESULTS[self.verdict]
        out["grid"] = list(self.grid)
        return _plain(out)


def _plain(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _shape(problem: VerificationProblem, nodes: int | tuple[int, ...]) -> tuple[int, ...]:
    n = problem.plant.n
    shape = (nodes,) * n if isinstance(nodes, (int, np.integer)) else tuple(nodes)
    if len(shape) != n:
        raise ValueError(f"grid {nodes!r} has {len(shape)} axes; the plant has {n} states")
    return tuple(int(s) for s in shape)


def _make_grid(problem: VerificationProblem, shape: tuple[int, ...]) -> Grid:
    dom = problem.plant.domain
    return Grid.from_bounds(dom.lo, dom.hi, shape, periodic_dims=problem.plant.periodic)


def _substeps(problem: VerificationProblem, grid: Grid, options: SystemOptions) -> int:
    """The sub-steps, from the speed at a sample of nodes (cheap: a few thousand controller calls)."""
    if options.substeps is not None:
        return int(options.substeps)
    per_axis = max(3, int(4000 ** (1.0 / grid.ndim)))  # a coarse grid of the same box, never the full one
    coarse = _make_grid(problem, tuple(min(s, per_axis) for s in grid.shape))
    sample = coarse.points.reshape(-1, grid.ndim)
    u = problem.controller(sample)
    speed = float(np.max(np.linalg.norm(problem.plant.rhs(sample, u), axis=1), initial=0.0))
    jac = problem.plant.jacobian_bound(sample, u) if problem.plant.f_torch is not None else np.zeros((1, 1))
    return substeps_for(problem.plant, grid, speed, float(np.linalg.norm(jac, 2)), problem.period)


def plan_grid(problem: VerificationProblem, options: SystemOptions) -> tuple[Grid, int, dict[str, float]]:
    """The grid, its sub-steps and the estimate; refuses (:class:`SystemTooLarge`) a grid that does not
    fit, naming one that does."""
    cap = memory_cap(options.max_memory)
    keep = problem.plant.disturbed
    cands = 3 ** int(np.sum(problem.plant.disturbance_radius > 0))  # the box's points, for r below a cell
    auto = options.grid == "auto"
    nodes = DEFAULT_NODES.get(problem.plant.n, 21) if auto else options.grid
    shape = _shape(problem, nodes)
    while True:
        grid = _make_grid(problem, shape)
        sub = _substeps(problem, grid, options)
        need, seconds = estimate_cost(shape, problem.steps, sub, keep, cands)
        if need <= cap and seconds <= options.max_seconds:
            return grid, sub, {"bytes": float(need), "seconds": float(seconds)}
        smaller = tuple(max(3, int(s * 0.85)) for s in shape)
        if auto and smaller != shape:
            shape = smaller
            continue
        fit = _largest_fitting(problem, shape, sub, keep, cap, options.max_seconds, cands)
        raise SystemTooLarge(
            f"grid {'x'.join(map(str, shape))} ({int(np.prod(shape)):,} nodes, {sub} sub-steps, "
            f"{problem.steps} steps) would need about {format_bytes(need)} and {seconds:.0f} s; the "
            f"budget is {format_bytes(cap)} and {options.max_seconds:.0f} s. "
            + (f"A grid of {fit} nodes per axis fits (--grid {fit})." if fit else "No grid of 3 or more "
               "nodes per axis fits.")
        )


def _largest_fitting(problem, shape, sub, keep, cap, max_seconds, cands) -> int | None:
    for k in range(max(shape), 2, -1):
        need, seconds = estimate_cost((k,) * len(shape), problem.steps, sub, keep, cands)
        if need <= cap and seconds <= max_seconds:
            return k
    return None


def _x0_samples(initial: Box, grid: Grid) -> np.ndarray:
    """X0's bounds and the grid lines between them, per axis, as a tensor product (M, n)."""
    coords = []
    for k, axis in enumerate(grid.axes):
        lo, hi = initial.lo[k], initial.hi[k]
        inner = axis[(axis > lo) & (axis < hi)]
        coords.append(np.unique(np.concatenate([[lo, hi], inner])))
    size = int(np.prod([len(c) for c in coords]))
    if size > MAX_SAMPLES:  # keep every axis's bounds, thin the inner lines evenly
        factor = (size / MAX_SAMPLES) ** (1.0 / len(coords))
        coords = [np.unique(np.concatenate([c[:: max(1, int(np.ceil(factor)))], c[-1:]])) for c in coords]
    mesh = np.meshgrid(*coords, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1)


def _uniform_samples(initial: Box) -> np.ndarray:
    """Midpoints of equal cells of X0 over its interval dimensions (a point dimension keeps its value)."""
    wide = initial.hi > initial.lo
    per = max(1, int(FRACTION_SAMPLES ** (1.0 / max(1, int(wide.sum())))))
    coords = [initial.lo[k] + (np.arange(per) + 0.5) / per * (initial.hi[k] - initial.lo[k]) if wide[k]
              else np.array([initial.lo[k]]) for k in range(initial.ndim)]
    mesh = np.meshgrid(*coords, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], axis=1)


def lower_bound(res: SampledDataResult, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(value, band, exits) at ``states``: I[V_0], the cell's largest B_0 plus the interpolation error
    eps_0 (see the module docstring), and whether any corner's trajectory may leave the domain."""
    from verifier.system.sampled_data import second_difference_error

    grid = res.grid
    idx, w, frac = cell_weights(grid, states)
    v = res.values.reshape(-1)
    value = np.sum(w * v[idx], axis=1)
    value = np.where(value >= BIG / 10, np.inf, value)
    d2 = second_difference_error(grid, res.values)
    eps = sum(2 * frac[:, d] * (1 - frac[:, d]) * np.max(d2[d].reshape(-1)[idx], axis=1)
              for d in range(grid.ndim))
    band = np.max(res.band.reshape(-1)[idx], axis=1) + eps
    exits = np.any(res.exits.reshape(-1)[idx], axis=1)
    return value, band, exits


def verify_system(problem: VerificationProblem, options: SystemOptions | None = None) -> SystemReport:
    """Verify ``problem`` (see the module docstring)."""
    options = SystemOptions() if options is None else options
    t0 = time.perf_counter()
    grid, sub, estimate = plan_grid(problem, options)
    comps = [dataclasses.replace(c, violation=with_estimated_lipschitz(c.violation, grid.points, grid.spacing,
                                                                         grid.shape))
             for c in problem.spec.components(problem.horizon)]
    res = solve_sampled_data(problem.plant, problem.controller, comps, grid, problem.period, problem.steps,
                             substeps=sub, keep_steps=problem.plant.disturbed)
    t_solve = time.perf_counter() - t0
    samples = _x0_samples(problem.initial, grid)
    value, band, exits = lower_bound(res, samples)
    margin_all = value - band
    j = int(np.argmin(margin_all))
    margin, clearance = float(margin_all[j]), float(np.min(value))
    uniform = _uniform_samples(problem.initial)
    uv, ub, ue = lower_bound(res, uniform)
    safe_fraction = float(np.mean((uv - ub > 0) & ~ue))
    reasons: list[str] = []
    cex, trajectory = None, None
    t1 = time.perf_counter()
    self_check_ok = True
    if options.falsify:
        order = np.argsort(margin_all)[:32]
        fal = falsify(problem.plant, problem.controller, comps, problem.initial, problem.period,
                      problem.steps, sub,
                      np.random.default_rng(options.seed), seeds=samples[order], n_random=options.n_random,
                      values_by_step=res.values_by_step or None, grid=grid)
        if fal.counterexample is not None:
            rep = fal.counterexample
            cex = {"x0": rep.x0, "t": rep.t, "x": rep.x, "t_enter": rep.t_enter, "rho": rep.rho,
                   "what": rep.what, "disturbed": problem.plant.disturbed}
            trajectory = {"times": rep.times, "states": rep.states}
        else:
            sv, sb, _ = lower_bound(res, fal.starts)
            low = fal.rho < sv - sb - 1e-9
            if np.any(low):
                self_check_ok = False
                k = int(np.argmax(sv - sb - fal.rho))
                reasons.append(f"self-check failed: a simulated start x0="
                               f"{np.round(fal.starts[k], 6).tolist()} has robustness {fal.rho[k]:.4g}, "
                               f"below the grid's lower bound {sv[k] - sb[k]:.4g}: the grid does not "
                               "resolve the value there")
            if fal.replays:
                reasons.append(f"{fal.replays} simulated violation(s) (best rho {fal.best_rho:.3g}) did not "
                               "violate in the solve_ivp replay")
    t_fal = time.perf_counter() - t1
    if cex is not None:
        verdict = "unsafe"
        reasons.insert(0, f"the replayed trajectory from x0={np.round(cex['x0'], 6).tolist()} {cex['what']} "
                          f"(robustness {cex['rho']:.4g} at t={cex['t']:.4g})")
    elif margin > 0 and not np.any(exits) and self_check_ok:
        verdict = "safe"
        reasons.insert(0, f"the grid's lower bound of the robustness over X0 is {margin:.4g} > 0 "
                          f"(value {clearance:.4g}, band up to {float(np.max(band)):.4g})")
    else:
        verdict = "inconclusive"
        if margin <= 0:
            reasons.insert(0, f"the grid's lower bound of the robustness is {margin:.4g} <= 0 at "
                              f"x0={np.round(samples[j], 6).tolist()} (value {value[j]:.4g}, band "
                              f"{band[j]:.4g}); no counterexample was found there")
        if np.any(exits):
            reasons.append(f"trajectories from {int(np.sum(exits))} of {len(samples)} X0 samples may leave "
                           "the domain within T: enlarge the domain")
    backward, forward = problem.spec.routes
    return SystemReport(
        name=problem.name, verdict=verdict, route=f"backward: {backward}", reasons=reasons,
        counterexample=cex,
        safe_fraction=safe_fraction, clearance=clearance, band=float(np.max(band)), margin=margin,
        grid=grid.shape, substeps=res.substeps, disturbance_box=res.disturbance_box.tolist(),
        estimate=estimate, time_s=time.perf_counter() - t0,
        timings={"solve_s": t_solve, "falsify_s": t_fal, "grid_solve_s": res.time_s},
        spec=problem.spec.type, result=res, trajectory=trajectory)
