"""The sampled-data closed loop on a grid: discrete-time semi-Lagrangian value iteration on the period map.

Semantics (issue 27, item 2). At t_k = k Delta the controller reads x(t_k); u_k = post(N(pre(x(t_k))))
is held on [t_k, t_k + Delta); in continuous time the plant flows dx/dt = f(x, u_k) + d(t) within the
period, in discrete time x_{k+1} = f(x_k, u_k) + d_k. The spec's violation is a list of components
(V_c, window_c) (:mod:`verifier.system.specs`) with level functions l_c (negative in the violation).

Value (negative iff some allowed trajectory violates), over the grid nodes x (design.md sec. 9):

    V_N(x) = min_{c final} l_c(x)   (and min_{c always, T in window} l_c(x) in discrete time; +BIG if none)
    V_k(x) = min( ell_k(x),  min_{y in Phi(x) + [-r, r]} I[V_{k+1}](y) ),   k = N-1, ..., 0
    ell_k(x) = min_{c always} min_{j : t_k + j delta in window_c} l_c(x_j(x)) - L_c |r|_2

- Phi(x) = x_S(x): the period map, S classical RK4 sub-steps of delta = Delta / S with u held (the path
  x_0 = x, x_1, ..., x_S); in discrete time Phi(x) = f(x, u(x)) and the path is the sample alone.
  The sub-steps give the path minimum ell_k that makes "always" hold between the samples.
  No min{0, .} is taken in a period outside every always-window: there V_k is the plain transport
  V_{k+1}(Phi(x)); a goal at T is therefore a backward reachable SET, not a tube.
- I is the multilinear interpolation of the node values (:meth:`verifier.levelset.grid.Grid.interpolate`).
- Disturbance d in [d_lo, d_hi]: the flow uses the box's centre; the half-widths rho enter as a box
  [-r, r] around Phi(x) (its effect at the end of the period) and as the shift L_c |r|_2 of the path's
  level values. Groenwall's comparison system |e|' <= J |e| + rho, with J_ij the largest |d f_i/d x_j|
  on the grid (nodes with their held controls, by autograd), gives r = (int_0^Delta e^{J s} ds) rho;
  in discrete time r = rho. The minimum of the interpolant over the box is exact: it is taken at the
  box's corners and where the grid lines cut it (:func:`disturbance_candidates`), and the band's
  B~ + eps is taken at each of those points.

Errors and the band B, one-sided: V*_k >= V_k - B_k at the nodes (only this side is needed to prove
"safe"; "unsafe" rests on a replay), propagated with the values:

    B_N = 0 (node values exact);
    V*_k(x) >= min(ell_k - e_k, I[V_{k+1}](Phi) - B~ - eps)   so   B_k = V_k - min(ell_k - e_k, I - B~ - eps),
    B~ = the largest B_{k+1} of the cell's corners; eps(y) = sum_i 2 f_i (1 - f_i) max_corners D2+_i V_{k+1}
    + sum_i Lv_i e_Phi,i, with f_i in [0, 1] the position of y in its cell along axis i and D2+ the
    positive part of the second difference.

- interpolation: along one axis, a function with one-sided slopes bounded by L has
  |V(y) - I V(y)| <= (1 - f) |V(y) - V(0)| + f |V(y) - V(h)| <= 2 L h f (1 - f); a kink of slope jump
  2L in the cell makes the corners' second difference |D2 V| >= L h, and a C^2 function has
  |V - I V| = (1/2) |V''| h^2 f (1 - f) <= 2 f (1 - f) |D2 V|; so 2 f (1 - f) max_corners |D2_i V| per
  axis, summed over the axes (the tensor product), and zero on a node. Interpolation overestimates V
  (I V > V, the side that matters) only where V is convex along the axis (D2 > 0: a valley, as outside a
  box's corner); at a concave kink (a ridge, as every min of the value iteration makes) I V <= V, so only
  the positive part D2+ enters. A
  feature thinner than a cell that no node sees is not bounded: the falsifier and the self-check (every
  simulated trajectory's robustness must lie above V - B) stand guard there;
- flow: RK4's local error is O(delta^5) per sub-step, O(delta^4) over the period; e_Phi is the
  step-doubling estimate |Phi_S - Phi_{S/2}| per axis (about 15x RK4's actual error), times Lv_i, the
  largest difference quotient of V_{k+1} along axis i;
- path between sub-steps: e_k(x) = L_c max_j |f(x_j)|_2 delta / 2 inside a window, L_c max_j |f| delta at
  a window's end that falls between sub-steps.
Leaving the domain: a second value of the same iteration, W_k = min(m_k, I[W_{k+1}](Phi)) with m_k the
path's minimum distance to the domain's boundary (non-periodic axes, less |r|) and W_N = +BIG, gives each
node's closest approach to the boundary within the horizon; ``exits`` marks the nodes with W <= one cell
(their trajectory may leave the grid, where nothing is known; the verdict says so).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from verifier.levelset.grid import Grid
from verifier.system.controllers import Controller
from verifier.system.plant import Plant
from verifier.system.specs import Component

__all__ = ["SampledDataResult", "solve_sampled_data", "groenwall_box", "cell_weights", "estimate_cost",
           "BIG", "substeps_for", "disturbance_candidates", "second_difference_error"]

BIG = 1e30  # "no constraint": the value of a state whose remaining horizon has no active component
CHUNK = 1 << 18  # nodes per chunk when the controller and the flow are evaluated


@dataclass
class SampledDataResult:
    """Values V_0, band B_0 and exits on the grid (shape ``grid.shape``), and what produced them.

    ``values_by_step``: V_k for k = 0..N (float32), kept when asked (the disturbance adversary needs it).
    """

    grid: Grid
    values: np.ndarray
    band: np.ndarray
    exits: np.ndarray
    substeps: int
    disturbance_box: np.ndarray
    flow_error: float
    path_error: float
    time_s: float
    values_by_step: list[np.ndarray] = field(default_factory=list)


def estimate_cost(shape: tuple[int, ...], steps: int, substeps: int, keep_steps: bool,
                  candidates: int = 1) -> tuple[int, float]:
    """(bytes, seconds) the solve needs for a grid of ``shape``: the interpolation structure (2^n corner
    indices and weights per node, for each of the disturbance box's ``candidates`` points), the path's
    working arrays and, when kept, one float32 value array per step. The seconds are a rough model,
    measured on one core: 60 ns per node and RK4 sub-step and state, 4 ns per node, corner, candidate
    and step for the value iteration."""
    size = int(np.prod(shape, dtype=np.int64))
    n = len(shape)
    corners = 2 ** n
    per_node = candidates * (corners * 16 + 8 * n) + 8 * (8 * n + 16) + (4 * (steps + 1) if keep_steps else 0)
    seconds = size * (60e-9 * n * 4 * max(1, substeps) * 1.5 + 4e-9 * corners * candidates * steps * (n + 4))
    return size * per_node, seconds


def cell_weights(grid: Grid, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat node indices (M, 2^n), multilinear weights (M, 2^n) and the fractions (M, n) in the cells of
    ``states`` (M, n): I[V](y) = sum_c w_c V.flat[idx_c]. Off the box a state is clamped onto it
    (periodic axes wrap)."""
    n = grid.ndim
    shape = np.asarray(grid.shape)
    per = grid.periodic
    pos = (states - np.asarray(grid.lo)) / grid.spacing
    pos = np.where(per, np.mod(pos, shape), np.clip(pos, 0.0, shape - 1.0))
    i0 = np.where(per, np.minimum(np.floor(pos), shape - 1),
                  np.minimum(np.floor(pos), shape - 2)).astype(np.int64)
    frac = pos - i0
    strides = np.array([int(np.prod(shape[k + 1:])) for k in range(n)], dtype=np.int64)
    idx = np.zeros((len(states), 2 ** n), dtype=np.int64)
    w = np.ones((len(states), 2 ** n))
    for c in range(2 ** n):
        for k in range(n):
            b = (c >> k) & 1
            ik = i0[:, k] + b
            if per[k]:
                ik = np.mod(ik, shape[k])
            idx[:, c] += ik * strides[k]
            w[:, c] *= frac[:, k] if b else 1.0 - frac[:, k]
    return idx, w, frac


def groenwall_box(jac_bound: np.ndarray, rho: np.ndarray, period: float) -> np.ndarray:
    """r = (int_0^Delta e^{J s} ds) rho: the largest deviation per axis after one period of a trajectory
    with |d_i| <= rho_i from the undisturbed one, for |d f_i / d x_j| <= J_ij (the comparison system
    |e|' <= J |e| + rho, e(0) = 0). Computed as the top-right block of expm([[J, I], [0, 0]] Delta)."""
    n = len(rho)
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n] = jac_bound
    big[:n, n:] = np.eye(n)
    integral = expm(big * period)[:n, n:]
    return integral @ np.asarray(rho, float)


def substeps_for(plant: Plant, grid: Grid, speed: float, jac_norm: float, period: float) -> int:
    """RK4 sub-steps per period: delta |f| <= 2 min_i h_i (the path's sampling error, at most about a
    cell, enters the band) and delta |J| <= 0.5 (RK4 well inside its stability region); at least 4, at
    most 400; even."""
    if plant.time == "discrete":
        return 0
    h = float(np.min(grid.spacing))
    s = max(4.0, period * speed / (2.0 * h), period * jac_norm / 0.5)
    s = int(min(400, math.ceil(s)))
    return s + (s % 2)


def _rk4_path(plant: Plant, x: np.ndarray, u: np.ndarray, period: float, steps: int):
    """The sub-step states x_0..x_S (a generator of (j, x_j, |f(x_j)|_2)) of RK4 with u held."""
    h = period / steps
    f0 = plant.rhs(x, u)
    yield 0, x, np.sqrt(np.sum(f0 ** 2, axis=1))
    for j in range(1, steps + 1):
        k1 = f0
        k2 = plant.rhs(x + 0.5 * h * k1, u)
        k3 = plant.rhs(x + 0.5 * h * k2, u)
        k4 = plant.rhs(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        f0 = plant.rhs(x, u)
        yield j, x, np.sqrt(np.sum(f0 ** 2, axis=1))


def rk4_flow(plant: Plant, x: np.ndarray, u: np.ndarray, period: float, steps: int) -> np.ndarray:
    """Phi(x): the state after one period (RK4, ``steps`` sub-steps, u held); discrete: f(x, u) + d."""
    if plant.time == "discrete":
        return plant.rhs(x, u)
    out = x
    for _, xj, _ in _rk4_path(plant, x, u, period, steps):
        out = xj
    return out


def _masks(components: list[Component], period: float, steps: int, substeps: int, discrete: bool):
    """For each period k and always-component c the sub-step indices j with t_k + j delta in its window
    (as a tuple), and whether a window end falls strictly between two sub-steps of that period."""
    out = []
    js = np.arange(1) if discrete else np.arange(substeps + 1)
    delta = period / max(1, substeps)
    for k in range(steps):
        per_k = []
        for c in components:
            if c.final:
                continue
            t = k * period + js * (period if discrete else delta)
            sel = tuple(int(j) for j in js[c.active(t)])
            inside = [e for e in (c.t1, c.t2) if k * period < e < (k + 1) * period]
            off_grid = any(abs((e - k * period) / delta - round((e - k * period) / delta)) > 1e-9
                           for e in inside) and not discrete
            per_k.append((sel, off_grid))
        out.append(per_k)
    return out


def second_difference_error(grid: Grid, v: np.ndarray) -> list[np.ndarray]:
    """max(D2_i v, 0) per axis at the nodes, the convex part (the end nodes of a non-periodic axis take
    their neighbour's)."""
    out = []
    for d in range(grid.ndim):
        if grid.periodic[d]:
            d2 = np.roll(v, -1, d) - 2 * v + np.roll(v, 1, d)
        else:
            d2 = np.zeros_like(v)
            inner = [slice(None)] * grid.ndim
            inner[d] = slice(1, -1)
            hi = [slice(None)] * grid.ndim
            hi[d] = slice(2, None)
            lo = [slice(None)] * grid.ndim
            lo[d] = slice(None, -2)
            d2[tuple(inner)] = v[tuple(hi)] - 2 * v[tuple(inner)] + v[tuple(lo)]
            first = [slice(None)] * grid.ndim
            first[d] = slice(0, 1)
            second = [slice(None)] * grid.ndim
            second[d] = slice(1, 2)
            last = [slice(None)] * grid.ndim
            last[d] = slice(-1, None)
            before = [slice(None)] * grid.ndim
            before[d] = slice(-2, -1)
            d2[tuple(first)] = d2[tuple(second)]
            d2[tuple(last)] = d2[tuple(before)]
        out.append(np.maximum(np.where(np.abs(v) >= BIG / 10, 0.0, d2), 0.0))
    return out


def _lipschitz(grid: Grid, v: np.ndarray) -> np.ndarray:
    """(n,) the largest |difference quotient| of v along each axis (values at BIG excluded)."""
    out = np.zeros(grid.ndim)
    finite = np.abs(v) < BIG / 10
    for d in range(grid.ndim):
        dv = np.abs(np.diff(v, axis=d))
        ok = np.logical_and(np.delete(finite, 0, axis=d), np.delete(finite, -1, axis=d))
        out[d] = float(np.max(dv[ok], initial=0.0)) / grid.spacing[d]
    return out


def disturbance_candidates(grid: Grid, y: np.ndarray, r: np.ndarray) -> list[np.ndarray]:
    """The points where the multilinear interpolant can take its minimum over the boxes [y - r, y + r]
    (y (M, n)): per axis with r_i > 0 the box's two ends and the grid lines between them (a line beyond
    the box is replaced by its upper end), as a tensor product; on each cell the interpolant is
    multilinear, so its minimum over the box's part in that cell is at one of these corners."""
    per_axis = []
    for d in range(grid.ndim):
        if r[d] <= 0:
            per_axis.append([y[:, d]])
            continue
        lo_d, h = grid.lo[d], grid.spacing[d]
        first = np.floor((y[:, d] - r[d] - lo_d) / h) + 1
        lines = [lo_d + (first + j) * h for j in range(int(np.floor(2 * r[d] / h)) + 1)]
        top = y[:, d] + r[d]
        per_axis.append([y[:, d] - r[d], top] + [np.where(line < top, line, top) for line in lines])
    out = []
    for combo in np.ndindex(*[len(a) for a in per_axis]):
        out.append(np.stack([per_axis[d][c] for d, c in enumerate(combo)], axis=1))
    return out


def _inside_distance(plant: Plant, x: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """min over the non-periodic axes of the distance to the domain's faces less ``margin`` (< 0 outside)."""
    lo, hi = plant.domain.lo, plant.domain.hi
    per = plant.periods > 0
    d = np.minimum(x - margin - lo, hi - x - margin)
    return np.min(np.where(per, BIG, d), axis=1)


def _cell_max(grid: Grid, a: np.ndarray) -> np.ndarray:
    """At each node, the largest value of the 2^n nodes of the cell whose lowest corner it is (the last
    node of a non-periodic axis is never a lowest corner; its entry is not used)."""
    out = a
    for d in range(grid.ndim):
        out = np.maximum(out, np.roll(out, -1, axis=d))
    return out


@dataclass
class _Paths:
    phi: np.ndarray
    ell: list[np.ndarray]  # per period: the path minimum of the always-components (G,)
    ell_err: list[np.ndarray]  # per period: its error bound (G,)
    final: np.ndarray  # V_N at the nodes
    exits: np.ndarray  # (G,) the path's least distance to the domain's boundary
    flow_err: np.ndarray  # (n,)


def _paths(plant: Plant, controller: Controller, components: list[Component], grid: Grid, period: float,
           steps: int, substeps: int, r: np.ndarray) -> _Paths:
    """Every node's period path: Phi, the path minima per period, V_N, and the exits (see the module
    docstring). Evaluated in chunks of nodes; the controller once per node."""
    pts = grid.points.reshape(-1, grid.ndim)
    G = len(pts)
    discrete = plant.time == "discrete"
    masks = _masks(components, period, steps, substeps, discrete)
    always = [c for c in components if not c.final]
    shift = [c.violation.lipschitz * float(np.linalg.norm(r)) for c in always]
    mins = {(ci, masks[k][ci]): np.full(G, BIG) for k in range(steps) for ci in range(len(always))
            if masks[k][ci][0]}
    speed_max = np.zeros(G)
    phi = np.empty_like(pts)
    phi_half = np.empty_like(pts)
    exits = np.full(G, BIG)  # the path's least distance to the domain's boundary
    final = np.full(G, BIG)
    delta = period / max(1, substeps)
    for lo in range(0, G, CHUNK):
        x = pts[lo: lo + CHUNK]
        u = controller(x)
        if discrete:
            path = [(0, x, np.zeros(len(x)))]
            phi[lo: lo + CHUNK] = plant.rhs(x, u)
            phi_half[lo: lo + CHUNK] = phi[lo: lo + CHUNK]
        else:
            path = _rk4_path(plant, x, u, period, substeps)
        for j, xj, sp in path:
            speed_max[lo: lo + CHUNK] = np.maximum(speed_max[lo: lo + CHUNK], sp)
            exits[lo: lo + CHUNK] = np.minimum(exits[lo: lo + CHUNK], _inside_distance(plant, xj, r))
            for ci, c in enumerate(always):
                keys = [key for key in mins if key[0] == ci and j in key[1][0]]
                if keys:
                    level = c.violation.level(xj)
                    for key in keys:
                        mins[key][lo: lo + CHUNK] = np.minimum(mins[key][lo: lo + CHUNK], level)
            if not discrete and j == substeps:
                phi[lo: lo + CHUNK] = xj
        if not discrete:
            phi_half[lo: lo + CHUNK] = rk4_flow(plant, x, u, period, substeps // 2)
        exits[lo: lo + CHUNK] = np.minimum(exits[lo: lo + CHUNK],
                                           _inside_distance(plant, phi[lo: lo + CHUNK], r))
        fin = [c.violation.level(x) for c in components if c.final]  # the state at T is the node
        if discrete:
            fin += [c.violation.level(x) for c in always if c.active(np.array([steps * period]))[0]]
        if fin:
            final[lo: lo + CHUNK] = np.min(np.stack(fin), axis=0)
    if np.any(~np.isfinite(phi)):
        bad = int(np.argmax(~np.all(np.isfinite(phi), axis=1)))
        raise FloatingPointError(f"the dynamics give a non-finite state after one period from the grid node "
                                 f"{np.round(pts[bad], 6).tolist()}")
    ell, ell_err = [], []
    for k in range(steps):
        vals = [np.full(G, BIG)]
        errs = [np.zeros(G)]
        for ci, c in enumerate(always):
            sel, off = masks[k][ci]
            if not sel:
                continue
            vals.append(mins[(ci, (sel, off))] - shift[ci])
            factor = 0.0 if discrete else (1.0 if off else 0.5)
            errs.append(c.violation.lipschitz * speed_max * delta * factor)
        ell.append(np.min(np.stack(vals), axis=0))
        ell_err.append(np.max(np.stack(errs), axis=0))
    flow_err = np.max(np.abs(phi - phi_half), axis=0) if G else np.zeros(grid.ndim)
    return _Paths(phi, ell, ell_err, final, exits, flow_err)


def solve_sampled_data(plant: Plant, controller: Controller, components: list[Component], grid: Grid,
                       period: float, steps: int, *, substeps: int | None = None,
                       keep_steps: bool = False) -> SampledDataResult:
    """The value iteration of the module docstring on ``grid``: V_0, its band and the exits."""
    t0 = time.perf_counter()
    pts = grid.points.reshape(-1, grid.ndim)
    G = len(pts)
    u_nodes = controller(pts[: min(G, CHUNK)])
    if plant.f_torch is not None and (plant.disturbed or plant.time == "continuous"):
        sample = pts[:: max(1, G // 20000)]
        jac = plant.jacobian_bound(sample, controller(sample))
    else:
        jac = np.zeros((plant.n, plant.n))
    if plant.disturbed and plant.time == "continuous" and plant.f_torch is None:
        raise ValueError("a disturbance on a continuous plant needs its Jacobian: give the dynamics as "
                         "expressions")
    rho = plant.disturbance_radius
    r = rho.copy() if plant.time == "discrete" else groenwall_box(jac, rho, period)
    speed = float(np.max(np.linalg.norm(plant.rhs(pts[: len(u_nodes)], u_nodes), axis=1), initial=0.0))
    if substeps is None:
        substeps = substeps_for(plant, grid, speed, float(np.linalg.norm(jac, 2)), period)
    paths = _paths(plant, controller, components, grid, period, steps, substeps, r)
    cands = [(idx, w, 2.0 * frac * (1.0 - frac), idx[:, 0])
             for idx, w, frac in (cell_weights(grid, y) for y in disturbance_candidates(grid, paths.phi, r))]
    v = paths.final.reshape(grid.shape)
    band = np.zeros(G)
    w_exit = np.full(G, BIG)
    stored = [v.astype(np.float32)] if keep_steps else []
    for k in range(steps - 1, -1, -1):
        flat = v.reshape(-1)
        d2 = [_cell_max(grid, d).reshape(-1) for d in second_difference_error(grid, v)]
        b_cell = _cell_max(grid, band.reshape(grid.shape)).reshape(-1)
        flow = float(np.sum(_lipschitz(grid, v) * paths.flow_err))
        interp = np.full(G, np.inf)
        low = np.full(G, np.inf)  # min over the candidates of I[V] - B~ - eps
        w_next = np.full(G, np.inf)
        for idx, w, kink, lower in cands:
            i_c = np.sum(w * flat[idx], axis=1)
            eps = flow + sum(kink[:, d] * d2[d][lower] for d in range(grid.ndim))
            interp = np.minimum(interp, i_c)
            low = np.minimum(low, i_c - b_cell[lower] - eps)
            w_next = np.minimum(w_next, np.sum(w * w_exit[idx], axis=1))
        w_exit = np.minimum(paths.exits, w_next)
        ell, e_ell = paths.ell[k], paths.ell_err[k]
        interp = np.where(interp >= BIG / 10, BIG, interp)
        v_new = np.minimum(ell, interp)
        # V*_k >= min(ell - e, min over the box of I[V_k+1] - B~ - eps) = V_k - B_k
        band = np.maximum(v_new - np.minimum(ell - e_ell, low), 0.0)
        band = np.where(v_new >= BIG / 10, 0.0, band)
        v = v_new.reshape(grid.shape)
        if keep_steps:
            stored.append(v.astype(np.float32))
    if keep_steps:
        stored.reverse()
    exits = w_exit.reshape(grid.shape) <= float(np.max(grid.spacing))
    return SampledDataResult(grid, v, band.reshape(grid.shape), exits, substeps, r,
                             float(np.max(paths.flow_err, initial=0.0)),
                             float(max((float(np.max(e)) for e in paths.ell_err), default=0.0)),
                             time.perf_counter() - t0, stored)

