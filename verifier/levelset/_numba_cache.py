"""numba's on-disk cache for the solver kernels, invalidated when ANY file they compile from changes.

numba's ``cache=True`` stamps a cached function's index with a hash of the one file that defines it, so an
edit to a formula in ``verifier/schemes/``, ``boundary.py``, ``hamiltonian.py`` or ``_numba_compat.py``
(all inlined into the kernels of ``_numba_kernels.py``) would leave stale machine code in use. Here each
kernel dispatcher gets its own cache object (per function: nothing process-global such as NUMBA_CACHE_DIR
or numba's list of locator classes is changed) whose locator returns, as the source stamp, one SHA-256
over the contents of every kernel source file (:data:`KERNEL_SOURCES`, sorted by path). numba compares
that stamp with the one saved in the index file when it loads the index: any difference discards the
index, the kernels are compiled again and the index is rewritten with the new stamp.

The cache lives where numba would put it: under ``NUMBA_CACHE_DIR`` when that is set, else in the
package's ``__pycache__`` (or, when that is not writable, ``~/.cache/safenav-numba``); entries are named
as numba names them (module.qualname-line, with the kernel key of a per-variant kernel closure after the line,
see :func:`use_kernel_cache`).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from numba.core import config
from numba.core.caching import CompileResultCacheImpl, FunctionCache, _CacheLocator

__all__ = ["KERNEL_SOURCES", "kernel_source_hash", "use_kernel_cache"]

_PACKAGE = Path(__file__).resolve().parent
_KEY_ATTR = "_safenav_kernel_key"

# Every file whose code ends up in the compiled kernels (relative to the verifier package).
KERNEL_SOURCES: tuple[str, ...] = (
    "_numba_kernels.py",
    "_numba_compat.py",
    "_numba_cache.py",
    "_thread_team.py",
    "boundary.py",
    "hamiltonian.py",
    "schemes/*.py",
)


def kernel_source_hash(root: Path = _PACKAGE) -> str:
    """SHA-256 (hex) over the relative path and the bytes of every kernel source file under ``root``."""
    files = sorted({p for pattern in KERNEL_SOURCES for p in root.glob(pattern)})
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()


# The stamp of the kernel sources as this process loaded them, taken once at import: an entry is stamped
# with the code it was compiled from, even when the files are edited while the process runs (a stamp read
# from disk at compile time would label old in-memory code with the new sources' hash, and a later process
# would load that stale machine code).
_LOADED_SOURCE_HASH = kernel_source_hash()


class _KernelSourcesLocator(_CacheLocator):
    """numba cache locator: numba's usual directory, the stamp of all kernel sources (see module doc)."""

    def __init__(self, py_func, py_file, cache_path: str):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = cache_path
        self._key = getattr(py_func, _KEY_ATTR, "")

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> str:
        return _LOADED_SOURCE_HASH

    def get_disambiguator(self) -> str:
        # the kernel key tells apart the closures made from one definition (one file each)
        return f"{self._lineno}-{self._key}" if self._key else str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        """The first writable of: NUMBA_CACHE_DIR (when set), the package's __pycache__, a per-user
        directory (~/.cache/safenav-numba); None (no cache) if none is writable."""
        sub = cls.get_suitable_cache_subpath(py_file)
        if config.CACHE_DIR:
            candidates = [os.path.join(config.CACHE_DIR, sub)]
        else:
            user = os.path.join(os.path.expanduser("~"), ".cache", "safenav-numba", sub)
            candidates = [os.path.join(os.path.dirname(py_file), "__pycache__"), user]
        for path in candidates:
            self = cls(py_func, py_file, path)
            try:
                self.ensure_cache_path()
            except OSError:
                continue
            return self
        return None


class _KernelCacheImpl(CompileResultCacheImpl):
    _locator_classes = [_KernelSourcesLocator]


class _KernelFunctionCache(FunctionCache):
    _impl_class = _KernelCacheImpl

    def _index_key(self, sig, codegen):
        """numba's key (signature, target, bytecode hash) with the kernel key in place of the hash of the
        closure's cell contents: the cells of a kernel closure are the dispatchers of its inlined helpers
        (whose pickles carry a per-process id, so numba's own key would never match again), and they are
        fixed by the kernel key and the kernel sources (the source stamp)."""
        key = getattr(self._py_func, _KEY_ATTR, None)
        if key is None:
            return super()._index_key(sig, codegen)
        digest = hashlib.sha256(self._py_func.__code__.co_code).hexdigest()
        return (sig, codegen.magic_tuple(), (digest, hashlib.sha256(key.encode()).hexdigest()))


def use_kernel_cache(dispatcher, key: str | None = None):
    """Give a numba dispatcher (compiled with ``cache=False``) the kernel-sources cache; returns it.

    ``key``: for a dispatcher made from a closure (one per kernel variant), a name that determines the
    closure's contents given the kernel sources; it goes into the cache file name and the index key.
    """
    if key is not None:
        setattr(dispatcher.py_func, _KEY_ATTR, key)
    try:
        dispatcher._cache = _KernelFunctionCache(dispatcher.py_func)
    except RuntimeError:  # no usable cache directory: stay uncached
        pass
    return dispatcher
