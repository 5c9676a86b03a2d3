"""Two helpers that let one Python formula run both as numba-compiled scalar code and on torch tensors.

The stencil formulas in :mod:`verifier.schemes`, the ghost-cell rule in :mod:`verifier.boundary` and the
Lax-Friedrichs terms in :mod:`verifier.hamiltonian` are written once, with ``+ - * /``, ``abs`` and these two
helpers only, so the CPU (numba) and the GPU (torch) paths compute the same formulation:

* ``const_like(x, c)``: the constant ``c`` in the floating type of ``x``. In Python it is ``c`` itself
  (torch and NumPy keep the tensor dtype for a Python float); compiled by numba it is ``c`` cast to the
  type of ``x``, so a float32 kernel stays in float32 (a bare literal would promote it to float64).
* ``select(cond, a, b)``: ``a`` where ``cond`` else ``b`` (``torch.where`` / ``np.where`` / a conditional).
"""

from __future__ import annotations

import numpy as np
from numba.core import types
from numba.core.imputils import lower_builtin
from numba.extending import overload, type_callable

__all__ = ["const_like", "select"]


def const_like(x, c):
    """The constant ``c`` in the floating type of ``x`` (identity outside numba)."""
    return c


def select(cond, a, b):
    """Elementwise ``a if cond else b`` for Python scalars, NumPy arrays and torch tensors."""
    if isinstance(cond, (bool, np.bool_)):
        return a if cond else b
    if type(cond).__module__.startswith("torch"):
        import torch

        return torch.where(cond, a, b)
    return np.where(cond, a, b)


# const_like is typed and lowered directly (low-level extension API), not as an inlined @overload: an
# inline overload compiles its implementation on its own and inlines a copy of it at every call site (24 in
# the weno5 stencil), which made up a good part of the first compile. The code emitted is the same cast
# numba emits for ``type(x)(c)``.
@type_callable(const_like)
def _const_like_typer(context):
    def typer(x, c):
        if isinstance(x, types.Float) and isinstance(c, (types.Number, types.Boolean)):
            return x
        return None

    return typer


@lower_builtin(const_like, types.Float, types.Any)
def _const_like_lower(context, builder, sig, args):
    return context.cast(builder, args[1], sig.args[1], sig.return_type)


@overload(select)
def _select_numba(cond, a, b):
    if isinstance(cond, types.Boolean):

        def impl(cond, a, b):
            return a if cond else b

        return impl
    return None
