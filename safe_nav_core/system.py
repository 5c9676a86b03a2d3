"""What the machine offers and what runs on it: the memory a computation may use (one rule for every
memory cap) and the versions a report records.

Every cap on a grid-sized computation (a solve, a verification, a safe set, the ground truth) is
:func:`memory_cap`: the caller's ``max_memory`` when given, else ``MEMORY_FRACTION`` of the memory
available now.
"""

from __future__ import annotations

import os
import platform

__all__ = ["MEMORY_FRACTION", "available_memory", "format_bytes", "memory_cap", "versions"]

MEMORY_FRACTION = 0.9  # of the available memory, the most one computation may plan to use


def available_memory() -> int:
    """Bytes of memory available to a new allocation (MemAvailable, else free physical pages)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 1 << 62


def memory_cap(max_memory: float | None = None) -> float:
    """The bytes a computation may use: ``max_memory`` when given, else ``MEMORY_FRACTION`` of
    :func:`available_memory`."""
    return MEMORY_FRACTION * available_memory() if max_memory is None else float(max_memory)


def format_bytes(b: float) -> str:
    """``b`` bytes in binary units, one decimal: "1.5 GiB"."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if b < 1024 or unit == "TiB":
            return f"{b:.1f} {unit}"
        b /= 1024
    return f"{b:.1f} TiB"


def versions() -> dict[str, str]:
    """Python's version and those of the installed packages a report depends on (absent ones left out)."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("safe-nav", "numpy", "numba", "torch", "stable-baselines3", "gymnasium"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out
