"""Ghost cells: "extrapolate away from zero".

The solver needs ``W`` values beyond each end of every grid line (``W`` = the scheme's width). With the
boundary node ``u_0`` and its inner neighbour ``u_1``, the ghost node at distance ``g`` (1..W) outside is

    u_{-g} = u_0 + g * sign(u_0) * |u_0 - u_1|,           sign(0) = 0,

and the mirror rule at the far end. This is linear extrapolation with the boundary slope's *magnitude*,
always pointing away from zero: a positive boundary value grows outward, a negative one decreases, so no
zero crossing (no false boundary of the tube) is ever created in the ghost region, and a set that touches
the grid edge is continued as if it extended beyond it. (A plain linear extrapolation can bend a positive
value down through zero just outside the domain and let the tube leak in from the edge.) At an exactly
zero boundary value the ghost value is 0 (constant extrapolation).

On a periodic axis (``Grid(periodic_dims=...)``, nodes lo + k (hi - lo)/N, k = 0..N-1) the ghost cells are
the nodes from the other end: u_{-g} = u_{N-g}, u_{N-1+g} = u_{g-1}.
"""

from __future__ import annotations

from verifier.levelset._numba_compat import const_like, select

__all__ = ["ghost_value", "pad_axis"]


def ghost_value(u0, u1, g):
    """Value ``g`` cells beyond the boundary node ``u0`` (``u1`` its inner neighbour); see module doc."""
    one = const_like(u0, 1.0)
    zero = const_like(u0, 0.0)
    sgn = select(u0 > zero, one, select(u0 < zero, -one, zero))
    return u0 + const_like(u0, g) * sgn * abs(u0 - u1)


def pad_axis(values, width: int, axis: int, periodic: bool = False):
    """``values`` (NumPy array or torch tensor) padded with ``width`` ghost cells per side along ``axis``
    (wrapped around when ``periodic``)."""
    n = values.shape[axis]

    def take(i):
        return values.narrow(axis, i, 1) if hasattr(values, "narrow") else values.take([i], axis=axis)

    if periodic:
        left = [take((n - g) % n) for g in range(width, 0, -1)]
        right = [take((g - 1) % n) for g in range(1, width + 1)]
    else:
        lo0, lo1, hi0, hi1 = take(0), take(1), take(n - 1), take(n - 2)
        left = [ghost_value(lo0, lo1, g) for g in range(width, 0, -1)]
        right = [ghost_value(hi0, hi1, g) for g in range(1, width + 1)]
    parts = left + [values] + right
    if hasattr(values, "narrow"):
        import torch

        return torch.cat(parts, dim=axis)
    import numpy as np

    return np.concatenate(parts, axis=axis)
