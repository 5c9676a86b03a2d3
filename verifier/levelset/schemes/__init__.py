"""Upwind stencils for first derivatives, one scheme per module.

Every scheme is a one-sided reconstruction ``one_sided(v_1, ..., v_{2W-1})`` of the derivative at a node
from the ``2W - 1`` divided differences ``D_k = (u_k - u_{k-1}) / dx`` ordered from the far upwind side to
the far downwind side (``W`` = ``WIDTH``, the ghost cells needed per side). With the ``2W`` differences
``D_{i-W+1} .. D_{i+W}`` around node i:

    p-_i = one_sided(D_{i-W+1}, ..., D_{i+W-1})          (left-biased)
    p+_i = one_sided(D_{i+W}, ..., D_{i-W+2})            (right-biased: the same formula mirrored)

The formulas use only arithmetic, ``abs`` and the helpers of ``verifier._numba_compat``, so the same
source runs compiled by numba (CPU) and on torch tensors (GPU).
"""

import importlib
from types import ModuleType
from typing import Any

# The registry: one module of this package per scheme, in the order the CLI lists them (SCHEME_IDS, the
# compiled kernels' scheme numbers, follow it). A new scheme is a module beside these (NAME, WIDTH,
# RK_ORDER, PARALLEL_MIN_NODES, one_sided) and its name here; nothing else lists the schemes. The names
# are known without importing the modules (which import numba), so ``safe-nav --help`` lists them cheaply.
NAMES: tuple[str, ...] = ("first", "eno2", "weno3", "weno5")
DEFAULT = "weno5"
SCHEME_IDS: dict[str, int] = {name: i for i, name in enumerate(NAMES)}

__all__ = ["DEFAULT", "NAMES", "SCHEMES", "SCHEME_IDS", "get_scheme", "left_right"]


def get_scheme(name: str) -> ModuleType:
    """The scheme module called ``name``; ValueError listing the valid names otherwise."""
    if not isinstance(name, str) or name not in SCHEME_IDS:
        raise ValueError(f"unknown scheme {name!r}; valid schemes: {', '.join(NAMES)}")
    module = importlib.import_module(f"{__name__}.{name}")
    if module.NAME != name:
        raise ValueError(f"{module.__name__} calls itself {module.NAME!r}, registered as {name!r}")
    return module


def __getattr__(attr: str) -> Any:
    """``SCHEMES``: name -> module of every scheme, imported on first use (numba with them)."""
    if attr == "SCHEMES":
        return {name: get_scheme(name) for name in NAMES}
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")


def left_right(scheme: ModuleType, diffs):
    """(p-, p+) from the ``2W`` differences ``diffs = [D_{i-W+1}, ..., D_{i+W}]`` (scalars or arrays)."""
    w = scheme.WIDTH
    left = scheme.one_sided(*diffs[: 2 * w - 1])
    right = scheme.one_sided(*diffs[1:][::-1])
    return left, right
