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

from types import ModuleType

from verifier.levelset.schemes import eno2, first, weno3, weno5

SCHEMES: dict[str, ModuleType] = {m.NAME: m for m in (first, eno2, weno3, weno5)}
SCHEME_IDS: dict[str, int] = {name: i for i, name in enumerate(SCHEMES)}

__all__ = ["SCHEMES", "SCHEME_IDS", "get_scheme", "left_right"]


def get_scheme(name: str) -> ModuleType:
    """The scheme module called ``name``; ValueError listing the valid names otherwise."""
    try:
        return SCHEMES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown scheme {name!r}; valid schemes: {', '.join(SCHEMES)}") from None


def left_right(scheme: ModuleType, diffs):
    """(p-, p+) from the ``2W`` differences ``diffs = [D_{i-W+1}, ..., D_{i+W}]`` (scalars or arrays)."""
    w = scheme.WIDTH
    left = scheme.one_sided(*diffs[: 2 * w - 1])
    right = scheme.one_sided(*diffs[1:][::-1])
    return left, right
