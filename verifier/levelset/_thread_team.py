"""Threads that run one compiled time loop together, over disjoint rows, meeting at a barrier per stage.

The parallel stages of the numba kernels are not numba ``prange`` regions: a parallel region is a kernel
of its own, and numba's parfor lowering of one took 1.2-2.2 s of a cold start's compile
(benchmarks/kernel_compile.py). Instead, the one (``nogil``) time loop of
``verifier.levelset._numba_kernels`` runs in ``n`` threads at once, thread ``c`` on its own range of grid
rows, and the threads wait for each other after every Runge-Kutta stage at :func:`team_wait`, a barrier
compiled into the loop. The caller's thread is one of them; the others come from a small pool kept for the
process (:func:`run_team`).

The barrier spins on atomic operations (LLVM ``atomicrmw`` / ``load atomic``, emitted by the numba
intrinsics below), with the CPU's spin-wait hint, and after ``SPINS`` rounds also gives its core away
(``sched_yield``) in case another task wants it. A sleeping wait (a POSIX barrier, tried first) cost up to
a few hundred microseconds per stage on the project's virtual machine, where waking an idle virtual CPU
goes through the host: 61^3 first order in two threads then took 0.19-0.20 s against 0.11-0.13 s.

Every row is computed by the same compiled rows kernel whatever the split, so any number of threads gives
bitwise the values of one.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import platform
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import cgutils, types
from numba.core.types import WrapperAddressProtocol
from numba.extending import intrinsic

__all__ = ["YIELD", "YIELD_SIGNATURE", "available", "barrier_state", "run_team", "team_wait"]

# Spin rounds before a waiting thread also calls sched_yield in each round.
SPINS = 4000
# the CPU's spin-wait hint as an LLVM intrinsic (x86 "pause"); none elsewhere
_HINT = "llvm.x86.sse2.pause" if platform.machine().lower() in ("x86_64", "amd64") else ""


def _sched_yield_address() -> int:
    try:
        lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return int(ctypes.cast(lib.sched_yield, ctypes.c_void_p).value or 0)
    except (OSError, AttributeError):
        return 0


_YIELD_ADDRESS = _sched_yield_address()
YIELD_SIGNATURE = types.int32()


def available() -> bool:
    """Whether threads can run the time loop together here (libc's sched_yield was found)."""
    return _YIELD_ADDRESS > 0


_NO_YIELD = None


def _no_yield_address() -> int:
    """The address of a compiled ``int f(void)`` that returns 0: the time loop takes a yield function
    even when it runs in one thread (where it never calls it), so a system without sched_yield needs a
    valid one too. Compiled on first use, there only."""
    global _NO_YIELD
    if _NO_YIELD is None:
        from numba import cfunc

        _NO_YIELD = cfunc(YIELD_SIGNATURE)(lambda: 0)
    return int(_NO_YIELD.address)


class _Yield(WrapperAddressProtocol):
    """libc's ``int sched_yield(void)`` as a numba first-class function (a no-op where libc has none)."""

    def __wrapper_address__(self) -> int:
        return _YIELD_ADDRESS or _no_yield_address()

    def signature(self):
        return YIELD_SIGNATURE


YIELD = _Yield()


def _int64_vector(ary) -> bool:
    return isinstance(ary, types.Array) and ary.dtype == types.int64 and ary.ndim == 1


def _slot(context, builder, sig, args):
    """The address of ary[idx], the first two arguments of a slot intrinsic."""
    ary = context.make_array(sig.args[0])(context, builder, args[0])
    i = context.cast(builder, args[1], sig.args[1], types.intp)
    return cgutils.get_item_pointer(context, builder, sig.args[0], ary, [i])


def _read_modify_write(op: str):
    """An intrinsic f(ary, idx, val): LLVM's ``atomicrmw op`` on the int64 ary[idx], sequentially
    consistent; returns the old value ("add": ary[idx] += val, "xchg": ary[idx] = val)."""

    @intrinsic
    def rmw(typingctx, ary, idx, val):
        if not _int64_vector(ary):
            return None

        def codegen(context, builder, sig, args):
            v = context.cast(builder, args[2], sig.args[2], types.int64)
            return builder.atomic_rmw(op, _slot(context, builder, sig, args), v, "seq_cst")

        return types.int64(ary, idx, val), codegen

    return rmw


_atomic_add = _read_modify_write("add")
_atomic_swap = _read_modify_write("xchg")


@intrinsic
def _atomic_load(typingctx, ary, idx):
    """ary[idx] read atomically (acquire: what was written before the matching release is seen)."""
    if not _int64_vector(ary):
        return None

    def codegen(context, builder, sig, args):
        return builder.load_atomic(_slot(context, builder, sig, args), "acquire", 8)

    return types.int64(ary, idx), codegen


@intrinsic
def _spin_hint(typingctx):
    """The CPU's spin-wait hint (a no-op where there is none)."""

    def codegen(context, builder, sig, args):
        if _HINT:
            fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), []), _HINT)
            builder.call(fn, [])
        return context.get_dummy_value()

    return types.none(), codegen


# barrier_state: int64 [arrived, ..., generation at _GEN]: the two counters a cache line apart
_GEN = 8


def barrier_state() -> np.ndarray:
    """A fresh barrier for :func:`team_wait` (any number of threads, given at each wait)."""
    return np.zeros(2 * _GEN, dtype=np.int64)


@njit(inline="always", nogil=True)
def team_wait(state, n, yield_):
    """Wait until all ``n`` threads of the team have called this for the same stage (a centralised
    barrier: the last to arrive resets the count and moves the generation on; the others spin until it
    moves). The atomic add and the generation's release/acquire order every write a thread made before
    its call before every read the others make after theirs."""
    gen = _atomic_load(state, _GEN)
    if _atomic_add(state, 0, 1) == n - 1:
        _atomic_swap(state, 0, 0)
        _atomic_add(state, _GEN, 1)
        return
    spins = 0
    while _atomic_load(state, _GEN) == gen:
        if spins < SPINS:
            spins += 1
            _spin_hint()
        else:
            yield_()


_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()


def _forget_pool_in_child() -> None:
    """After a fork the child has none of the pool's threads, but a copy of the pool that thinks it has
    them: a task submitted to it would never run, and its team would wait at the barrier for ever."""
    global _POOL, _POOL_SIZE, _POOL_LOCK
    _POOL, _POOL_SIZE, _POOL_LOCK = None, 0, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_in_child)


def _pool(workers: int) -> ThreadPoolExecutor:
    """The process's pool of helper threads, with at least ``workers`` threads."""
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or _POOL_SIZE < workers:
            if _POOL is not None:
                _POOL.shutdown(wait=False)
            _POOL = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="safenav-solver")
            _POOL_SIZE = workers
        return _POOL


def run_team(call, n: int):
    """``call(c)`` for c = 0..n-1 at once, c = 0 in this thread; returns call(0)'s result.

    The calls meet at a barrier of ``n`` threads, so either all ``n`` start or none: the helpers wait
    for a go-ahead until every one of them was submitted, and if a submission fails none calls. ``call``
    must not raise once it has started (the compiled time loop does not)."""
    if n == 1:
        return call(0)
    go = threading.Event()
    cancelled = False

    def helper(c: int):
        go.wait()
        return None if cancelled else call(c)

    futures = []
    try:
        pool = _pool(n - 1)
        for c in range(1, n):
            futures.append(pool.submit(helper, c))
    except BaseException:
        cancelled = True
        go.set()
        raise
    go.set()
    out = call(0)
    for f in futures:
        f.result()
    return out
