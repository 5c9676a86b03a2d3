"""Threads that run one compiled time loop together, over disjoint rows, meeting at a barrier per stage.

The parallel stages of the numba kernels are not numba ``prange`` regions: a parallel region is a kernel
of its own, and numba's parfor lowering of one took 1.2-2.2 s of a cold start's compile
(benchmarks/kernel_compile.py). Instead, the one (serial, ``nogil``) time loop of
``verifier.levelset._numba_kernels`` runs in ``n`` threads at once, thread ``c`` on its own range of grid
rows, and the threads wait for each other after every Runge-Kutta stage at a POSIX barrier
(``pthread_barrier_wait``, called from the compiled loop through its address). The caller's thread is one
of them; the others come from a small pool kept for the process.

Every row is computed by the same compiled rows kernel whatever the split, so any number of threads gives
bitwise the values of one. A barrier wait costs about 7 us on the project's machine (a numba parallel
region's start and barrier about 3.5 us). Where libc has no ``pthread_barrier_wait`` (macOS), only one
thread runs (:func:`available`).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba.core import types
from numba.core.types import WrapperAddressProtocol

__all__ = ["Barrier", "available", "run_team", "WAIT_SIGNATURE"]

# int pthread_barrier_wait(pthread_barrier_t *): the pointer passed as a 64-bit integer (the same
# register in the C calling convention), so the compiled loop needs no pointer type
WAIT_SIGNATURE = types.int32(types.int64)
# bytes for a pthread_barrier_t: 32 in glibc on x86-64 and aarch64, 20 on 32-bit systems; room to spare
_BARRIER_BYTES = 128


def _libc():
    try:
        lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        lib.pthread_barrier_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint]
        lib.pthread_barrier_init.restype = ctypes.c_int
        lib.pthread_barrier_destroy.argtypes = [ctypes.c_void_p]
        lib.pthread_barrier_destroy.restype = ctypes.c_int
        wait = ctypes.cast(lib.pthread_barrier_wait, ctypes.c_void_p).value
    except (OSError, AttributeError):
        return None, 0
    return lib, int(wait or 0)


_LIBC, _WAIT_ADDRESS = _libc()


def available() -> bool:
    """Whether threads can run the time loop together here (libc has POSIX barriers)."""
    return _LIBC is not None and _WAIT_ADDRESS > 0


class _Wait(WrapperAddressProtocol):
    """``pthread_barrier_wait`` as a numba first-class function of :data:`WAIT_SIGNATURE`."""

    def __wrapper_address__(self) -> int:
        return _WAIT_ADDRESS

    def signature(self):
        return WAIT_SIGNATURE


WAIT = _Wait()


class Barrier:
    """A POSIX barrier for ``parties`` threads in a numpy buffer (``address`` for the compiled loop)."""

    def __init__(self, parties: int):
        if not available():
            raise RuntimeError("no pthread_barrier_wait in this system's libc: run the solver with threads=1")
        self._buf = np.zeros(_BARRIER_BYTES, dtype=np.uint8)
        self.address = int(self._buf.ctypes.data)
        self.parties = int(parties)
        err = _LIBC.pthread_barrier_init(self.address, None, self.parties)
        if err != 0:
            raise OSError(err, f"pthread_barrier_init({parties}) failed")

    def close(self) -> None:
        if self.address:
            _LIBC.pthread_barrier_destroy(self.address)
            self.address = 0

    def __enter__(self) -> Barrier:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_POOL: ThreadPoolExecutor | None = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()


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

    The calls meet at a barrier of ``n`` parties, so either all ``n`` start or none: the helpers wait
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
