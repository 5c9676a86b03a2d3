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
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safe_nav_core.interfaces import DynamicsModel, ErrorBound, StatePolicy
from safe_nav_core.progress import note, phase
from safe_nav_core.system import format_bytes, memory_cap, versions
from safe_nav_envs.geometry import NavGeometry
from safe_nav_envs.starts import sample_starts
from verifier import counterexample as cex_search
from verifier import exclusions as excl
from verifier import real_system, report_checks, s0_lattice, solve_cost
from verifier import trajectory_route as traj_route
from verifier.arguments import check_verify_arguments
from verifier.closed_loop import ClosedLoop, TrueStep, disturbance_from_bound, periodic_difference
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.levelset.solver import GridTooLargeError, NonFiniteValueError, brt, frt
from verifier.problem import (
    AUTO_RESOLUTIONS,
    DEFAULT_RESOLUTION,
    EnvParts,
    batched,
    bound_print_values,
    bound_summary,
    bound_values,
    check_problem,
    env_parts,
    estimate_cost,
    fingerprints_of,
    is_local,
)
from verifier.report import SafeStarts, SafetyReport, eroded_values
from verifier.rollouts import corner_signs
from verifier.s0_lattice import LATTICE_ARRAY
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

SEARCH_STARTS = 256  # S0 samples the counterexample search and the self-checks start from
BRT_STARTS = 64  # plus up to this many S0 grid nodes inside the BRT (the likeliest counterexamples)
ADVERSARY_CELLS = 3  # the value adversary starts from every S0 node within this many cells of the BRT ...
ADVERSARY_NODES = 256  # ... and from at least (at most, subsampled) this many S0 nodes nearest it
DEFAULT_MAX_SECONDS = 900.0
# a report holds one BRT per obstacle beside a few other arrays, at most report_checks.MAX_ARRAYS in all
MAX_OBSTACLES = report_checks.MAX_ARRAYS - 16
SEARCH_BYTES = 32  # per start, step and state dimension: the search's rollouts, disturbances and checks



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
    error_bound: ErrorBound | Sequence[float],
    grid: Grid | int | Sequence[int] | str | None = None,
    horizon: float | None = None,
    *,
    solver: SolverSettings | None = None,
    true_step: TrueStep | None = None,
    with_true_dynamics: bool = True,
    safe_start_margin_cells: float = 1.0,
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
        solver: the :class:`SolverSettings` of every solve (default ``SolverSettings()``: WENO5, CFL 0.75,
            float32 on the CPU).
        true_step: the true one-step map; default the env's ``true_step``.
        rng: the generator of the counterexample search (default seeded 0: the same inputs give the
            same report).
        search_starts: S0 samples for the counterexample search and the self-checks.
        max_seconds: refuse (``GridTooLargeError``, with the estimate) a verification estimated to take
            longer; ``None`` for no time cap.
        max_memory: refuse (``GridTooLargeError``, with the estimate) a verification estimated to need
            more bytes (default ``safe_nav_core.system.memory_cap``: 90 % of the available memory).
    """
    solver = SolverSettings() if solver is None else solver
    check_verify_arguments(model=model, policy=policy, error_bound=error_bound, solver=solver,
                           search_starts=search_starts, max_seconds=max_seconds)
    kw = dict(solver=solver, true_step=true_step, with_true_dynamics=with_true_dynamics,
              safe_start_margin_cells=safe_start_margin_cells, progress=progress, rng=rng,
              search_starts=search_starts, max_seconds=max_seconds, max_memory=max_memory)
    if isinstance(grid, str):
        if grid != "auto":
            raise ValueError(f"grid must be a Grid, a number of nodes, None or 'auto', got {grid!r}")
        return _verify_auto(env_or_geometry, model, policy, error_bound, horizon, **kw)
    return _verify_finite(env_or_geometry, model, policy, error_bound, grid, horizon, **kw)


def _verify_finite(*args: Any, **kw: Any) -> SafetyReport:
    """``_verify_once``; when a float32 solve becomes non-finite (a value overflowed: with a large
    per-node disturbance the edge extrapolation can grow a positive value geometrically, see
    ``verifier.levelset.boundary``), the whole verification is redone in float64, with the same generator
    state, and the report says so in its notes. Any other dtype re-raises the ``NonFiniteValueError``."""
    retry_rng = copy.deepcopy(kw.get("rng"))
    try:
        return _verify_once(*args, **kw)
    except NonFiniteValueError as err:
        if kw["solver"].dtype != "float32":
            raise
        log.warning("verify: the float32 solve became non-finite (%s); redoing it in float64", err)
        report = _verify_once(*args, **(kw | {"solver": kw["solver"].replace(dtype="float64"),
                                              "rng": retry_rng}))
        report.notes.append(f"the float32 solves became non-finite ({err}); the verification was redone in "
                            "float64")
        return report


def check_obstacle_count(geometry: NavGeometry) -> None:
    """Refuse, before any solve, an env with more obstacles than a report can hold BRTs of (one each)."""
    k = len(geometry.obstacles)
    if k > MAX_OBSTACLES:
        raise ValueError(f"the env has {k} obstacles; a verification solves one BRT per obstacle and its "
                         f"report holds at most {MAX_OBSTACLES}: merge obstacles (a box around a cluster is "
                         "a conservative unsafe set) or verify a part of the arena")


def _verify_auto(env_or_geometry, model, policy, error_bound, horizon, **kw) -> SafetyReport:
    """``grid="auto"``: verify on ever finer grids (``AUTO_RESOLUTIONS``) until the verdict is conclusive
    and S_safe agrees with every rollout, or the next grid's cost estimate exceeds the memory cap or the
    time left of ``max_seconds`` (all steps together). Each step records its verdict, the route that came
    closer to proving (the larger ``clearance / band``) and both routes' clearances and bands."""
    geometry = env_parts(env_or_geometry).geometry
    budget = kw.get("max_seconds")
    start = time.perf_counter()
    steps: list[dict[str, Any]] = []
    report = None
    for res in AUTO_RESOLUTIONS.get(geometry.dim, (DEFAULT_RESOLUTION.get(geometry.dim, 41),)):
        t0 = time.perf_counter()
        left = None if budget is None else budget - (t0 - start)
        try:
            with phase(f"verification on grid {res} per axis (grid 'auto')", enabled=bool(kw["progress"])):
                candidate = _verify_finite(env_or_geometry, model, policy, error_bound, res, horizon,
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
    """What the solve phase gives the later phases: grid-sized arrays (``values``: the report's value
    functions), the tubes' analysis and the share of S0 in each obstacle's BRT."""

    grid: Grid
    field: np.ndarray
    l_0: np.ndarray
    l_c: np.ndarray
    check: TubeCheck
    adversary: ValueAdversary
    n_s0: int
    values: dict[str, np.ndarray]
    fractions: dict[str, float]
    disturbance: list[float]  # delta = d / dt (the largest per node for a local bound)
    starts: np.ndarray | None = None  # the search's S0 samples (phase 2), reused by phase 3


@dataclass
class _Judged:
    """What the search-and-judge phase finds: the verdict, its routes and checks, and S_safe."""

    verdict: str
    reasons: list[str]
    route: str | None
    routes: dict[str, Any]
    counterexample: dict[str, Any] | None
    clearance: float
    resolution_band: float
    search: dict[str, Any]
    self_checks: list[dict[str, Any]]
    exclusions: list[dict[str, list[float]]]
    safe_fraction: float
    consistent: bool
    notes: list[str]
    flagged: np.ndarray | None = None  # the search's colliding starts, then the S0 nodes nearest the BRT
    colliding: np.ndarray | None = None  # the search's colliding starts


def _verify_once(
    env_or_geometry: Any,
    model: DynamicsModel,
    policy: StatePolicy,
    error_bound: ErrorBound | Sequence[float],
    grid: Grid | int | Sequence[int] | None,
    horizon: float | None,
    *,
    solver: SolverSettings,
    true_step: TrueStep | None,
    with_true_dynamics: bool,
    safe_start_margin_cells: float,
    progress: bool,
    rng: np.random.Generator | None,
    search_starts: int,
    max_seconds: float | None,
    max_memory: int | None,
) -> SafetyReport:
    """One verification on one grid, in three phases: solve the tubes (:func:`_solve_tubes`), search and
    self-check with rollouts of the same augmented model (:func:`_search_and_judge`), then the same
    analysis over the true dynamics (:func:`_true_dynamics`); the report is built once, from what the
    phases found."""
    env = env_parts(env_or_geometry)
    geometry = env.geometry
    true_step = true_step or env.true_step
    rng = np.random.default_rng(0) if rng is None else rng
    if policy is None or not callable(policy):
        raise TypeError(f"policy must be a callable (M, n) -> (M, m), got {type(policy).__name__}")
    grid, horizon = check_problem(geometry, model, grid, horizon)
    trajectory, sets, d, kind = _bound_setup(geometry, error_bound)
    local = is_local(error_bound)
    hard = bool(np.isfinite(geometry.hard_lo).any() or np.isfinite(geometry.hard_hi).any())
    loop = ClosedLoop(model, policy, bound=error_bound.at if local else (lambda s, a: d), process=env.process,
                      clamp=geometry.clamp_states if hard else None, action_low=env.action_low,
                      action_high=env.action_high, state_lo=geometry.hard_lo, state_hi=geometry.hard_hi,
                      wrap=geometry.wrap_states if geometry.periodic_dims else None)
    steps = int(round(horizon / geometry.dt))

    with_true = with_true_dynamics and true_step is not None
    memory, seconds, tracing, lattice_s = _checked_cost(grid, geometry, loop, horizon, solver, with_true,
                                                        true_step, steps, search_starts, max_memory,
                                                        max_seconds)
    note(f"verify on grid {'x'.join(map(str, grid.shape))}: about {seconds:.3g} s for the solves, up to "
         f"{tracing:.3g} s more if colliding starts must be traced out of S_safe"
         + (f", and up to {lattice_s:.3g} s for S_safe's lattice of S0 if the verdict is not safe"
            if trajectory else ""), enabled=bool(progress))
    timings: dict[str, float] = {}
    solve = dict(solver=solver, progress=progress)
    tubes = _solve_tubes(sets, loop, grid, horizon, d, local, solve, safe_start_margin_cells, timings)
    with phase("counterexample search and self-checks (learnt model)", enabled=bool(progress)):
        judged = _search_and_judge(tubes, loop, sets, steps, rng, None if trajectory else true_step,
                                   search_starts, safe_start_margin_cells, timings)
    lattice = None
    if trajectory:
        judged, lattice = _trajectory_phases(judged, tubes, loop, geometry, error_bound, true_step, steps,
                                             rng, safe_start_margin_cells, timings, progress)
    frt_true = None
    if with_true:
        frt_true = _true_dynamics(tubes, policy, env, geometry, true_step, horizon, steps, rng, solve,
                                  timings)
    timings["total"] = sum(timings.values())
    executed = {"actions": "env.process_actions" if env.process is not None else "unprocessed",
                "state_clamp": [list(map(float, geometry.hard_lo)), list(map(float, geometry.hard_hi))]
                if hard else None, "steps": steps, "estimated_seconds": round(seconds, 3),
                "estimated_trace_seconds": round(tracing, 3),
                **({"estimated_lattice_seconds": round(lattice_s, 3)} if trajectory else {}),
                "estimated_bytes": memory}
    s0_measure = float(geometry.initial_set.volume())
    safe_fraction = judged.safe_fraction if lattice is None else lattice["safe_fraction"]
    summary = bound_summary(error_bound, kind, d, local)
    printed = np.array([error_bound.q, error_bound.q_time]) if trajectory else \
        bound_print_values(error_bound, geometry, env, d, local)
    report = SafetyReport(
        env_id=geometry.name, verdict=judged.verdict, margin=tubes.check.margin,
        hit_obstacles=tubes.check.hit_obstacles, frt_true=frt_true,
        brt_unsafe_fraction={**tubes.fractions, "union": 1.0 - judged.safe_fraction},
        safe_fraction=safe_fraction, s0_measure=s0_measure, safe_measure=safe_fraction * s0_measure,
        consistent=judged.consistent, error_bound=d.tolist(),
        bound_kind=kind, disturbance=tubes.disturbance, grid_lo=[float(x) for x in grid.lo],
        grid_hi=[float(x) for x in grid.hi], grid_shape=list(grid.shape), scheme=solver.scheme,
        horizon=horizon, dt=geometry.dt, safe_start_margin_cells=safe_start_margin_cells,
        grid_periodic=[int(i) for i in grid.periodic_dims], clearance=judged.clearance,
        resolution_band=judged.resolution_band, reasons=judged.reasons, counterexample=judged.counterexample,
        search=judged.search, self_checks=judged.self_checks,
        fingerprints=fingerprints_of(env_or_geometry, model, policy, (printed, kind)),
        bound=summary, executed=executed, timings=timings,
        versions=versions(), notes=judged.notes + _notes(tubes, judged, env, geometry), route=judged.route,
        routes=judged.routes, s_safe_exclusions=judged.exclusions,
        values=tubes.values if lattice is None else {**tubes.values, LATTICE_ARRAY: lattice.pop("values")},
        guarantee=traj_route.statement(error_bound, lattice), s_safe_lattice=lattice,
        real_system=real_system.statement(real_system.from_bound(summary)),
    )
    log.debug("verify %s: %s (route %s) on a %s grid, S_safe %.3f of S0 (%.1f s)", geometry.name,
              report.verdict, report.route, "x".join(map(str, report.grid_shape)), report.safe_fraction,
              timings["total"])
    for stage, seconds_taken in timings.items():
        log.debug("verify %s: %-24s %.3f s", geometry.name, stage, seconds_taken)
    for reason in report.reasons:
        log.debug("verify %s: reason: %s", geometry.name, reason)
    return report


def _checked_cost(grid: Grid, geometry: NavGeometry, loop: ClosedLoop, horizon: float, solver: SolverSettings,
                  with_true: bool, true_step: TrueStep | None, steps: int, search_starts: int,
                  max_memory: int | None, max_seconds: float | None) -> tuple[int, float, float, float]:
    """The cost, before anything grid-sized is allocated: the bytes and seconds of the whole verification
    (``verifier.problem.estimate_cost``), refused with the estimate when over the caps, the most the
    self-checks' tracing of slivers may add (``verifier.solve_cost.trace_seconds``, spent only when a
    colliding start lies in the BRT's S_safe) and the most the trajectory route's S0 lattice may take
    (``verifier.solve_cost.lattice_seconds``, spent only when its verdict is not "safe")."""
    check_obstacle_count(geometry)
    speed = solve_cost.speeds(grid, geometry, loop, true_step if with_true else None)  # probed once
    memory, seconds = estimate_cost(grid, geometry, loop, horizon, solver, with_true, true_step, speed)
    cap = memory_cap(max_memory)
    if memory > cap:
        raise GridTooLargeError(f"verifying on grid {grid.shape} would need about {format_bytes(memory)} "
                                f"but {format_bytes(cap)} is allowed: use a coarser grid")
    search = search_starts * (steps + 1) * geometry.dim * SEARCH_BYTES
    if search > cap - memory:
        raise ValueError(f"verify(): search_starts={search_starts} would need about {format_bytes(search)} "
                         f"for the rollouts of the counterexample search ({steps} steps each) beside the "
                         f"solves' {format_bytes(memory)}, but {format_bytes(cap)} is allowed: use fewer "
                         f"search_starts (the default is {SEARCH_STARTS})")
    if max_seconds is not None and seconds > max_seconds:
        raise GridTooLargeError(f"verifying on grid {grid.shape} would take about {seconds:.3g} s "
                                f"(> max_seconds={max_seconds:g}): "
                                f"{solve_cost.slow_advice(speed, grid.spacing, geometry.dt, horizon)}")
    return (memory, seconds, solve_cost.trace_seconds(speed, geometry.dim, steps),
            solve_cost.lattice_seconds(speed, steps))


def _bound_setup(geometry: NavGeometry, error_bound: Any) -> tuple[bool, NavGeometry, np.ndarray, str]:
    """Whether the bound is a trajectory bound, the geometry whose unsafe set the tubes are solved
    against (C, or C grown by the trajectory bound's q: ``verifier.trajectory_route``), the per-step box d
    (none for a trajectory bound: its nominal loop has no disturbance) and the bound's kind."""
    if getattr(error_bound, "is_trajectory", False):
        return True, traj_route.grown(geometry, error_bound), np.zeros(geometry.dim), str(error_bound.kind)
    d, kind = bound_values(error_bound, geometry.dim)
    return False, geometry, d, kind


def _shown(solve: dict[str, Any], label: str) -> dict[str, Any]:
    """The solver's options for one solve, its progress named by what it computes."""
    return {**solve, "progress": label if solve.get("progress") else False}


def _solve_tubes(geometry: NavGeometry, loop: ClosedLoop, grid: Grid, horizon: float, d: np.ndarray,
                 local: bool, solve: dict[str, Any], margin_cells: float, timings: dict[str, float]
                 ) -> _Tubes:
    """Phase 1: the field once per node, the FRT from S0, the BRT of each obstacle and of C (the union's
    slices kept for the value adversary), and the share of S0 in each obstacle's BRT."""
    t0 = time.perf_counter()
    points = grid.points.reshape(-1, grid.ndim)
    field_learnt = batched(loop.field, points).reshape(grid.points.shape)
    if local:  # delta(s) = d(s, pi(s)) / dt per node, from the same executed actions as the field
        delta = batched(loop.bound_at, points).reshape(grid.points.shape) / geometry.dt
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
    disturbance = (delta.reshape(-1, geometry.dim).max(axis=0) if local else delta).tolist()
    return _Tubes(grid, field_learnt, l_0, l_c, check, adversary, n_s0, values, fractions, disturbance)


def _search_and_judge(tubes: _Tubes, loop: ClosedLoop, geometry: NavGeometry, steps: int,
                      rng: np.random.Generator, true_step: TrueStep | None, search_starts: int,
                      margin_cells: float, timings: dict[str, float]) -> _Judged:
    """Phase 2: the counterexample search (corners, then the value adversary, then the gradient attack),
    the self-checks of both tubes, S_safe's exclusions, both routes and the verdict."""
    grid, values = tubes.grid, tubes.values
    v_union, w_learnt = values["brt_union"], values["frt_learnt"]
    in_s0 = tubes.l_0 <= 0
    s_safe = SafeStarts(grid, tubes.l_0, eroded_values(v_union, margin_cells, grid.periodic_dims))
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
    claimed = (s_safe.contains(found.colliding_starts, geometry) if len(found.colliding_starts)
               else np.zeros(0, bool))
    complete_ok = brt_completeness(found.colliding_starts, claimed)
    complete = complete_ok.to_dict()
    notes: list[str] = []
    if not complete_ok.passed:
        # the band in state-space metres: V's band over its slope near S0 (at least l_C's, 1)
        s_safe = _exclude_slivers(s_safe, tubes, loop, geometry, steps, rng, found.colliding_starts[claimed],
                                  band_b / max(1.0, slope_b), margin_cells, notes)
        complete["excluded"] = True
    timings["self_checks"] = time.perf_counter() - t0

    safe_fraction = _safe_fraction(s_safe, tubes.n_s0)
    band_f, gap_f = resolution_band(grid, tubes.field, w_learnt, tubes.l_c, geometry.dt)
    f_clearance = clearance(w_learnt, tubes.l_c)
    search = {**found.stats, "discretisation_gap": gap_f, "brt_discretisation_gap": gap_b,
              "brt_value_slope": slope_b, "value_adversary_starts": int(len(guided_starts))}
    unsafe = 1.0 - safe_fraction
    f_route = frt_route(tubes.check, f_clearance, band_f, frt_ok, unsafe, found.counterexample is not None)
    b_route = brt_route(unsafe, c_b, band_b, [complete_ok, value_ok], f_route, not tubes.check.safe)
    verdict, reasons, route, judged_notes = judge(f_route, b_route, found.counterexample, complete_ok)
    return _Judged(
        verdict=verdict, reasons=reasons, route=route,
        routes={"frt": f_route.to_dict(), "brt": b_route.to_dict()},
        counterexample=None if found.counterexample is None else found.counterexample.to_dict(),
        clearance=f_clearance, resolution_band=band_f, search=search,
        self_checks=[frt_ok.to_dict(), complete, value_ok.to_dict()], exclusions=s_safe.exclusions,
        safe_fraction=safe_fraction, consistent=tubes.check.safe == (safe_fraction == 1.0),
        notes=notes + judged_notes, flagged=np.concatenate([found.colliding_starts, guided_starts, starts]),
        colliding=found.colliding_starts,
    )


def _trajectory_phases(judged: _Judged, tubes: _Tubes, loop: ClosedLoop, geometry: NavGeometry, bound: Any,
                       true_step: TrueStep | None, steps: int, rng: np.random.Generator, margin_cells: float,
                       timings: dict[str, float], progress: bool) -> tuple[_Judged, dict[str, Any] | None]:
    """The trajectory route's own phases: the real-env replays that judge it (:func:`_judge_trajectory`),
    then, where the grid's S_safe has a boundary in S0 and the verdict is not "safe", S_safe on the finer
    lattice of S0 (:func:`_lattice_s_safe`; None otherwise)."""
    with phase("real-env replays of the flagged starts", enabled=bool(progress)):
        judged = _judge_trajectory(judged, tubes, loop, geometry, bound, true_step, steps, timings)
    if judged.verdict == "safe" or judged.safe_fraction >= 1.0:  # no boundary in S0 to resolve
        return judged, None
    with phase("S_safe on a finer lattice of S0 (the model's nominal paths)", enabled=bool(progress)):
        lattice = _lattice_s_safe(judged, tubes, loop, geometry, bound, steps, rng, margin_cells, timings)
    return judged, lattice


def _judge_trajectory(judged: _Judged, tubes: _Tubes, loop: ClosedLoop, geometry: NavGeometry, bound: Any,
                      true_step: TrueStep | None, steps: int, timings: dict[str, float]) -> _Judged:
    """The trajectory route's verdict (``verifier.trajectory_route``): the starts the nominal search drove
    into C grown by q, then those nearest the BRT, replayed in the real env. A real collision is the
    counterexample ("unsafe"); a nominal path entering the grown set without one is evidence, and the
    verdict is then "inconclusive"."""
    t0 = time.perf_counter()
    found, stats = (None, {"real_replays": 0, "real_colliding": 0}) if true_step is None else \
        traj_route.real_replays(loop, geometry, true_step, judged.flagged, steps)
    judged.search.update(stats)
    timings["real_replays"] = time.perf_counter() - t0
    evidence = judged.counterexample
    if found is not None:
        judged.verdict, judged.route, judged.counterexample = "unsafe", None, found.to_dict()
        for r in judged.routes.values():  # the tubes' "no counterexample" texts predate the replays
            r["why"] = [w.split("; but no counterexample")[0] + "; a real-env counterexample confirms it"
                        if "; but no counterexample" in w else w for w in r["why"]]
        judged.reasons = [f"counterexample: from {np.round(found.start, 3).tolist()} the real closed loop "
                          f"enters obstacle {found.obstacle} at step {found.collision_step} (a real-env "
                          f"episode; {stats['real_colliding']} of {stats['real_replays']} replayed starts "
                          "collide)"]
    elif evidence is not None:
        judged.verdict, judged.counterexample = "inconclusive", None
        for r in judged.routes.values():  # the model's rollout is evidence here, no counterexample
            r["why"] = [w.replace("a counterexample confirms it", "a nominal path of the model enters the "
                                  "grown set (evidence, not a counterexample)") for w in r["why"]]
        where = np.round(evidence["start"], 3).tolist()
        judged.reasons = [
            f"evidence, not a counterexample: from {where} the model's nominal path enters C grown by the "
            f"trajectory bound's q = {bound.q:.4g} m (obstacle {evidence['obstacle']}, step "
            f"{evidence['collision_step']}), but no real-env episode of {stats['real_replays']} replayed "
            "starts collides" + ("" if true_step is not None else " (no true dynamics were given to replay "
                                 "it)")]
        judged.reasons += [w for r in judged.routes.values() for w in r["why"] if w not in judged.reasons]
    if evidence is not None:
        judged.search["evidence"] = evidence
    return judged


def _lattice_s_safe(judged: _Judged, tubes: _Tubes, loop: ClosedLoop, geometry: NavGeometry, bound: Any,
                    steps: int, rng: np.random.Generator, margin_cells: float, timings: dict[str, float]
                    ) -> dict[str, Any] | None:
    """The trajectory route's S_safe on a lattice of S0 finer than the grid (``verifier.s0_lattice``),
    checked against the exact margins of i.i.d. starts and the search's colliding ones: the report's
    ``s_safe_lattice`` (with ``safe_fraction`` on the lattice, and the nodes' margins as ``values``);
    None, with a note, when the lattice holds a colliding start of the search."""
    t0 = time.perf_counter()
    grid = tubes.grid
    # the nodes within two cells and the band of the BRT's boundary are rolled out
    cell = float(np.max(np.asarray(grid.spacing)[list(geometry.position_dims)]))
    width = 2.0 * cell + judged.resolution_band
    part, info = s0_lattice.build(loop.model, loop.policy, loop.process, geometry, grid, tubes.l_0,
                                  tubes.values["brt_union"], width, bound.q, steps)
    colliding = np.empty((0, geometry.dim)) if judged.colliding is None else judged.colliding
    held = int(part.contains(colliding).sum()) if len(colliding) else 0
    if held:
        timings["s_safe_lattice"] = time.perf_counter() - t0
        judged.notes.append(f"the finer lattice of S0 holds {held} of the search's colliding starts (a "
                            "sliver thinner than its cells): S_safe is the grid's alone")
        return None
    s_safe = SafeStarts(grid, tubes.l_0, eroded_values(tubes.values["brt_union"], margin_cells,
                                                       grid.periodic_dims), judged.exclusions, part)
    info |= s0_lattice.check(lambda x: s_safe.contains(x, geometry), loop.model, loop.policy, loop.process,
                             geometry, bound.q, steps, rng)
    info["colliding_checked"] = int(len(colliding))
    info["safe_fraction"] = s_safe.fraction()
    info["grid_safe_fraction"] = judged.safe_fraction
    timings["s_safe_lattice"] = time.perf_counter() - t0
    judged.notes.append(
        f"S_safe near its boundary from the model's nominal paths on a lattice {info['refinement']}x finer "
        f"than the grid ({'x'.join(map(str, info['shape']))} nodes over S0): "
        f"{100 * info['safe_fraction']:.1f} % of S0 (the grid's BRT alone: {100 * judged.safe_fraction:.1f} "
        f"%); of {info['checked']} i.i.d. "
        f"starts, {info['held']} in S_safe, {info['disagree']} of them with a path that does not keep q "
        f"from C (P <= {info['epsilon_95']:.3g} at 95 %)")
    return info | {"values": part.values}


def _safe_fraction(s_safe: SafeStarts, n_s0: int) -> float:
    return float(s_safe.mask().sum() / n_s0)


def _exclude_slivers(s_safe: SafeStarts, tubes: _Tubes, loop: ClosedLoop, geometry: NavGeometry, steps: int,
                     rng: np.random.Generator, seeds: np.ndarray, band: float, margin_cells: float,
                     notes: list[str]) -> SafeStarts:
    """S_safe less the traced slivers of colliding starts it held (``verifier.exclusions``), widened by
    ``band`` (state-space metres); the note on it goes into ``notes``."""
    grid = tubes.grid
    sequences = [seq for _, seq in corner_signs(geometry.dim, steps, rng)] + [tubes.adversary]
    sliver = excl.trace(loop, geometry, seeds, np.asarray(grid.spacing), sequences, steps)
    inside = s_safe.contains(sliver, geometry)
    boxes = excl.boxes(sliver[inside], np.asarray(grid.spacing), margin_cells, band,
                       tuple(grid.periodic_dims))
    s_safe = SafeStarts(s_safe.grid, s_safe.l_initial, s_safe.eroded_brt, boxes)
    notes.append(
        f"{len(seeds)} colliding start(s) lay in the BRT's S_safe (first {np.round(seeds[0], 4).tolist()}): "
        f"the BRT is under-resolved there; S_safe leaves out {len(boxes)} box(es) around the {len(sliver)} "
        f"colliding start(s) traced on that sliver, widened by the band {band:.4g} m (S_safe is now "
        f"{100 * _safe_fraction(s_safe, tubes.n_s0):.1f} % of S0); refine the grid to resolve it")
    return s_safe


def _true_dynamics(tubes: _Tubes, policy: StatePolicy, env: EnvParts, geometry: NavGeometry,
                   true_step: TrueStep, horizon: float, steps: int, rng: np.random.Generator,
                   solve: dict[str, Any], timings: dict[str, float]) -> dict[str, Any]:
    """Phase 3: the FRT analysis over the true dynamics (no disturbance, no BRT: the FRT route only);
    its values go into ``tubes.values["frt_true"]``."""
    grid = tubes.grid
    points = grid.points.reshape(-1, grid.ndim)
    l_c = geometry.sdf_unsafe(grid.points)  # the real C (a trajectory bound grows the learnt tubes' C)
    true_loop = ClosedLoop(_TrueModel(true_step, geometry), policy, bound=lambda s, a: np.zeros_like(s),
                           process=env.process, wrap=geometry.wrap_states if geometry.periodic_dims else None)
    t0 = time.perf_counter()
    field_true = batched(true_loop.field, points).reshape(grid.points.shape)
    timings["field_true"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    w_true = frt(grid, field_true, tubes.l_0, horizon, disturbance=np.zeros(geometry.dim),
                 **_shown(solve, "FRT true dynamics")).values
    timings["frt_true"] = time.perf_counter() - t0
    tubes.values["frt_true"] = w_true
    t0 = time.perf_counter()
    true_check = tube_check(w_true, geometry, grid.points)
    true_found = cex_search.search(true_loop, geometry, tubes.starts, steps, rng, attack=False,
                                   nominal_only=True)
    true_frt_ok = frt_containment(grid, eroded_values(w_true, 1, grid.periodic_dims), true_found.rollouts,
                                  true_found.kinds, geometry.dt)
    true_band, _ = resolution_band(grid, field_true, w_true, l_c, geometry.dt)
    true_clearance = clearance(w_true, l_c)
    route = frt_route(true_check, true_clearance, true_band, true_frt_ok, None,
                      true_found.counterexample is not None)
    verdict, reasons, _, _ = judge(route, None, true_found.counterexample)
    timings["true_checks"] = time.perf_counter() - t0
    return {"verdict": verdict, "margin": true_check.margin, "clearance": true_clearance,
            "hit_obstacles": true_check.hit_obstacles, "resolution_band": true_band,
            "reasons": reasons, "self_check": true_frt_ok.to_dict(),
            "colliding_starts": int(true_found.stats["colliding_rollouts"])}


def _notes(tubes: _Tubes, judged: _Judged, env: EnvParts, geometry: NavGeometry) -> list[str]:
    """The notes on how the tubes relate and what was executed."""
    values, notes = tubes.values, []
    if not judged.consistent:
        unresolved = judged.route is not None
        notes.append(
            f"FRT and BRT disagree: the FRT {'misses' if tubes.check.margin > 0 else 'meets'} C "
            f"(margin {tubes.check.margin:.4g}) but S_unsafe covers {100 * (1 - judged.safe_fraction):.1f} % "
            "of S0" + (f"; the {judged.route.upper()} route resolves it" if unresolved else
                       ": the verdict is not 'safe'"))
    k = len(geometry.obstacles)
    per_obstacle_union = np.min([values[f"brt_obstacle{i + 1}"] for i in range(k)], axis=0)
    mismatch = int(((per_obstacle_union <= 0) != (values["brt_union"] <= 0)).sum())
    if mismatch:
        notes.append(f"the union BRT and the union of per-obstacle BRTs differ on {mismatch} grid nodes")
    if env.process is None:
        notes.append("verified without the env's action processing (a bare NavGeometry was given)")
    return notes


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
    starts = [sample_starts(geometry, max(2, count), rng, lattice=True)]
    inside = np.flatnonzero((in_s0 & (v_union <= 0)).reshape(-1))
    if inside.size:
        order = inside[np.argsort(v_union.reshape(-1)[inside])[:BRT_STARTS]]
        nodes = grid.points.reshape(-1, grid.ndim)[order]
        starts.append(nodes[geometry.sdf_initial(nodes) <= 0])
    return np.concatenate(starts, axis=0)
