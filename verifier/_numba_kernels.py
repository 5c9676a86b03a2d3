"""Fused numba kernels for the tube PDE on the CPU: the whole time loop in compiled code.

Every Runge-Kutta stage computes, for every grid node s (see ``verifier.hamiltonian``),

    rate(s) = min{0, sum_i [F_i p_bar_i + alpha_i (p+_i - p-_i)/2] - dist(p_bar)},
    dist(p) = sum_i delta_i |p_i| (box)  or  delta |p| (ball),       alpha_i = |F_i| + delta_i,
    out(s)  = a * base(s) + b * (u(s) + dt * rate(s))                (one Shu-Osher RK stage),

in a single pass over the grid (one parallel region per stage, or a serial loop for small grids; both give
bitwise equal results).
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

Ghost values follow ``verifier.boundary.ghost_value`` (extrapolate away from zero). Box and ball share one
code path (box: dball = 0; ball: dbox = 0). The scheme is a compile-time constant (the helpers of each
scheme are chosen in Python and inlined), so each scheme is its own specialised, cached machine code.
fastmath is on except for the no-NaN/no-Inf assumptions, which the finiteness check needs, and
re-association (see ``_FASTMATH``);
error_model="numpy" removes Python's division-by-zero test, which would otherwise keep LLVM from
vectorising the stencil loop. The time loop itself (:func:`_run`) is compiled too: no Python runs between
stages within a segment of steps, and nothing is allocated inside it.

Variants (see ``VARIANTS``): one field with a constant box or ball ("const"), one field
with a per-node box ("node"), and a stack of K candidate fields with the control maximising ("max") or
minimising ("min") p_bar . F_k (verifier.hamiltonian). On a periodic axis the ghost values are the nodes
from the other end of the axis.

Compilation is lazy and compiles only what a solve uses (issue 13): each (scheme, variant, serial or
parallel) has its own time loop, made on first use by :func:`kernel` from closures over the helpers it
inlines (``_make_run`` -> ``_make_stage`` -> ``_make_rows`` -> ``_make_axis_terms`` / ``_make_pair``), and
compiled (or loaded from the on-disk cache) on its first call for that call's dtype only, with only its
own stage kernel. The choices are made in Python rather than by numba literals and ``@overload(inline=
"always")`` dispatch, which compiled every inlined implementation on its own (lowering included) before
inlining a copy of it; with plain ``njit(inline="always")`` helpers and the variant a closure constant
(its branches are constant-folded) the first compile of a kernel takes about a third of the time, with
bitwise the same results. The cache (``verifier._numba_cache``) is invalidated when
any kernel source file changes (this file, the schemes, boundary.py, hamiltonian.py, _numba_compat.py),
not only this one as numba's own cache=True would.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from verifier._numba_cache import use_kernel_cache
from verifier.boundary import ghost_value
from verifier.hamiltonian import lf_axis_terms, lf_dissipation
from verifier.schemes import SCHEME_IDS, SCHEMES

__all__ = ["run_steps", "kernel", "stage_arrays", "scratch_arrays", "problem_tuple", "VARIANTS"]

# No "reassoc": re-association is the one fast-math licence that LLVM applies differently in the serial
# and the parallel (and in vectorised and scalar) loops of the same source, so without it both paths give
# bitwise equal results (checked in tests/test_solver.py). "contract" (a*b+c fused) and "arcp" are local
# rewrites of one expression, the same in any loop form.
_FASTMATH = {"nsz", "arcp", "contract", "afn"}

# error_model="numpy": x / 0 gives inf instead of raising, so no divisor test blocks vectorisation.
# cache=False: the dispatchers that are compiled on their own get the kernel-sources cache instead
# (use_kernel_cache); the inline="always" helpers are inlined into them.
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
VARIANTS = {"const": 0, "node": 1, "max": 2, "min": 3}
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
def _gather_rows(u, r0, S, i, N, L, W, vb, per):
    """vb[k * L + j] = u at index i + k - W along an axis of stride S, length N (ghost rows outside; on a
    periodic axis, ``per`` != 0, the rows from the other end)."""
    for k in range(2 * W + 1):
        e = i + k - W
        o = k * L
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


def _make_rows(sid: int, variant: int):
    """One RK stage on the rows m_lo..m_hi-1 for scheme ``sid`` and ``variant`` (see the module docstring;
    an inlined helper). ``variant`` is a constant of the closure: numba prunes the other variants' branches
    before typing."""
    axis_terms = _make_axis_terms(variant, _make_pair(sid))

    def rows(m_lo, m_hi, u, base, out, prob, dt, ca, cb, chk, vb, P, acc, acc2, pb, acck, W):
        field, dims, strides, inv_dx, ae, db, dball, periodic, dnode, alpha, hd, nf = prob
        n = dims.shape[0]
        L = dims[n - 1]
        size = u.shape[0]
        zero = u.dtype.type(0.0)
        big = u.dtype.type(np.finfo(u.dtype).max)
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
                    for j in range(L):
                        P[W + j] = u[r0 + j]
                    if periodic[d] != 0:
                        for g in range(1, W + 1):
                            P[W - g] = u[r0 + L - g]
                            P[W + L - 1 + g] = u[r0 + g - 1]
                    else:
                        for g in range(1, W + 1):
                            P[W - g] = _ghost(u[r0], u[r0 + 1], g)
                            P[W + L - 1 + g] = _ghost(u[r0 + L - 1], u[r0 + L - 2], g)
                    src, b0, ks = P, 0, 1
                else:
                    # Other axes: the neighbour rows at stride S, read in place for interior rows.
                    S = strides[d]
                    N = dims[d]
                    i = (r0 // S) % N
                    if i >= W and i < N - W:
                        src, b0, ks = u, r0 - W * S, S
                    else:
                        _gather_rows(u, r0, S, i, N, L, W, vb, periodic[d])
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

    return njit(inline="always", **_JIT)(rows)


def _make_stage(sid: int, variant: int, parallel: bool, key: str):
    """One RK stage (a dispatcher of its own, cached): the rows split into as many chunks as scratch rows,
    run in parallel, or all rows in this thread."""
    rows = _make_rows(sid, variant)
    if parallel:

        def _stage_parallel(u, base, out, prob, dt, ca, cb, chk, scratch, W):
            dims = prob[1]
            vb, P, acc, acc2, pb, acck = scratch
            L = dims[dims.shape[0] - 1]
            nrows = u.shape[0] // L
            nchunks = P.shape[0]
            per = (nrows + nchunks - 1) // nchunks
            for c in prange(nchunks):
                lo = c * per
                hi = min(nrows, lo + per)
                rows(lo, hi, u, base, out, prob, dt, ca, cb, chk, vb[c], P[c], acc[c], acc2[c], pb[c],
                     acck[c], W)

        return use_kernel_cache(njit(parallel=True, **_JIT)(_stage_parallel), key)

    def _stage_serial(u, base, out, prob, dt, ca, cb, chk, scratch, W):
        dims = prob[1]
        vb, P, acc, acc2, pb, acck = scratch
        L = dims[dims.shape[0] - 1]
        rows(0, u.shape[0] // L, u, base, out, prob, dt, ca, cb, chk, vb[0], P[0], acc[0], acc2[0], pb[0],
             acck[0], W)

    return use_kernel_cache(njit(**_JIT)(_stage_serial), key)


def _make_run(sid: int, variant: int, parallel: bool):
    """The time loop for one (scheme, variant, parallel): a dispatcher of its own, cached on disk (its
    stage kernel is a constant of the closure, compiled into it)."""
    key = f"{SCHEME_NAMES[sid]}-{_VARIANT_NAMES[variant]}-{'parallel' if parallel else 'serial'}"
    stage = _make_stage(sid, variant, parallel, key)

    def _run(v, u1, u2, prob, times, k0, k1, order, chk, save_flag, saved, scratch, W):
        """Steps k0..k1-1 of the schedule ``times``; returns (v, u1, u2, failed step or -1).

        Shu-Osher stages U_k = a V + b (U_{k-1} + dt L(U_{k-1})): order 1 (0, 1); order 2 (0, 1), (1/2, 1/2);
        order 3 (0, 1), (3/4, 1/4), (1/3, 2/3). The output of a stage never aliases its input or its base.
        After step k, ``saved[save_flag[k+1] - 1] = V`` when save_flag[k+1] > 0.
        """
        tp = v.dtype.type
        one, zero = tp(1.0), tp(0.0)
        for k in range(k0, k1):
            h = tp(times[k + 1] - times[k])
            if order == 1:
                stage(v, v, u1, prob, h, zero, one, chk, scratch, W)
                v, u1 = u1, v
            elif order == 2:
                stage(v, v, u1, prob, h, zero, one, chk, scratch, W)
                stage(u1, v, u2, prob, h, tp(0.5), tp(0.5), chk, scratch, W)
                v, u2 = u2, v
            else:
                stage(v, v, u1, prob, h, zero, one, chk, scratch, W)
                stage(u1, v, u2, prob, h, tp(0.75), tp(0.25), chk, scratch, W)
                third, two_thirds = tp(1.0 / 3.0), tp(2.0 / 3.0)
                stage(u2, v, u1, prob, h, third, two_thirds, chk, scratch, W)
                v, u1 = u1, v
            failed = False
            for m in range(chk.shape[0]):
                if chk[m, 0] != 0:
                    failed = True
                    break
            if failed:
                return v, u1, u2, k
            s = save_flag[k + 1]
            if s > 0:
                # an element loop, not saved[s - 1, :] = v: a slice assignment compiles numba's shape-mismatch
                # error message (string formatting), about 2 s of the first compile
                row = saved[s - 1]
                for j in range(v.shape[0]):
                    row[j] = v[j]
        return v, u1, u2, -1

    return use_kernel_cache(njit(error_model="numpy")(_run), key)


def stage_arrays(shape):
    """Integer metadata the kernels need: (dims, element strides) of a C-ordered grid array."""
    dims = np.asarray(shape, dtype=np.int64)
    strides = np.ones(len(shape), dtype=np.int64)
    for k in range(len(shape) - 2, -1, -1):
        strides[k] = strides[k + 1] * dims[k + 1]
    return dims, strides


def scratch_arrays(shape, width: int, nchunks: int, dtype, nfields: int = 0):
    """Per-chunk scratch rows, each (nchunks, .): vb ((2W+1) L), P (L + 2W), acc (L), acc2 (L), and for a
    control stack of ``nfields`` candidates pb (L) and acck (nfields L) (empty otherwise)."""
    L = int(shape[-1])
    extra = L if nfields > 0 else 0
    return (
        np.zeros((nchunks, (2 * width + 1) * L), dtype=dtype),
        np.zeros((nchunks, L + 2 * width), dtype=dtype),
        np.zeros((nchunks, L), dtype=dtype),
        np.zeros((nchunks, L), dtype=dtype),
        np.zeros((nchunks, extra), dtype=dtype),
        np.zeros((nchunks, nfields * extra), dtype=dtype),
    )


def problem_tuple(field, dims, strides, inv_dx, ae, db, dball, periodic, dnode, alpha, hd, nfields):
    """The kernels' problem tuple, every array in the solve dtype (integer metadata in int64).

    field: flat (K n size) fields, candidate k and axis d at (k n + d) size; ae, db: per-axis alpha extra
    and box half-width ("const"); dball: the ball radius (negated for "min"); periodic: (n,) 0/1;
    dnode: flat (n size) per-node half-widths ("node"); alpha, hd: flat (n size) LF rates and signed
    half-widths (control stacks). Arrays a variant does not use are empty.
    """
    tp = field.dtype.type
    per = np.asarray(periodic, dtype=np.int64)
    return (field, dims, strides, inv_dx, ae, db, tp(dball), per, dnode, alpha, hd, np.int64(nfields))


_KERNELS: dict = {}


def kernel(scheme_name: str, variant: int, parallel: bool):
    """The time-loop dispatcher for one (scheme, variant, parallel), made on first use.

    Nothing is compiled here: the dispatcher compiles (or loads from the on-disk cache) on its first call,
    for the dtype of that call only, and only its own stage kernel, serial or parallel.
    """
    key = (SCHEME_IDS[scheme_name], int(variant), bool(parallel))
    fn = _KERNELS.get(key)
    if fn is None:
        fn = _KERNELS[key] = _make_run(*key)
    return fn


def run_steps(scheme_name, v, u1, u2, prob, times, k0, k1, order, chk, save_flag, saved, scratch, parallel,
              variant=0):
    """Advance V over steps k0..k1-1 (see :func:`_run`; ``prob`` from :func:`problem_tuple`); returns
    (v, u1, u2, failed step or -1)."""
    fn = kernel(scheme_name, variant, parallel)
    return fn(v, u1, u2, prob, times, int(k0), int(k1), int(order), chk, save_flag, saved, tuple(scratch),
              _WIDTH[SCHEME_IDS[scheme_name]])
