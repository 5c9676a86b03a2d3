"""Fused numba kernels for one Runge-Kutta stage of the tube PDE (CPU path).

One call of :func:`rk_stage` computes, for every grid node s (see ``verifier.hamiltonian``),

    rate(s) = min{0, sum_i [F_i p_bar_i + alpha_i (p+_i - p-_i)/2] - dist(p_bar)},
    dist(p) = sum_i delta_i |p_i| (box)  or  delta |p| (ball),       alpha_i = |F_i| + delta_i,
    out(s)  = a * base(s) + b * (u(s) + dt * rate(s))                (one Shu-Osher RK stage),

in a single parallel pass. Arrays are flat (C order); a grid "row" is a line along the last, contiguous
axis. Each task (a chunk of rows) owns small scratch buffers, allocated once per call:

* for every axis d it gathers the 2W+1 values u(s - W e_d) .. u(s + W e_d) of the whole row into
  ``vb[k, j]`` (ghost values by the extrapolate-away-from-zero rule where the stencil leaves the grid), so
  the stencil loop below reads contiguous memory whatever the axis: for a non-last axis the neighbours are
  whole rows at a fixed stride, copied with unit-stride loops (no strided access);
* the stencil loop (vectorised over the row) forms the 2W divided differences, the upwind pair (p-, p+),
  and accumulates the LF terms into ``acc`` (and |p_bar|^2 into ``acc2`` for a ball);
* a last loop applies min{0, .}, the RK combination, and a finiteness check: ``chk[row, 0]`` counts the
  nodes of the row whose rate or new value is NaN or Inf, ``chk[row, 1]`` is the first such column.

The scheme is a compile-time constant (a numba literal), so each scheme is its own specialised, cached
machine code; box and ball share one code path (box: dball = 0; ball: dbox = 0). fastmath is on except
for the no-NaN/no-Inf assumptions, which the finiteness check needs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import literally, njit, prange
from numba.core import types
from numba.extending import overload
from numba.np import numpy_support

from verifier.boundary import ghost_value
from verifier.hamiltonian import lf_axis_terms
from verifier.schemes import SCHEME_IDS, SCHEMES

__all__ = ["rk_stage", "stage_arrays", "stage_function"]

_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}

_ghost = njit(inline="always", cache=True)(ghost_value)
_lf = njit(inline="always", cache=True)(lf_axis_terms)
_ONE_SIDED = {SCHEME_IDS[name]: njit(inline="always", cache=True)(m.one_sided) for name, m in SCHEMES.items()}
_WIDTH = {SCHEME_IDS[name]: m.WIDTH for name, m in SCHEMES.items()}


def _pair(scheme, vb, j, inv_dx):
    """(p-, p+) at column j of the gathered stencil rows ``vb`` (compiled only; see the overload)."""
    raise NotImplementedError


@overload(_pair, prefer_literal=True, inline="always")
def _pair_numba(scheme, vb, j, inv_dx):
    if not isinstance(scheme, types.IntegerLiteral):
        return None
    sid = scheme.literal_value
    f = _ONE_SIDED[sid]
    w = _WIDTH[sid]
    if w == 1:

        def impl(scheme, vb, j, inv_dx):
            d1 = (vb[1, j] - vb[0, j]) * inv_dx
            d2 = (vb[2, j] - vb[1, j]) * inv_dx
            return f(d1), f(d2)

    elif w == 2:

        def impl(scheme, vb, j, inv_dx):
            d1 = (vb[1, j] - vb[0, j]) * inv_dx
            d2 = (vb[2, j] - vb[1, j]) * inv_dx
            d3 = (vb[3, j] - vb[2, j]) * inv_dx
            d4 = (vb[4, j] - vb[3, j]) * inv_dx
            return f(d1, d2, d3), f(d4, d3, d2)

    else:

        def impl(scheme, vb, j, inv_dx):
            d1 = (vb[1, j] - vb[0, j]) * inv_dx
            d2 = (vb[2, j] - vb[1, j]) * inv_dx
            d3 = (vb[3, j] - vb[2, j]) * inv_dx
            d4 = (vb[4, j] - vb[3, j]) * inv_dx
            d5 = (vb[5, j] - vb[4, j]) * inv_dx
            d6 = (vb[6, j] - vb[5, j]) * inv_dx
            return f(d1, d2, d3, d4, d5), f(d6, d5, d4, d3, d2)

    return impl


@njit(inline="always", fastmath=_FASTMATH, cache=True)
def _gather_line(u, r0, L, W, vb):
    """vb[k, j] = u at column j + k - W of the row starting at r0 (ghosts beyond both ends)."""
    for k in range(2 * W + 1):
        sh = k - W
        lo = max(0, -sh)
        hi = min(L, L - sh)
        for j in range(lo, hi):
            vb[k, j] = u[r0 + j + sh]
        for j in range(0, lo):  # left ghosts: column j + sh < 0
            vb[k, j] = _ghost(u[r0], u[r0 + 1], -(j + sh))
        for j in range(hi, L):  # right ghosts: column j + sh > L - 1
            vb[k, j] = _ghost(u[r0 + L - 1], u[r0 + L - 2], j + sh - (L - 1))


@njit(inline="always", fastmath=_FASTMATH, cache=True)
def _gather_rows(u, r0, S, i, N, L, W, vb):
    """vb[k, j] = u at index i + k - W along an axis of stride S and length N (row r0, ghosts outside)."""
    for k in range(2 * W + 1):
        e = i + k - W
        if e >= 0 and e < N:
            off = r0 + (e - i) * S
            for j in range(L):
                vb[k, j] = u[off + j]
        elif e < 0:
            b0 = r0 - i * S
            for j in range(L):
                vb[k, j] = _ghost(u[b0 + j], u[b0 + S + j], -e)
        else:
            b0 = r0 + (N - 1 - i) * S
            for j in range(L):
                vb[k, j] = _ghost(u[b0 + j], u[b0 - S + j], e - (N - 1))


@njit(parallel=True, fastmath=_FASTMATH, cache=True)
def rk_stage(u, base, out, field, dims, strides, inv_dx, alpha_extra, dbox, dball, dt, ca, cb, chk,
             nchunks, width, scheme):
    """out = ca * base + cb * (u + dt * min(0, LF rate of u)); chk[row] != 0 flags a NaN/Inf in that row.

    u, base, out: flat value arrays (out must not alias u or base). field: flat (n * size,) component-major
    F. dims / strides: grid shape and element strides. inv_dx: 1/dx per axis. alpha_extra: delta_i added to
    |F_i| in alpha_i. dbox: per-axis box half-widths in H (0 for a ball). dball: ball radius (0 for a box).
    scheme: integer id (a literal: each scheme is its own machine code), width: ghost cells of the scheme.
    """
    literally(scheme)
    n = dims.shape[0]
    L = dims[n - 1]
    size = u.shape[0]
    rows = size // L
    per = (rows + nchunks - 1) // nchunks
    zero = u.dtype.type(0.0)
    big = u.dtype.type(np.finfo(u.dtype).max)
    for c in prange(nchunks):
        m_lo = c * per
        m_hi = min(rows, m_lo + per)
        vb = np.empty((2 * width + 1, L), dtype=u.dtype)
        acc = np.empty(L, dtype=u.dtype)
        acc2 = np.empty(L, dtype=u.dtype)
        for m in range(m_lo, m_hi):
            r0 = m * L
            for j in range(L):
                acc[j] = zero
                acc2[j] = zero
            for d in range(n):
                if d == n - 1:
                    _gather_line(u, r0, L, width, vb)
                else:
                    S = strides[d]
                    i = (r0 // S) % dims[d]
                    _gather_rows(u, r0, S, i, dims[d], L, width, vb)
                idx = d * size + r0
                ivd = inv_dx[d]
                ae = alpha_extra[d]
                db = dbox[d]
                for j in range(L):
                    pm, pp = _pair(scheme, vb, j, ivd)
                    f = field[idx + j]
                    lin, pbar = _lf(f, abs(f) + ae, pm, pp)
                    # box: db = delta_d, dball = 0;  ball: db = 0, dball = delta (branch-free).
                    acc[j] += lin - db * abs(pbar)
                    acc2[j] += pbar * pbar
            bad = 0
            for j in range(L):
                r = acc[j] - dball * math.sqrt(acc2[j])
                v = ca * base[r0 + j] + cb * (u[r0 + j] + dt * (r if r < zero else zero))
                out[r0 + j] = v
                # |x| <= max finite is False for NaN and +-Inf (kept: fastmath here assumes no nnan/ninf)
                bad += 0 if (abs(r) <= big and abs(v) <= big) else 1
            if bad > 0:  # rare path; counts add up over the stages of a step (the caller raises on any)
                chk[m, 0] += bad
                for j in range(L):
                    r = acc[j] - dball * math.sqrt(acc2[j])
                    if not (abs(r) <= big and abs(out[r0 + j]) <= big):
                        chk[m, 1] = j
                        break


def stage_arrays(shape, dtype):
    """Integer metadata arrays the kernel needs: (dims, element strides) of a C-ordered grid array."""
    dims = np.asarray(shape, dtype=np.int64)
    strides = np.ones(len(shape), dtype=np.int64)
    for k in range(len(shape) - 2, -1, -1):
        strides[k] = strides[k + 1] * dims[k + 1]
    return dims, strides


_ENTRY: dict = {}


def stage_function(scheme_id: int, dtype):
    """The compiled :func:`rk_stage` for one (scheme, dtype), as a direct entry point.

    The scheme is a numba literal; going through the dispatcher would re-run its literal
    resolution (slow) on every call, so the specialised machine code is looked up once and called directly.
    """
    key = (int(scheme_id), np.dtype(dtype).name)
    fn = _ENTRY.get(key)
    if fn is not None:
        return fn
    tp = np.dtype(dtype).type
    dims, strides = stage_arrays((3, 3), dtype)
    u = np.zeros(9, dtype=dtype)
    vec = np.zeros(2, dtype=dtype)
    rk_stage(u, u, np.zeros(9, dtype=dtype), np.zeros(18, dtype=dtype), dims, strides, vec, vec, vec, tp(0),
             tp(0), tp(0), tp(1), np.zeros((3, 2), dtype=np.int64), 1, _WIDTH[key[0]], key[0])
    for sig, cres in rk_stage.overloads.items():
        lit = sig[-1]
        if (
            isinstance(lit, types.IntegerLiteral)
            and lit.literal_value == key[0]
            and sig[0].dtype == numpy_support.from_dtype(np.dtype(dtype))
        ):
            _ENTRY[key] = cres.entry_point
            return cres.entry_point
    raise RuntimeError(f"no compiled rk_stage for {key}")  # pragma: no cover
