"""Fused numba kernels for the tube PDE on the CPU: the whole time loop in compiled code.

Every Runge-Kutta stage computes, for every grid node s (see ``verifier.levelset.hamiltonian``),

    rate(s) = min{0, sum_i [F_i p_bar_i + alpha_i (p+_i - p-_i)/2] - dist(p_bar)},
    dist(p) = sum_i delta_i |p_i| (box)  or  delta |p| (ball),       alpha_i = |F_i| + delta_i,
    out(s)  = a * base(s) + b * (u(s) + dt * rate(s))                (one Shu-Osher RK stage),

in a single pass over the grid: by one thread, or by a team of threads over shares of the rows that wait
for each other after every stage (verifier.levelset._thread_team); both give bitwise equal results.
Arrays are flat (C order); a grid "row" is a line along the last, contiguous axis, and every loop below
runs along a row, so all memory access is unit-stride (vectorised) whatever the axis:

* last axis: the row is copied once into a padded line buffer ``P`` with W ghost values per side; the
  stencil values of column j are ``P[j .. j + 2W]``;
* any other axis d (stride S): for an interior row (index i along d with W <= i < N - W) the stencil
  values are the whole rows ``u[r0 + (k - W) S + j]``, read in place; only for the W boundary rows at
  each end are the 2W + 1 rows, with ghost rows, gathered into a small buffer ``vb`` first;
* the stencil loop forms the 2W divided differences, the upwind pair (p-, p+) and accumulates the LF
  terms into the row buffers ``acc`` (and |p_bar|^2 into ``acc2``); a last loop applies min{0, .}, the RK
  combination and a finiteness check (``chk[row, 0]`` counts the nodes whose rate or new value is NaN or
  Inf, ``chk[row, 1]`` is the first such column).

Ghost values follow ``verifier.levelset.boundary.ghost_value`` (extrapolate away from zero). Box and
ball share one code path (box: dball = 0; ball: dbox = 0). The scheme is a compile-time constant (the
helpers of each scheme are chosen in Python and inlined), so each scheme is its own specialised, cached
machine code.
fastmath is on except for the no-NaN/no-Inf assumptions, which the finiteness check needs, and
re-association (see ``_FASTMATH``);
error_model="numpy" removes Python's division-by-zero test, which would otherwise keep LLVM from
vectorising the stencil loop. The time loop itself (:func:`_run`) is compiled too: no Python runs between
stages within a segment of steps, and nothing is allocated inside it.

Variants (see ``VARIANTS``): one field with a constant box or ball ("const"), one field
with a per-node box ("node"), and a stack of K candidate fields with the control maximising ("max") or
minimising ("min") p_bar . F_k (verifier.levelset.hamiltonian). On a periodic axis the ghost values
are the nodes from the other end of the axis.

Compilation is lazy and compiles only what a solve uses, in two kinds of dispatcher, each cached on
disk: the rows kernel of a (scheme, variant, dimension) (:func:`_rows`: ``_make_rows`` ->
``_make_axis_terms`` / ``_make_pair``, or ``_make_fused_rows`` -> ``_make_columns``, their helpers
inlined) and the time loop (:func:`_run`). The time loop takes the rows kernel (and libc's sched_yield,
for its barrier) as first-class functions and calls them through their addresses (see ``_TIME_LOOP``),
so one time loop
serves every scheme, variant and dimension, serial or in threads, and the rows are compiled once, in their
own module. Each is compiled (or loaded from the cache) on its first call, for that call's dtype only
(:func:`run_steps`).
The choices are made in Python rather than by numba literals and ``@overload(inline=
"always")`` dispatch, which compiled every inlined implementation on its own (lowering included) before
inlining a copy of it; with plain ``njit(inline="always")`` helpers and the variant a closure constant
(its branches are constant-folded) the first compile of a kernel takes about a third of the time, with
bitwise the same results. The cache (``verifier.levelset._numba_cache``) is invalidated when
any kernel source file changes (this file, the schemes, boundary.py, hamiltonian.py, _numba_compat.py),
not only this one as numba's own cache=True would.
"""

from __future__ import annotations

import math

import numpy as np
from numba import from_dtype, njit, typeof, types

from verifier.levelset._numba_cache import use_kernel_cache
from verifier.levelset._thread_team import YIELD, YIELD_SIGNATURE, barrier_state, run_team, team_wait
from verifier.levelset.boundary import ghost_value
from verifier.levelset.hamiltonian import lf_axis_terms, lf_dissipation
from verifier.levelset.schemes import SCHEME_IDS, SCHEMES

__all__ = ["run_steps", "kernel", "stage_arrays", "scratch_arrays", "problem_tuple", "VARIANTS"]

# No "reassoc": re-association is the one fast-math licence that LLVM applies differently in the serial
# and the parallel (and in vectorised and scalar) loops of the same source, so without it both paths give
# bitwise equal results (checked in tests/test_solver.py). "contract" (a*b+c fused) and "arcp" are local
# rewrites of one expression, the same in any loop form.
_FASTMATH = {"nsz", "arcp", "contract", "afn"}

# error_model="numpy": x / 0 gives inf instead of raising, so no divisor test blocks vectorisation.
# cache=False: the time loops get the kernel-sources cache instead (use_kernel_cache), the rows kernel
# they call included; the inline="always" helpers are inlined into the dispatchers.
_JIT = dict(fastmath=_FASTMATH, error_model="numpy", cache=False)
_ghost = njit(inline="always", **_JIT)(ghost_value)
_lf = njit(inline="always", **_JIT)(lf_axis_terms)
_lfd = njit(inline="always", **_JIT)(lf_dissipation)
_ONE_SIDED = {SCHEME_IDS[name]: njit(inline="always", **_JIT)(m.one_sided) for name, m in SCHEMES.items()}
_WIDTH = {SCHEME_IDS[name]: m.WIDTH for name, m in SCHEMES.items()}
SCHEME_NAMES = {i: name for name, i in SCHEME_IDS.items()}


def _make_pair(sid: int):
    """(p-, p+) from the stencil values src[b + k * ks], k = 0..2W, for scheme ``sid`` (an inlined helper)."""
    f = _ONE_SIDED[sid]
    w = _WIDTH[sid]
    # d_k = (v_k - v_{k-1}) / dx are D_{i-W+1} .. D_{i+W}; p- from the first 2W-1, p+ from the last, mirrored.
    if w == 1:

        def pair(src, b, ks, inv_dx):
            b1 = b + ks
            v0, v1, v2 = src[b], src[b1], src[b1 + ks]
            return f((v1 - v0) * inv_dx), f((v2 - v1) * inv_dx)

    elif w == 2:

        def pair(src, b, ks, inv_dx):
            b1 = b + ks
            b2 = b1 + ks
            b3 = b2 + ks
            v0, v1, v2, v3, v4 = src[b], src[b1], src[b2], src[b3], src[b3 + ks]
            d1 = (v1 - v0) * inv_dx
            d2 = (v2 - v1) * inv_dx
            d3 = (v3 - v2) * inv_dx
            d4 = (v4 - v3) * inv_dx
            return f(d1, d2, d3), f(d4, d3, d2)

    else:

        def pair(src, b, ks, inv_dx):
            b1 = b + ks
            b2 = b1 + ks
            b3 = b2 + ks
            b4 = b3 + ks
            b5 = b4 + ks
            v0, v1, v2, v3 = src[b], src[b1], src[b2], src[b3]
            v4, v5, v6 = src[b4], src[b5], src[b5 + ks]
            d1 = (v1 - v0) * inv_dx
            d2 = (v2 - v1) * inv_dx
            d3 = (v3 - v2) * inv_dx
            d4 = (v4 - v3) * inv_dx
            d5 = (v5 - v4) * inv_dx
            d6 = (v6 - v5) * inv_dx
            return f(d1, d2, d3, d4, d5), f(d6, d5, d4, d3, d2)

    return njit(inline="always", **_JIT)(pair)


# Hamiltonian variants (each its own machine code; see verifier.hamiltonian):
#   0 "const": one field, a constant box (db) or ball;  1 "node": one field, a per-node box (dnode);
#   2 "max" / 3 "min": a stack of K fields, the control maximising / minimising p_bar . F_k.
#   4 "ball": one field, a constant ball (the fused kernels only; the per-axis ones take it as "const").
VARIANTS = {"const": 0, "node": 1, "max": 2, "min": 3, "ball": 4}
# Dimensions with fused kernels (every axis in one column loop; see _make_fused_rows).
FUSED_DIMS = (2, 3)
_VARIANT_NAMES = {i: name for name, i in VARIANTS.items()}


def _make_half_widths(variant: int):
    """(alpha extra, half-width in H) at flat node-axis index i: (ae, db) or, "node", (dnode[i], dnode[i])."""
    if variant == 1:

        def half_widths(ae, db, dnode, i):
            d = dnode[i]
            return d, d

    else:

        def half_widths(ae, db, dnode, i):
            return ae, db

    return njit(inline="always", **_JIT)(half_widths)


def _make_axis_terms(variant: int, pair):
    """One axis's LF terms over a row's columns j (an inlined helper).

    The stencil values of column j are src[b0 + j + k ks], k = 0..2W; fidx is the flat offset of the row's
    first node in a per-axis array (axis d: d * size + r0).
    """
    if variant <= 1:
        half_widths = _make_half_widths(variant)

        # acc += F p_bar + alpha (p+ - p-)/2 - d |p_bar|, alpha = |F| + a;  acc2 += p_bar^2, with the
        # constant (a, d) = (ae, db) ("const") or the node's own half-width a = d = delta(s) ("node").
        def axis_terms(src, b0, ks, L, acc, acc2, pb, field, fidx, inv_dx, ae, db, dnode, alpha, hd):
            # Unsigned indices: numba then skips the negative-index wraparound select, which would block
            # vectorisation of this loop.
            bu = np.uint64(b0)
            ku = np.uint64(ks)
            for j in range(L):
                pm, pp = pair(src, bu + np.uint64(j), ku, inv_dx)
                f = field[fidx + j]
                a, d = half_widths(ae, db, dnode, fidx + j)
                lin, pbar = _lf(f, abs(f) + a, pm, pp)
                acc[j] += lin - d * abs(pbar)
                acc2[j] += pbar * pbar

    else:
        # Control stack: acc += alpha(s) (p+ - p-)/2 - hd(s) |p_bar| with alpha = max_k |F_k| + delta(s) and
        # hd = +delta(s) ("max") or -delta(s) ("min"); p_bar kept in pb for the p_bar . F_k terms.
        def axis_terms(src, b0, ks, L, acc, acc2, pb, field, fidx, inv_dx, ae, db, dnode, alpha, hd):
            bu = np.uint64(b0)
            ku = np.uint64(ks)
            for j in range(L):
                pm, pp = pair(src, bu + np.uint64(j), ku, inv_dx)
                diss, pbar = _lfd(alpha[fidx + j], pm, pp)
                acc[j] += diss - hd[fidx + j] * abs(pbar)
                pb[j] = pbar
            # (p_bar^2 is added by the caller: one more stored array here would exceed the number of
            # run-time alias checks LLVM's vectoriser accepts, and this loop would stay scalar)

    return njit(inline="always", **_JIT)(axis_terms)


@njit(inline="always", **_JIT)
def _gather_rows(u, r0, S, i, N, L, W, vb, per, o0):
    """vb[o0 + k * L + j] = u at index i + k - W along an axis of stride S, length N (ghost rows outside; on
    a periodic axis, ``per`` != 0, the rows from the other end)."""
    for k in range(2 * W + 1):
        e = i + k - W
        o = o0 + k * L
        if per != 0 and (e < 0 or e >= N):
            e = e + N if e < 0 else e - N
        if e >= 0 and e < N:
            off = r0 + (e - i) * S
            for j in range(L):
                vb[o + j] = u[off + j]
        elif e < 0:
            b0 = r0 - i * S
            for j in range(L):
                vb[o + j] = _ghost(u[b0 + j], u[b0 + S + j], -e)
        else:
            b0 = r0 + (N - 1 - i) * S
            for j in range(L):
                vb[o + j] = _ghost(u[b0 + j], u[b0 - S + j], e - (N - 1))


@njit(inline="always", **_JIT)
def _pad_row(u, r0, L, W, P, per):
    """P[W + j] = u[r0 + j], j < L, with W ghost values per side (wrapped around when ``per`` != 0)."""
    for j in range(L):
        P[W + j] = u[r0 + j]
    if per != 0:
        for g in range(1, W + 1):
            P[W - g] = u[r0 + L - g]
            P[W + L - 1 + g] = u[r0 + g - 1]
    else:
        for g in range(1, W + 1):
            P[W - g] = _ghost(u[r0], u[r0 + 1], g)
            P[W + L - 1 + g] = _ghost(u[r0 + L - 1], u[r0 + L - 2], g)


def _make_rows(sid: int, variant: int):
    """One RK stage on the rows m_lo..m_hi-1 for scheme ``sid`` and ``variant`` (see the module docstring;
    the per-axis rows kernel of :func:`_rows`). ``variant`` is a constant of the closure: numba prunes the
    other variants' branches before typing."""
    axis_terms = _make_axis_terms(variant, _make_pair(sid))

    def rows(m_lo, m_hi, u, base, out, prob, dt, ca, cb, chk, scratch, c, W):
        field, dims, strides, inv_dx, ae, db, dball, periodic, dnode, alpha, hd, nf, big = prob
        vb, P, acc, acc2 = scratch[0][c], scratch[1][c], scratch[2][c], scratch[3][c]
        pb, acck = scratch[4][c], scratch[5][c]
        n = dims.shape[0]
        L = dims[n - 1]
        size = u.shape[0]
        zero = u.dtype.type(0.0)
        for m in range(m_lo, m_hi):
            r0 = m * L
            for j in range(L):
                acc[j] = zero
                acc2[j] = zero
            if variant >= 2:
                for j in range(nf * L):
                    acck[j] = zero
            for d in range(n):
                if d == n - 1:
                    # Last (contiguous) axis: padded copy of the row, stencil values P[j .. j + 2W].
                    _pad_row(u, r0, L, W, P, periodic[d])
                    src, b0, ks = P, 0, 1
                else:
                    # Other axes: the neighbour rows at stride S, read in place for interior rows.
                    S = strides[d]
                    N = dims[d]
                    i = (r0 // S) % N
                    if i >= W and i < N - W:
                        src, b0, ks = u, r0 - W * S, S
                    else:
                        _gather_rows(u, r0, S, i, N, L, W, vb, periodic[d], 0)
                        src, b0, ks = vb, 0, L
                axis_terms(src, b0, ks, L, acc, acc2, pb, field, d * size + r0, inv_dx[d], ae[d], db[d],
                           dnode, alpha, hd)
                if variant >= 2:
                    # |p_bar|^2, and p_bar_d F_k,d for every candidate k (field k, axis d at (k n + d) size).
                    for j in range(L):
                        acc2[j] += pb[j] * pb[j]
                    for k in range(nf):
                        fk = (k * n + d) * size + r0
                        ok = k * L
                        for j in range(L):
                            acck[ok + j] += field[fk + j] * pb[j]
            if variant >= 2:
                # H = max_k (min_k) p_bar . F_k + the disturbance and dissipation terms already in acc.
                for j in range(L):
                    best = acck[j]
                    for k in range(1, nf):
                        x = acck[k * L + j]
                        if variant == 3:
                            best = x if x < best else best
                        else:
                            best = x if x > best else best
                    acc[j] += best
            # min{0, .}, the RK combination, the finiteness check.
            bad = 0
            for j in range(L):
                r = acc[j] - dball * math.sqrt(acc2[j])
                v = ca * base[r0 + j] + cb * (u[r0 + j] + dt * (r if r < zero else zero))
                out[r0 + j] = v
                # |x| <= max finite is False for NaN and +-Inf (kept: fastmath here does not assume nnan/ninf)
                bad += 0 if (abs(r) <= big and abs(v) <= big) else 1
            if bad > 0:  # rare path; counts add up over the stages of a step (the caller stops on any)
                chk[m, 0] += bad
                for j in range(L):
                    r = acc[j] - dball * math.sqrt(acc2[j])
                    if not (abs(r) <= big and abs(out[r0 + j]) <= big):
                        chk[m, 1] = j
                        break

    return njit(**_JIT)(rows)


# ------------------------------------------------------------------------------------- fused 2-D / 3-D rows
# One box (or ball) disturbance, constant or per node, on a 2-D or 3-D grid: every axis of a node in ONE
# loop over the row's columns, the rate, the tube min{0, .}, the RK combination and the finiteness check in
# the same iteration. Nothing goes through row buffers (no acc / acc2 passes): per node the loop reads its
# stencil values, the n field components (and half-widths), base and u once, and writes out once. All
# indices are unsigned, so every load is a plain vector load (a signed index makes numba emit the
# negative-index wraparound select per lane, which LLVM turns into 8 scalar loads per vector).
def _make_axis(sid: int, variant: int):
    """One axis's term of the rate at one node (an inlined helper):

        t = F p_bar + alpha (p+ - p-)/2 - d |p_bar|,   alpha = |F| + a,   returns (t, p_bar),

    with (a, d) = (ae, db) ("const", "ball") or the node's own half-width a = d = delta(s) ("node"); the
    stencil values are src[b + k ks], k = 0..2W, and fo the node's flat index in the per-axis arrays.
    """
    pair = _make_pair(sid)
    half_widths = _make_half_widths(variant)

    def axis(src, b, ks, inv_dx, field, dnode, fo, ae, db):
        pm, pp = pair(src, b, ks, inv_dx)
        f = field[fo]
        a, d = half_widths(ae, db, dnode, fo)
        lin, pbar = _lf(f, abs(f) + a, pm, pp)
        return lin - d * abs(pbar), pbar

    return njit(inline="always", **_JIT)(axis)


def _make_update(ball: bool):
    """The tube rate and the RK combination at one node (an inlined helper):

        r = h - dball |p_bar|  (ball; h alone for a box),   v = ca base + cb (u + dt min{0, r}),

    returned as v + 0 r: bitwise v (up to the sign of a zero) when r is finite, NaN when r is NaN or +-Inf,
    so one finiteness test of the stored value covers the rate too (0 r is not folded: fastmath here does
    not assume nnan/ninf).
    """
    if ball:

        def update(h, s2, dball, b, x, ca, cb, dt, zero):
            r = h - dball * math.sqrt(s2)
            return ca * b + cb * (x + dt * (r if r < zero else zero)) + zero * r

    else:

        def update(h, s2, dball, b, x, ca, cb, dt, zero):
            return ca * b + cb * (x + dt * (h if h < zero else zero)) + zero * h

    return njit(inline="always", **_JIT)(update)


@njit(inline="always", **_JIT)
def _flag_row(out, r0, L, chk, m, big):
    """Rare path of a fused row with non-finite stored values (``big``: the largest finite value): count
    them in chk[m, 0] (the counts add up over the stages of a step; the caller stops on any) and note the
    first bad column in chk[m, 1]."""
    first = -1
    for j in range(L):
        if not (abs(out[r0 + j]) <= big):
            chk[m, 0] += 1
            if first < 0:
                first = j
    chk[m, 1] = first


def _make_fused_rows(sid: int, variant: int, ndim: int):
    """One RK stage on the rows m_lo..m_hi-1 of a 2-D or 3-D grid (the fused rows kernel of :func:`_rows`;
    ``variant`` "const", "ball" or "node").

    Rows run along the last axis (contiguous); axis d < n - 1 reads the neighbour rows in place at stride
    S_d for interior rows and from the gathered rows vb[o_d + k L + j] (ghost rows) near its ends; the last
    axis reads the padded row P. The column loops of a row are :func:`_make_columns`'s. A non-finite rate
    makes the stored value NaN (see :func:`_make_update`), so the finiteness check and the rare path
    (:func:`_flag_row`) look at the stored values only.
    """
    columns = _make_columns(sid, variant, ndim)

    if ndim == 2:

        def rows(m_lo, m_hi, u, base, out, prob, dt, ca, cb, chk, scratch, c, W):
            field, dims, strides, inv_dx, ae, db, dball, periodic, dnode, alpha, hd, nf, big = prob
            vb, P, acc, acc2 = scratch[0][c], scratch[1][c], scratch[2][c], scratch[3][c]
            N0, L = dims[0], dims[1]
            size = u.shape[0]
            for m in range(m_lo, m_hi):
                r0 = m * L
                _pad_row(u, r0, L, W, P, periodic[1])
                if m >= W and m < N0 - W:
                    s0, b0 = u, r0 - W * L
                else:
                    _gather_rows(u, r0, L, m, N0, L, W, vb, periodic[0], 0)
                    s0, b0 = vb, 0
                ok = columns(L, s0, np.uint64(b0), np.uint64(L), s0, np.uint64(0), np.uint64(0), P, field,
                              dnode, np.uint64(r0), size, inv_dx, ae, db, dball, base, u, out, acc, acc2, ca,
                              cb, dt, big)
                if not ok:
                    _flag_row(out, r0, L, chk, m, big)

        return njit(**_JIT)(rows)

    def rows3(m_lo, m_hi, u, base, out, prob, dt, ca, cb, chk, scratch, c, W):
        field, dims, strides, inv_dx, ae, db, dball, periodic, dnode, alpha, hd, nf, big = prob
        vb, P, acc, acc2 = scratch[0][c], scratch[1][c], scratch[2][c], scratch[3][c]
        N0, N1, L = dims[0], dims[1], dims[2]
        plane = N1 * L
        wl = (2 * W + 1) * L  # the second axis's gathered rows start at vb[wl]
        size = u.shape[0]
        for m in range(m_lo, m_hi):
            r0 = m * L
            i0 = m // N1
            i1 = m - i0 * N1
            _pad_row(u, r0, L, W, P, periodic[2])
            if i0 >= W and i0 < N0 - W:
                s0, b0, k0 = u, r0 - W * plane, plane
            else:
                _gather_rows(u, r0, plane, i0, N0, L, W, vb, periodic[0], 0)
                s0, b0, k0 = vb, 0, L
            if i1 >= W and i1 < N1 - W:
                s1, b1 = u, r0 - W * L
            else:
                _gather_rows(u, r0, L, i1, N1, L, W, vb, periodic[1], wl)
                s1, b1 = vb, wl
            ok = columns(L, s0, np.uint64(b0), np.uint64(k0), s1, np.uint64(b1), np.uint64(L), P, field,
                         dnode, np.uint64(r0), size, inv_dx, ae, db, dball, base, u, out, acc, acc2, ca, cb,
                         dt, big)
            if not ok:
                _flag_row(out, r0, L, chk, m, big)

    return njit(**_JIT)(rows3)


# Schemes whose column loop takes every axis at once (FUSE_AXES); the others run one loop per axis. With
# all axes of a wide stencil in one loop body LLVM vectorises it at half the width (4 lanes instead of 8:
# too many live values), which costs more than the row buffers save; first order is the other way round.
FUSE_AXES = ("first",)


def _make_columns(sid: int, variant: int, ndim: int):
    """The column loops of one row (an inlined helper): returns False if a stored value is not finite.

    Per node j (stencil sources (s_d, b_d, k_d) for the axes d < n - 1, the padded row P for the last; fo =
    d size + r0 + j the node's index in the per-axis arrays):

        h = sum_d t_d,  s2 = sum_d p_bar_d^2 (ball),  out[r0 + j] = update(h, s2)  (_make_axis, _make_update),

    the sum taken in axis order, in one loop over the columns (FUSE_AXES, a box) or in one loop per axis
    with the partial sums in the row buffers acc (and acc2 for a ball, from 0) and a last loop for the
    update: the same operations in the same order (0 + t_0 = t_0), so both give bitwise the same values.
    It is over 100 lines because it holds both loop forms side by side, over the same inlined helpers.
    """
    axis = _make_axis(sid, variant)
    ball = variant == VARIANTS["ball"]
    update = _make_update(ball)
    one = np.uint64(1)

    # A ball's s2 = q0^2 + q1^2 (+ q2^2) in one expression leaves LLVM's "contract" free to fuse either
    # product into the add (fma(q0, q0, q1^2) or fma(q1, q1, q0^2)), while the per-axis sum acc2 += q^2 has
    # one choice; a ball therefore takes the per-axis loops, which give bitwise the per-axis kernels' values.
    if SCHEME_NAMES[sid] in FUSE_AXES and not ball:
        if ndim == 2:

            def rate(ju, s0, b0, k0, s1, b1, k1, P, field, dnode, f0, f1, f2, ix, ae, db):
                t0, q0 = axis(s0, b0 + ju, k0, ix[0], field, dnode, f0 + ju, ae[0], db[0])
                t1, q1 = axis(P, ju, one, ix[1], field, dnode, f1 + ju, ae[1], db[1])
                return t0 + t1, q0 * q0 + q1 * q1

        else:

            def rate(ju, s0, b0, k0, s1, b1, k1, P, field, dnode, f0, f1, f2, ix, ae, db):
                t0, q0 = axis(s0, b0 + ju, k0, ix[0], field, dnode, f0 + ju, ae[0], db[0])
                t1, q1 = axis(s1, b1 + ju, k1, ix[1], field, dnode, f1 + ju, ae[1], db[1])
                t2, q2 = axis(P, ju, one, ix[2], field, dnode, f2 + ju, ae[2], db[2])
                return t0 + t1 + t2, q0 * q0 + q1 * q1 + q2 * q2

        rate = njit(inline="always", **_JIT)(rate)

        def columns(L, s0, b0, k0, s1, b1, k1, P, field, dnode, ru, size, inv_dx, ae, db, dball, base, u, out,
                    acc, acc2, ca, cb, dt, big):
            zero = u.dtype.type(0.0)
            ix = (inv_dx[0], inv_dx[1], inv_dx[ndim - 1])
            aes = (ae[0], ae[1], ae[ndim - 1])
            dbs = (db[0], db[1], db[ndim - 1])
            f1 = ru + np.uint64(size)
            f2 = f1 + np.uint64(size)
            ok = True
            for j in range(L):
                ju = np.uint64(j)
                h, s2 = rate(ju, s0, b0, k0, s1, b1, k1, P, field, dnode, ru, f1, f2, ix, aes, dbs)
                v = update(h, s2, dball, base[ru + ju], u[ru + ju], ca, cb, dt, zero)
                out[ru + ju] = v
                # |v| <= max finite is False for NaN and +-Inf (fastmath here does not assume nnan/ninf); a
                # boolean "and" keeps the loop 8 lanes wide (an int64 count would make it 4: LLVM sizes the
                # vectors by the widest type in the loop)
                ok = ok & (abs(v) <= big)
            return ok

        return njit(inline="always", **_JIT)(columns)

    if ball:

        def clear(acc, acc2, j, zero):
            acc[j] = zero
            acc2[j] = zero

        def add(acc, acc2, j, t, q):
            acc[j] += t
            acc2[j] += q * q

        def total(acc, acc2, j):
            return acc[j], acc2[j]

    else:

        def clear(acc, acc2, j, zero):
            acc[j] = zero

        def add(acc, acc2, j, t, q):
            acc[j] += t

        def total(acc, acc2, j):
            return acc[j], acc[j]

    clear, add, total = (njit(inline="always", **_JIT)(f) for f in (clear, add, total))
    zu = np.uint64(0)

    def columns(L, s0, b0, k0, s1, b1, k1, P, field, dnode, ru, size, inv_dx, ae, db, dball, base, u, out,
                acc, acc2, ca, cb, dt, big):
        zero = u.dtype.type(0.0)
        for j in range(L):
            clear(acc, acc2, np.uint64(j), zero)
        # one loop per axis, at one call site of the stencil (its code is there once)
        for d in range(ndim):
            if d == 0:
                src, b, ks = s0, b0, k0
            elif d == ndim - 1:
                src, b, ks = P, zu, one
            else:
                src, b, ks = s1, b1, k1
            ixd, aed, dbd = inv_dx[d], ae[d], db[d]
            fo = ru + np.uint64(d * size)
            for j in range(L):
                ju = np.uint64(j)
                t, q = axis(src, b + ju, ks, ixd, field, dnode, fo + ju, aed, dbd)
                add(acc, acc2, ju, t, q)
        ok = True
        for j in range(L):
            ju = np.uint64(j)
            h, s2 = total(acc, acc2, ju)
            v = update(h, s2, dball, base[ru + ju], u[ru + ju], ca, cb, dt, zero)
            out[ru + ju] = v
            ok = ok & (abs(v) <= big)
        return ok

    return njit(inline="always", **_JIT)(columns)


_ROWS: dict = {}


def _rows(sid: int, variant: int, ndim: int):
    """The rows kernel of one (scheme, variant, dimension), made on first use: a dispatcher of its own,
    cached on disk, that the time loop calls through its address (see ``_TIME_LOOP``), so it is compiled
    once for every time loop. ``ndim`` is 0 for the per-axis rows, which serve
    any dimension."""
    key = (sid, variant, ndim)
    fn = _ROWS.get(key)
    if fn is None:
        fn = _make_fused_rows(sid, variant, ndim) if is_fused(variant, ndim) else _make_rows(sid, variant)
        dim = f"-{ndim}d" if ndim else ""
        fn = _ROWS[key] = use_kernel_cache(fn, f"rows-{SCHEME_NAMES[sid]}-{_VARIANT_NAMES[variant]}{dim}")
    return fn


def _run(v, u1, u2, prob, times, k0, k1, order, chk, save_flag, saved, scratch, W, part, flags, bar, rows,
         yield_):
    """Steps k0..k1-1 of the schedule ``times`` on this thread's rows; returns (v, u1, u2, failed step or -1).

    Shu-Osher stages U_s = a_s V + b_s (U_{s-1} + dt L(U_{s-1})), U_0 = V (verifier.time_integration):
    order 1 (0, 1); order 2 (0, 1), (1/2, 1/2); order 3 (0, 1), (3/4, 1/4), (1/3, 2/3). U_1 goes to u1,
    U_2 to u2, U_3 to u1 again (U_1 is no longer needed): the output of a stage never aliases its input
    or its base. After step k, ``saved[save_flag[k+1] - 1] = V`` when save_flag[k+1] > 0.

    ``part`` = (lo, hi, c, n): this call computes the grid rows lo..hi-1 with scratch row c, one of n
    threads running this loop at once over disjoint rows (verifier.levelset._thread_team); after every
    stage they wait for each other at the barrier ``bar`` (``team_wait``; ``yield_`` is libc's
    sched_yield), so a stage reads only finished values (n = 1: no waits). A row's non-finite values are
    counted in ``chk`` by its thread; each thread posts whether its rows failed in ``flags[k % 2, c]``
    before the step's last wait and reads every thread's after it, so all stop at the same step (two
    slots: a thread may post step k + 1's before another has read step k's, but not step k + 2's, which is
    after another wait). ``rows`` is the rows kernel (:func:`_rows`).
    """
    tp = v.dtype.type
    lo, hi, c, n = part[0], part[1], part[2], part[3]
    dims = prob[1]
    L = dims[dims.shape[0] - 1]
    for k in range(k0, k1):
        h = tp(times[k + 1] - times[k])
        slot = k % 2
        for st in range(order):
            if st == 0:
                src, dst, ca, cb = v, u1, tp(0.0), tp(1.0)
            elif st == 1:
                src, dst = u1, u2
                ca, cb = (tp(0.5), tp(0.5)) if order == 2 else (tp(0.75), tp(0.25))
            else:
                src, dst, ca, cb = u2, u1, tp(1.0 / 3.0), tp(2.0 / 3.0)
            rows(lo, hi, src, v, dst, prob, h, ca, cb, chk, scratch, c, W)
            if st == order - 1:
                mine = 0
                for m in range(lo, hi):
                    if chk[m, 0] != 0:
                        mine = 1
                        break
                flags[slot, c] = mine
            if n > 1:
                team_wait(bar, n, yield_)
        if order == 2:
            v, u2 = u2, v
        else:
            v, u1 = u1, v
        failed = False
        for t in range(n):
            if flags[slot, t] != 0:
                failed = True
        if failed:
            return v, u1, u2, k
        s = save_flag[k + 1]
        if s > 0:
            # this thread's rows only; an element loop, not a slice assignment: that compiles numba's
            # shape-mismatch error message (string formatting), about 2 s of the first compile
            row = saved[s - 1]
            for j in range(lo * L, hi * L):
                row[j] = v[j]
    return v, u1, u2, -1


# The time loop: one dispatcher, cached on disk, for every scheme, variant and dimension, serial or run by
# a team of threads. It calls the rows kernel (:func:`_rows`) through its address (a first-class
# function): the rows are typed and compiled once, in their own module, and never linked into the loop's,
# where LLVM would optimise them again. nogil: the team's threads run it at once.
_TIME_LOOP = use_kernel_cache(njit(nogil=True, **_JIT)(_run), "time-loop")


def stage_arrays(shape):
    """Integer metadata the kernels need: (dims, element strides) of a C-ordered grid array."""
    dims = np.asarray(shape, dtype=np.int64)
    strides = np.ones(len(shape), dtype=np.int64)
    for k in range(len(shape) - 2, -1, -1):
        strides[k] = strides[k + 1] * dims[k + 1]
    return dims, strides


def is_fused(variant: int, ndim: int) -> bool:
    """Whether (variant, ndim) runs on the fused kernels: a box or ball, constant or per node, 2-D or 3-D."""
    return variant in (VARIANTS["const"], VARIANTS["node"], VARIANTS["ball"]) and ndim in FUSED_DIMS


_LINE = 64  # bytes in a cache line


def _scratch(nchunks: int, length: int, dtype) -> np.ndarray:
    """(nchunks, >= length) zeros whose rows share no cache line (a row is padded by at least one line):
    the threads of a team each write their own row all the time, and two rows in one cache line would
    make each thread's writes evict the other's copy (false sharing)."""
    if length == 0 or nchunks == 1:
        return np.zeros((nchunks, length), dtype=dtype)
    per_line = max(1, _LINE // np.dtype(dtype).itemsize)
    return np.zeros((nchunks, (-(-length // per_line) + 1) * per_line), dtype=dtype)


def scratch_arrays(shape, width: int, nchunks: int, dtype, nfields: int = 0, variant: int = 0):
    """Per-chunk scratch rows, each (nchunks, .), one chunk per thread (rows padded apart, :func:`_scratch`).

    Fused kernels (:func:`is_fused`): vb ((n - 1)(2W+1) L, the gathered rows of every axis but the last),
    P (L + 2W), acc (L) and acc2 (L for a ball, else empty). Per-axis kernels: vb ((2W+1) L), P (L + 2W),
    acc (L), acc2 (L), and for a control stack of ``nfields`` candidates pb (L) and acck (nfields L) (empty
    otherwise).
    """
    L = int(shape[-1])
    if is_fused(variant, len(shape)):
        lengths = ((len(shape) - 1) * (2 * width + 1) * L, L + 2 * width, L,
                   L if variant == VARIANTS["ball"] else 0)
    else:
        extra = L if nfields > 0 else 0
        lengths = ((2 * width + 1) * L, L + 2 * width, L, L, extra, nfields * extra)
    return tuple(_scratch(nchunks, n, dtype) for n in lengths)


def problem_tuple(field, dims, strides, inv_dx, ae, db, dball, periodic, dnode, alpha, hd, nfields):
    """The kernels' problem tuple, every array in the solve dtype (integer metadata in int64).

    field: flat (K n size) fields, candidate k and axis d at (k n + d) size; ae, db: per-axis alpha extra
    and box half-width ("const"); dball: the ball radius (negated for "min"); periodic: (n,) 0/1;
    dnode: flat (n size) per-node half-widths ("node"); alpha, hd: flat (n size) LF rates and signed
    half-widths (control stacks). Arrays a variant does not use are empty. The last item is the dtype's
    largest finite value, for the kernels' finiteness checks (numba's np.finfo would be compiled for them).
    """
    tp = field.dtype.type
    per = np.asarray(periodic, dtype=np.int64)
    return (field, dims, strides, inv_dx, ae, db, tp(dball), per, dnode, alpha, hd, np.int64(nfields),
            tp(np.finfo(field.dtype).max))


def kernel(scheme_name: str, variant: int, ndim: int = 0):
    """The rows kernel dispatcher for one (scheme, variant) on an ``ndim``-D grid.

    Nothing is compiled here: :func:`run_steps` compiles it (or loads it from the on-disk cache) for the
    types of its first call only. The fused rows kernels are per dimension; the per-axis ones serve every
    dimension (and take "ball" as "const").
    """
    variant = int(variant)
    if is_fused(variant, ndim):
        return _rows(SCHEME_IDS[scheme_name], variant, int(ndim))
    v = VARIANTS["const"] if variant == VARIANTS["ball"] else variant
    return _rows(SCHEME_IDS[scheme_name], v, 0)


# argument types -> the compiled time loop's entry point
_ENTRIES: dict = {}


def _entry(args: tuple):
    """The time loop compiled for ``args`` (its arguments but the rows and sched_yield), with the rows
    kernel and sched_yield typed as the first-class functions it calls:

        rows(m_lo, m_hi, u, base, out, prob, dt, ca, cb, chk, scratch, c, W) -> None,
        sched_yield() -> int32,

    u, base, out arrays like V, dt, ca, cb scalars of V's dtype, the indices int64. An explicit signature:
    the time loop called with the rows dispatcher itself would type it as a direct callee and link it
    in."""
    tys = tuple(typeof(a) for a in args)
    fn = _ENTRIES.get(tys)
    if fn is None:
        v, prob, chk, scratch = tys[0], tys[3], tys[8], tys[11]
        real = from_dtype(args[0].dtype)
        rows_t = types.FunctionType(types.none(types.int64, types.int64, v, v, v, prob, real, real, real,
                                               chk, scratch, types.int64, types.int64))
        sig = (*tys, rows_t, types.FunctionType(YIELD_SIGNATURE))
        _TIME_LOOP.compile(sig)
        fn = _ENTRIES[tys] = _TIME_LOOP.overloads[sig].entry_point
    return fn


def run_steps(scheme_name, v, u1, u2, prob, times, k0, k1, order, chk, save_flag, saved, scratch, threads=1,
              variant=0, ndim=0):
    """Advance V over steps k0..k1-1 (see :func:`_run`; ``prob`` from :func:`problem_tuple`, ``scratch``
    from :func:`scratch_arrays` for the same variant and grid, one scratch row per thread); returns
    (v, u1, u2, failed step or -1). ``threads`` > 1 runs the loop in that many threads over equal shares of
    the rows (verifier.levelset._thread_team), with bitwise the values of one."""
    rows = kernel(scheme_name, variant, ndim)
    L = int(prob[1][-1])
    nrows = v.shape[0] // L
    n = max(1, min(int(threads), nrows))
    flags = np.zeros((2, n), dtype=np.int64)
    base = (v, u1, u2, prob, times, int(k0), int(k1), int(order), chk, save_flag, saved, tuple(scratch),
            _WIDTH[SCHEME_IDS[scheme_name]])
    per = -(-nrows // n)
    parts = [np.array([c * per, min(nrows, (c + 1) * per), c, n], dtype=np.int64) for c in range(n)]
    bar = barrier_state()
    fn = _entry((*base, parts[0], flags, bar))
    return run_team(lambda c: fn(*base, parts[c], flags, bar, rows, YIELD), n)
