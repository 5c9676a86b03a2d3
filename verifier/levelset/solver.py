"""Backward and forward reachable tubes of a closed loop ds/dt = F(s) + e, e in E, on a grid.

Equations (design.md sec. 4; the details of the numerical Hamiltonian are in ``verifier.hamiltonian``):

    BRT of the target {l <= 0} over the horizon T, the disturbance helping to reach it:
        dV/dt + min{0, H(s, grad V)} = 0,   V(s, 0) = l(s),   t from 0 to -T,
        H(s, p) = p . F(s) - sum_i delta_i |p_i|   (DisturbanceBox)
             or   p . F(s) - delta |p|               (DisturbanceBall);
        BRT(T) = {s : V(s, -T) <= 0}.
    In the backward time tau = -t the solver integrates dV/dtau = min{0, H} from tau = 0 to T with
        - upwind derivatives (p-, p+) of the chosen scheme, extrapolate-away-from-zero ghost cells;
        - the local Lax-Friedrichs rate min{0, H(s, p_bar) + sum_i alpha_i (p+_i - p-_i)/2},
          alpha_i = |F_i(s)| + delta_i fixed per grid point (F does not depend on time);
        - the tube by min{0, .} inside every RK stage (as ToolboxLS termRestrictUpdate and
          hj_reachability's backwards_reachable_tube), so V never increases;
        - a fixed step dt = cfl / max_s sum_i alpha_i(s) / dx_i, the last step shortened to land on T.

    FRT of the initial set {l0 <= 0}: the states reachable from it within T under some disturbance are
    the BRT of the time-reversed system ds/dt = -F(s) - e (the same disturbance set), so
        frt(grid, F, l0, T) = brt(grid, -F, l0, T).

    Per-node box disturbance (design.md sec. 7): ``disturbance`` an array (*grid.shape, n) of half-widths
    delta_i(s) >= 0: H = p . F(s) - sum_i delta_i(s) |p_i|, alpha_i(s) = |F_i(s)| + delta_i(s), and the
    CFL step from max_s sum_i alpha_i(s) / dx_i.

    Control among K candidate fields (design.md sec. 7): ``field`` a stack (K, *grid.shape, n) and
        control="max" (avoid the target; the disturbance helps reach it, as in the BRT above):
            H = max_k p . F_k(s) - sum_i delta_i |p_i|      (ball: - delta |p|)
        control="min" (reach the target; the disturbance opposes reaching it, the paper's goal sign):
            H = min_k p . F_k(s) + sum_i delta_i |p_i|      (ball: + delta |p|)
    with alpha_i(s) = max_k |F_k,i(s)| + delta_i(s). The FRT of a stack reverses every field. The result's
    ``control_index`` is the best candidate per node at the final time, argmax_k (argmin_k) of
    grad V . F_k(s) with grad V the central differences of the final values (``verifier.grid``).

    Periodic axes (``Grid.from_bounds(..., periodic_dims=...)``): the stencils take their ghost cells from
    the other end of the axis.

Arrays in, arrays out: ``field`` is an array (*grid.shape, n) (or a stack (K, *grid.shape, n)) or a callable
(M, n) -> (M, n) (or (K, M, n)) evaluated once on the grid points, ``target`` an array grid.shape or a
callable (M, n) -> (M,).
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np

from safe_nav_core.system import MEMORY_FRACTION, available_memory, format_bytes, memory_cap
from verifier.levelset.disturbance import DisturbanceBall, DisturbanceBox, NodeBox, as_disturbance
from verifier.levelset.grid import Grid, central_gradient
from verifier.levelset.hamiltonian import best_control
from verifier.levelset.schemes import get_scheme
from verifier.levelset.settings import SolverSettings
from verifier.levelset.time_integration import RK_STAGES, step_schedule

__all__ = ["ReachResult", "brt", "frt", "NonFiniteValueError", "GridTooLargeError", "estimate_memory"]

CONTROLS = (None, "max", "min")


class NonFiniteValueError(ValueError, FloatingPointError):
    """A NaN or Inf appeared in the values during the solve (the message gives the time and grid index)."""


class GridTooLargeError(ValueError, MemoryError):
    """The solve's arrays would not fit in the available memory (checked before allocating)."""


@dataclass
class ReachResult:
    """Result of :func:`brt` / :func:`frt`.

    values: V(s, -horizon), array ``grid.shape``; the tube is ``{values <= 0}`` (``res.tube``).
    steps: number of time steps taken.  times: the backward times tau = 0, tau_1, ..., horizon reached
    (V(s, -tau) after each step; tau_k - tau_{k-1} = dt except before a save time and at the end).
    saved: ``{tau: values}`` for every requested save time (and ``{}`` if none was asked).
    dt: the nominal CFL step.  kind: "brt" or "frt".
    control: None, "max" or "min";  control_index: with a control, the best candidate field per node at
    the final time (int array ``grid.shape``; see the module docstring), else None.
    """

    values: np.ndarray
    steps: int
    times: np.ndarray
    saved: dict = dc_field(default_factory=dict)
    dt: float = 0.0
    horizon: float = 0.0
    scheme: str = "weno5"
    kind: str = "brt"
    grid: Grid | None = None
    disturbance: DisturbanceBox | DisturbanceBall | NodeBox | None = None
    backend: str = "numba"
    wall_time: float = 0.0
    control: str | None = None
    control_index: np.ndarray | None = None

    @property
    def tube(self) -> np.ndarray:
        """Boolean mask of the grid nodes inside the tube, ``values <= 0``."""
        return self.values <= 0


# ---------------------------------------------------------------------------------------------- inputs
def _first_bad(arr: np.ndarray, grid: Grid, what: str) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        count = int(bad.sum())
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        node = first[: grid.ndim]
        state = [grid.lo[k] + node[k] * grid.spacing[k] for k in range(grid.ndim)]
        raise ValueError(
            f"{what} contains {count} non-finite value(s) (NaN/Inf); the first at index {first} "
            f"(grid node {node}, state {np.round(state, 6).tolist()})"
        )


def _field_array(grid: Grid, field) -> np.ndarray:
    """F on the grid as float64 (*grid.shape, n), or a stack of candidates (K, *grid.shape, n)."""
    n, shape = grid.ndim, grid.shape
    if callable(field):
        pts = grid.points.reshape(-1, n)
        out = np.asarray(field(pts), dtype=np.float64)
        if out.shape == (len(pts), n):
            out = out.reshape(*shape, n)
        elif out.ndim == 3 and out.shape[1:] == (len(pts), n) and out.shape[0] >= 1:
            out = out.reshape(out.shape[0], *shape, n)
        else:
            raise ValueError(
                f"field callable returned shape {out.shape} for {len(pts)} states; expected "
                f"({len(pts)}, {n}) (or (K, {len(pts)}, {n}) for a stack of K candidate fields)"
            )
    else:
        out = np.asarray(field, dtype=np.float64)
        if out.shape != (*shape, n) and not (out.ndim == n + 2 and out.shape[1:] == (*shape, n)):
            hint = ""
            if out.shape == (n, *shape):
                hint = " (components first: use np.moveaxis(field, 0, -1))"
            raise ValueError(
                f"field has shape {out.shape}, expected (*grid.shape, n) = {(*shape, n)} or a stack "
                f"(K, *grid.shape, n){hint}"
            )
    if out.ndim == n + 2:
        for k in range(out.shape[0]):
            _first_bad(out[k], grid, f"field (candidate {k})")
    else:
        _first_bad(out, grid, "field")
    return out


def _level_set_array(grid: Grid, target, name: str) -> np.ndarray:
    if callable(target):
        pts = grid.points.reshape(-1, grid.ndim)
        out = np.asarray(target(pts), dtype=np.float64)
        if out.shape != (len(pts),):
            raise ValueError(f"{name} callable returned shape {out.shape}; expected ({len(pts)},)")
        out = out.reshape(grid.shape)
    else:
        out = np.asarray(target, dtype=np.float64)
        if out.shape != grid.shape:
            raise ValueError(f"{name} has shape {out.shape}, expected the grid shape {grid.shape}")
    _first_bad(out, grid, name)
    return out


def estimate_memory(shape, ndim: int, dtype="float32", n_saved: int = 0, callables: bool = True,
                    n_fields: int = 1, per_node: bool = False, control: bool = False) -> int:
    """Bytes the solve allocates for a grid of ``shape``: inputs in float64, working copies in ``dtype``.

    ``n_fields`` candidate fields (a control stack), ``per_node``: a per-node disturbance array,
    ``control``: the control path's LF-rate and half-width arrays and the control index.
    """
    size = int(np.prod(shape, dtype=object))
    item = np.dtype(dtype).itemsize
    k = max(1, int(n_fields))
    node = (
        (ndim * 8 if callables else 0)  # grid.points
        + k * ndim * 8  # field(s) in float64 (input / negated copy)
        + k * ndim * item  # field(s) in the solve dtype
        + 8  # level set in float64
        + 3 * item  # V and two RK stage buffers
        + item  # the returned values
        + n_saved * item
    )
    if per_node:
        node += ndim * 8 + ndim * item  # the half-widths in float64 and in the solve dtype
    if control or per_node:
        node += ndim * 8  # alpha_i(s) in float64 (the CFL step)
    if control:
        node += 2 * ndim * item  # alpha and the signed half-widths in the solve dtype
        node += ndim * 8 + k * 8 + 8  # the final gradient, the K products, the index
    return size * node


# ---------------------------------------------------------------------------------------------- solver
def brt(
    grid: Grid,
    field,
    target,
    horizon: float,
    disturbance=0.0,
    *,
    solver: SolverSettings | None = None,
    save_times=None,
    progress: bool | str = False,
    control: str | None = None,
) -> ReachResult:
    """Backward reachable tube of the target {target <= 0} over ``horizon`` (see the module docstring).

    Args:
        grid: the :class:`Grid`.
        field: F on the grid, array (*grid.shape, n), or a callable (M, n) -> (M, n) called once; with a
            ``control``, a stack of K candidate fields (K, *grid.shape, n) (or a callable -> (K, M, n)).
        target: level-set function of the target set (negative inside), array grid.shape or callable.
        horizon: T > 0.
        disturbance: per-axis box half-widths (a sequence, a scalar, or ``DisturbanceBox``),
            ``DisturbanceBall(delta)``, or per-node box half-widths, an array (*grid.shape, n) (or
            ``NodeBox``), finite and >= 0.
        solver: the :class:`SolverSettings` (scheme, CFL, dtype, device, backend, threads); default
            ``SolverSettings()``: WENO5 + TVD-RK3, CFL 0.75, float32, numba on the CPU, automatic threads.
        save_times: backward times tau in [0, horizon] at which to keep V(., -tau) in ``res.saved``.
        progress: show progress (a bar in a terminal, lines otherwise); a str names the solve in it.
        control: None (one field, no control), "max" (the control picks the candidate field that keeps away
            from the target; the disturbance helps reach it) or "min" (the control steers into the target;
            the disturbance opposes it); see the module docstring. Required for a stack of fields.

    A Ctrl-C (SIGINT) during the numba time loop stops the solve with a plain KeyboardInterrupt at the
    end of the current segment (about 0.1 s of work).
    """
    if not isinstance(grid, Grid):
        raise ValueError(f"grid must be a verifier.Grid, got {type(grid).__name__}")
    n = grid.ndim
    solver = SolverSettings() if solver is None else solver
    if not isinstance(solver, SolverSettings):
        raise TypeError(f"solver must be a SolverSettings, got {type(solver).__name__}")
    sch = get_scheme(solver.scheme)
    try:
        horizon = float(horizon)
    except (TypeError, ValueError):
        raise ValueError(f"horizon must be a number > 0, got {horizon!r}") from None
    if not np.isfinite(horizon) or horizon <= 0:
        raise ValueError(f"horizon must be finite and > 0, got {horizon}")
    cfl, dtype = solver.cfl, np.dtype(solver.dtype)
    if control not in CONTROLS:
        raise ValueError(f"control must be None, 'max' or 'min', got {control!r}")
    dist = as_disturbance(disturbance, n, grid.shape)
    saves = [] if save_times is None else [float(s) for s in np.atleast_1d(np.asarray(save_times, float))]
    for s in saves:
        if not (0.0 <= s <= horizon) or not np.isfinite(s):
            raise ValueError(f"save_times must lie in [0, horizon={horizon}], got {s}")
    dev, backend, threads = solver.device, solver.resolved_backend, solver.threads
    if backend == "torch" and dev.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ValueError(f"device={dev!r} requested but torch sees no CUDA device")

    # Memory check before any large allocation.
    n_fields = int(np.shape(field)[0]) if (not callable(field) and np.ndim(field) == n + 2) else 1
    need = estimate_memory(grid.shape, n, dtype, len(saves), callables=callable(field) or callable(target),
                           n_fields=n_fields, per_node=isinstance(dist, NodeBox), control=control is not None)
    avail = available_memory()
    if need > memory_cap():
        raise GridTooLargeError(
            f"grid {grid.shape} ({grid.size:,} nodes, {n}-D, {dtype}) would need about {format_bytes(need)} "
            f"for the solve but only {format_bytes(avail)} of memory is available; use a coarser grid"
        )
    if backend == "torch" and dev.startswith("cuda"):
        import torch

        free, _total = torch.cuda.mem_get_info(torch.device(dev))
        need_dev = grid.size * np.dtype(dtype).itemsize * ((n_fields + 2) * n + 12)
        if need_dev > MEMORY_FRACTION * free:
            raise GridTooLargeError(
                f"grid {grid.shape} would need about {format_bytes(need_dev)} on {dev} but only "
                f"{format_bytes(free)} is free there"
            )

    F = _field_array(grid, field)
    if F.ndim == n + 2 and control is None:
        raise ValueError(
            f"field is a stack of {F.shape[0]} candidate fields: pass control='max' (avoid the target) or "
            "control='min' (reach it)"
        )
    if control is not None and F.ndim == n + 1:
        F = F[None]
    l0 = _level_set_array(grid, target, "target")
    return _solve(grid, F, l0, horizon, dist, sch, cfl, dtype, dev, saves, progress, backend, threads, "brt",
                  control)


def frt(
    grid: Grid,
    field,
    initial,
    horizon: float,
    disturbance=0.0,
    *,
    solver: SolverSettings | None = None,
    save_times=None,
    progress: bool | str = False,
    control: str | None = None,
) -> ReachResult:
    """Forward reachable tube of {initial <= 0}: the BRT of the reversed field -F (same disturbance set,
    same arguments as :func:`brt`).

    A state s is in the FRT over T iff some disturbed trajectory from the initial set reaches s within T;
    reversing time, s -> initial set under ds/dt = -F(s) - e, and -E = E for a box, a ball or a per-node
    box. With a stack of candidate fields every field is reversed (-F_k) and ``control`` keeps its meaning
    for the reversed system.
    """
    if callable(field):
        fwd = field

        def reversed_field(states):
            return -np.asarray(fwd(states), dtype=np.float64)

        rev = reversed_field
    else:
        rev = -np.asarray(field, dtype=np.float64)
    res = brt(grid, rev, initial, horizon, disturbance, solver=solver, save_times=save_times,
              progress="frt" if progress is True else progress, control=control)
    res.kind = "frt"
    return res


def lf_rates(field: np.ndarray, alpha_extra: np.ndarray, ndim: int) -> np.ndarray:
    """alpha_i(s) = max_k |F_k,i(s)| + delta_i(s), float64 (*grid.shape, n); ``field`` one field
    (*grid.shape, n) or a stack (K, *grid.shape, n), ``alpha_extra`` (n,) or per node (*grid.shape, n)."""
    mag = np.abs(field) if field.ndim == ndim + 1 else np.abs(field).max(axis=0)
    return mag + alpha_extra


def cfl_time_step(field: np.ndarray, alpha_extra: np.ndarray, spacing: np.ndarray, cfl: float) -> float:
    """dt = cfl / max_s sum_i alpha_i(s) / dx_i with alpha_i = max_k |F_k,i(s)| + delta_i(s) (float64).

    ``field``: (*grid.shape, n) or a stack (K, *grid.shape, n); ``alpha_extra``: (n,) or (*grid.shape, n).
    """
    ndim = len(spacing)
    mag = np.abs(field) if field.ndim == ndim + 1 else np.abs(field).max(axis=0)
    per_node = np.ndim(alpha_extra) > 1
    rate = np.zeros(mag.shape[:-1])
    for i in range(ndim):
        rate += (mag[..., i] + (alpha_extra[..., i] if per_node else alpha_extra[i])) / spacing[i]
    top = float(rate.max())
    return np.inf if top == 0.0 else cfl / top


@dataclass
class _Problem:
    """Everything a backend needs for the time loop (F and alpha are fixed: computed once here)."""

    grid: Grid
    field: np.ndarray  # (*shape, n) float64, or a stack (K, *shape, n) with a control
    l0: np.ndarray  # grid.shape float64
    times: np.ndarray  # the step schedule, float64
    stages: tuple
    scheme: object  # the scheme module
    alpha_extra: np.ndarray  # delta_i added to |F_i|: (n,), or (*shape, n) per node
    dbox: np.ndarray  # box half-widths in H (0 for a ball): (n,), or (*shape, n) per node
    dball: float  # ball radius in H (0 for a box)
    dtype: np.dtype
    saves: list
    saved: dict
    bar: object
    control: str | None = None  # None, "max" or "min"

    @property
    def variant(self) -> str:
        """The kernels' Hamiltonian variant: "const" (box), "ball", "node" (per-node box), "max" or "min"."""
        if self.control is not None:
            return self.control
        if np.ndim(self.dbox) > 1:
            return "node"
        return "ball" if self.dball > 0 else "const"


def _solve(grid, F, l0, horizon, dist, sch, cfl, dtype, device, saves, progress, backend, threads, kind,
           control=None):
    n = grid.ndim
    alpha_extra = dist.half_widths(n)
    if isinstance(dist, DisturbanceBall):
        dbox, dball = np.zeros(n), dist.delta
    else:
        dbox, dball = alpha_extra.copy(), 0.0
    dt = cfl_time_step(F, alpha_extra, grid.spacing, cfl)
    if not np.isfinite(dt):  # F = 0 and no disturbance: nothing moves
        dt = horizon
    times = step_schedule(dt, horizon, saves)
    saved: dict[float, np.ndarray] = {}
    if 0.0 in saves:
        saved[0.0] = l0.astype(dtype)
    bar = None
    if progress:  # a label (str) names what is solved, e.g. "FRT learnt model"; True: "brt weno5"
        from safe_nav_core.progress import progress_bar

        label = f"{progress} ({sch.NAME})" if isinstance(progress, str) else f"{kind} {sch.NAME}"
        bar = progress_bar(len(times) - 1, label, "step")
    prob = _Problem(grid, F, l0, times, RK_STAGES[sch.RK_ORDER], sch, alpha_extra, dbox, dball, dtype,
                    saves, saved, bar, control)
    t_start = _time.perf_counter()
    try:
        if backend == "numba":
            values = _run_numba(prob, threads)
        else:
            values = _run_torch(prob, device)
    except BaseException as err:  # Ctrl-C, SIGTERM, a non-finite value: the bar says where it stopped
        if bar is not None:
            bar.close(stopped=f"stopped by {type(err).__name__}")
        raise
    if bar is not None:
        bar.close()
    wall = _time.perf_counter() - t_start
    index = None
    if control is not None:
        index = best_control(F, central_gradient(grid, values.astype(np.float64)), control)
    return ReachResult(values=values, steps=len(times) - 1, times=times, saved=saved, dt=float(dt),
                       horizon=horizon, scheme=sch.NAME, kind=kind, grid=grid, disturbance=dist,
                       backend=backend, wall_time=wall, control=control, control_index=index)


def _nonfinite_error(grid, count, first, tau, step):
    idx = tuple(int(i) for i in np.unravel_index(first, grid.shape))
    state = [round(float(grid.lo[k] + idx[k] * grid.spacing[k]), 6) for k in range(grid.ndim)]
    return NonFiniteValueError(
        f"non-finite values (NaN/Inf) appeared during the solve at time t = {-tau:.6g} "
        f"(tau = {tau:.6g}, step {step}): {count} node(s) with a non-finite rate or value, the first at "
        f"grid index {idx} (state {state})"
    )


# Automatic serial/parallel rule, from benchmarks/parallel_rule.py (threads=1 vs threads=2,
# alternating, medians; float32, box, CFL 0.75) on the project's 2-core machine:
#
# * with no spare core (other processes running on every core), parallel stages were slower at EVERY size
#   and scheme measured: serial / parallel wall time 0.006-0.6 for first order and WENO5, 2-D 41^2-451^2
#   and 3-D 13^3-81^3, load average 9-10 (2026-12-17, numba parallel regions). With the thread team and
#   two busy processes (--load 2, first order and WENO5, medians of 3): 0.07-0.98x in 2-D up to 201^2 and
#   in 3-D first order, 1.1-1.6x only for 2-D first order from 301^2 and 3-D WENO5 from 23^3. Threads that
#   wait for each other lose a scheduler time slice per stage whenever one of them loses its core; one
#   thread never does, so the rule runs serially when no core is spare.
# * with a spare core (quiet, load average 0.3-1.2, 2026-12-17, the thread team of
#   verifier.levelset._thread_team; medians of 5-9): parallel is at least 1.1x faster from 201^2 (1.1-1.3x
#   there, 1.3-1.6x at 301^2-451^2) and 31^3 for first order, 91^2 (1.2x) and 23^3 for ENO2, 201^2 (1.4x)
#   and 23^3 for WENO3, 61^2 (1.2x) and 17^3 for WENO5 (1.4-1.9x from 201^2 and 31^3), and slower
#   below (0.73-0.99x at 41^2-131^2 first order: a stage there is a few microseconds of work, about
#   what the barrier costs).
#
# PARALLEL_MIN_NODES of each scheme module (verifier.levelset.schemes), by dimension: grid nodes from which
# the stages run in parallel when a core is spare (1-D uses the 2-D entry, 4-D and up the 3-D one): the
# measured crossovers above.
# Node-stage updates per compiled segment of the time loop (about 0.1 s): the loop returns to Python between
# segments, where a Ctrl-C is delivered and the progress bar moves. The results do not depend on it.
SEGMENT_WORK = 1 << 24


def _own_running_threads() -> int:
    """Threads of this process that are running or runnable now (state R in /proc/self/task/*/stat),
    this one included; 1 where it cannot be read."""
    count = 0
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return 1
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/stat") as fh:
                count += fh.read().rsplit(")", 1)[1].split()[0] == "R"
        except (OSError, IndexError):
            continue
    return max(count, 1)


def busy_cpus() -> int:
    """Other processes' tasks running right now: the fewest of three reads of the runnable tasks in
    /proc/loadavg (its fourth field, "running/total", counts this thread too) minus this process's own
    running threads (a thread team's or a numba parallel region's threads spin for a while after a solve,
    and counted as other load they made the rule flip a verify's later solves to serial); 0 where it
    cannot be read."""
    counts = []
    for _ in range(3):
        try:
            with open("/proc/loadavg") as fh:
                running = int(fh.read().split()[3].split("/")[0])
        except (OSError, ValueError, IndexError):
            return 0
        counts.append(running - _own_running_threads())
        _time.sleep(0.0002)
    return max(0, min(counts))


def parallel_rule(shape, scheme: str, n_threads: int, busy: int | None = None) -> bool:
    """Automatic mode (``threads=None``): whether the stages run in parallel (see PARALLEL_MIN_NODES).

    Parallel iff numba has more than one thread, the grid has at least two rows (lines along the last
    axis), at least the scheme module's ``PARALLEL_MIN_NODES[ndim]`` nodes, and a core is spare:
    ``busy`` (other running tasks, :func:`busy_cpus` when None) is at most ``os.cpu_count() - 2``. The
    choice never changes the result: serial and parallel stages are bitwise equal, so the values (and a
    verdict) do not depend on the load either. Pass ``threads`` to choose yourself.
    """
    size = int(np.prod(shape))
    rows = size // int(shape[-1])
    ndim = min(max(len(shape), 2), 3)
    if n_threads < 2 or rows < 2 or size < get_scheme(scheme).PARALLEL_MIN_NODES[ndim]:
        return False
    if busy is None:
        busy = busy_cpus()
    return busy <= (os.cpu_count() or 1) - 2


def segment_steps(size: int, stages: int, n_steps: int, progress: bool) -> int:
    """Steps per compiled segment: about ``SEGMENT_WORK`` node-stage updates (at most 1/100 of the solve
    when a progress bar is shown), at least one."""
    seg = max(1, SEGMENT_WORK // max(1, size * stages))
    if progress:
        seg = min(seg, max(1, n_steps // 100))
    return seg


class _DeferredInterrupt:
    """While active (main thread only), SIGINT sets a flag instead of raising inside compiled code; the
    time loop checks it between segments and raises a plain KeyboardInterrupt there.

    Raising from the signal handler while numba's compiled loop runs would surface, on return, as a
    ``SystemError: ... returned a result with an exception set`` chained to the KeyboardInterrupt.
    A SIGINT handler other than Python's default is left alone.
    """

    def __init__(self) -> None:
        self.hit = False
        self._previous = None

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame) -> None:
        self.hit = True

    def check(self) -> None:
        if self.hit:
            self.hit = False
            raise KeyboardInterrupt

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            import signal

            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
        if self.hit and exc[0] is None:
            raise KeyboardInterrupt


def _per_axis_flat(a: np.ndarray, dtype) -> np.ndarray:
    """(*shape, n) -> flat (n size) in ``dtype``, axis d at d * size (the kernels' layout)."""
    return np.ascontiguousarray(np.moveaxis(a, -1, 0), dtype=dtype).reshape(-1)


def _kernel_problem(prob: _Problem, dims, strides):
    """The numba kernels' problem tuple for ``prob`` (see ``problem_tuple``) and the number of candidate
    fields (0 without a control)."""
    from verifier.levelset._numba_kernels import problem_tuple

    grid, dtype, n = prob.grid, prob.dtype, prob.grid.ndim
    inv_dx = (1.0 / grid.spacing).astype(dtype)
    periodic = grid.periodic.astype(np.int64)
    empty = np.zeros(0, dtype=dtype)
    zeros = np.zeros(n, dtype=dtype)
    variant = prob.variant
    if variant in ("const", "ball"):
        field = _per_axis_flat(prob.field, dtype)
        a_ex = np.asarray(prob.alpha_extra, dtype=dtype)
        db = np.asarray(prob.dbox, dtype=dtype)
        tup = problem_tuple(field, dims, strides, inv_dx, a_ex, db, prob.dball, periodic, empty, empty, empty,
                            1)
        return tup, 0
    if variant == "node":
        field = _per_axis_flat(prob.field, dtype)
        dnode = _per_axis_flat(prob.dbox, dtype)
        tup = problem_tuple(field, dims, strides, inv_dx, zeros, zeros, 0.0, periodic, dnode, empty, empty, 1)
        return tup, 0
    # control stack: fields (K, n, size); alpha = max_k |F_k| + delta; hd = +delta ("max") / -delta ("min")
    sign = 1.0 if variant == "max" else -1.0
    k = prob.field.shape[0]
    field = np.ascontiguousarray(np.moveaxis(prob.field, -1, 1), dtype=dtype).reshape(-1)
    alpha = _per_axis_flat(lf_rates(prob.field, prob.alpha_extra, n), dtype)
    hd = _per_axis_flat(sign * np.broadcast_to(prob.dbox, (*grid.shape, n)), dtype)
    dball = sign * prob.dball
    return problem_tuple(field, dims, strides, inv_dx, zeros, zeros, dball, periodic, empty, alpha, hd, k), k


def _run_numba(prob: _Problem, threads):
    """The numba time loop, in compiled segments of :func:`segment_steps` steps.

    threads=None: :func:`parallel_rule` decides serial or parallel from the problem size and the load;
    threads=k: k threads (1 = serial; at most numba's thread count, NUMBA_NUM_THREADS) run the loop
    together over shares of the rows (verifier.levelset._thread_team). Serial and parallel give bitwise
    equal values.
    """
    import numba

    from verifier.levelset._numba_kernels import VARIANTS, run_steps, scratch_arrays, stage_arrays
    from verifier.levelset._thread_team import available as team_available

    grid, dtype, times = prob.grid, prob.dtype, prob.times
    dims, strides = stage_arrays(grid.shape)
    kernel_prob, nfields = _kernel_problem(prob, dims, strides)
    variant = VARIANTS[prob.variant]
    n_dim = grid.ndim
    v = np.ascontiguousarray(prob.l0, dtype=dtype).reshape(-1).copy()
    u1 = np.empty_like(v)
    u2 = np.empty_like(v) if len(prob.stages) > 1 else u1[:0]
    rows = v.size // grid.shape[-1]
    chk = np.zeros((rows, 2), dtype=np.int64)
    order = len(prob.stages)
    # save_flag[k] = j + 1 when times[k] is the j-th save time (0 otherwise).
    save_list = [t for t in prob.saves if t > 0.0]
    save_flag = np.zeros(len(times), dtype=np.int64)
    save_buf = np.empty((max(len(save_list), 1), v.size if save_list else 0), dtype=dtype)
    pos = {float(t): k for k, t in enumerate(times)}
    for j, t in enumerate(save_list):
        save_flag[pos[float(t)]] = j + 1

    max_threads = numba.config.NUMBA_NUM_THREADS if team_available() else 1
    if threads is None:
        # as many threads as numba has and cores are idle (the team's threads spin at its barrier)
        busy = busy_cpus()
        n_threads = max(1, min(numba.get_num_threads(), max_threads, (os.cpu_count() or 1) - busy))
        parallel = parallel_rule(grid.shape, prob.scheme.NAME, n_threads, busy=busy)
    else:
        n_threads = min(int(threads), max_threads)
        parallel = n_threads > 1 and rows >= 2
    n_team = int(min(rows, n_threads)) if parallel else 1
    scratch = scratch_arrays(grid.shape, prob.scheme.WIDTH, n_team, dtype, nfields, variant)
    n_steps = len(times) - 1
    seg = segment_steps(v.size, order, n_steps, prob.bar is not None)
    with _DeferredInterrupt() as interrupt:
        k = 0
        while k < n_steps:
            k1 = min(n_steps, k + seg)
            v, u1, u2, failed = run_steps(prob.scheme.NAME, v, u1, u2, kernel_prob, times, k, k1, order, chk,
                                          save_flag, save_buf, scratch, n_team, variant, n_dim)
            if failed >= 0:
                m = int(np.flatnonzero(chk[:, 0])[0])
                first = m * grid.shape[-1] + int(chk[m, 1])
                raise _nonfinite_error(grid, int(chk[:, 0].sum()), first, times[failed + 1], failed + 1)
            if prob.bar is not None:
                prob.bar.update(k1 - k)
            k = k1
            interrupt.check()
    for j, t in enumerate(save_list):
        prob.saved[float(t)] = save_buf[j].reshape(grid.shape).copy()
    return v.reshape(grid.shape).copy()


def _run_torch(prob: _Problem, device):
    from verifier.levelset._torch_backend import TorchStepper

    grid, times = prob.grid, prob.times
    stepper = TorchStepper(prob.field, prob.alpha_extra, prob.dbox, prob.dball, prob.dball > 0, prob.scheme,
                           1.0 / grid.spacing, prob.dtype, device, periodic=grid.periodic,
                           control=prob.control)
    v = stepper.to_device(prob.l0.astype(prob.dtype))
    save_at = {float(s) for s in prob.saves}
    for k in range(len(times) - 1):
        h = float(times[k + 1] - times[k])
        v = stepper.step(v, h, prob.stages)
        bad = stepper.first_nonfinite(v)
        if bad is not None:
            raise _nonfinite_error(grid, bad[0], bad[1], times[k + 1], k + 1)
        if times[k + 1] in save_at and float(times[k + 1]) > 0:
            prob.saved[float(times[k + 1])] = stepper.to_host(v).copy()
        if prob.bar is not None:
            prob.bar.update(1)
    return stepper.to_host(v).copy()
