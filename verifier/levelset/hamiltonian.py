"""The closed-loop Hamiltonian and its local Lax-Friedrichs approximation, in the solver's time.

PDE (design.md sec. 4), BRT of an unsafe target with the disturbance helping to reach it:

    dV/dt + min{0, H(s, grad V)} = 0,   V(s, 0) = l(s),   t from 0 down to -T,
    H(s, p) = p . F(s) + min_{e in E} p . e = p . F(s) - sum_i delta_i |p_i|    (box)
                                            = p . F(s) - delta |p|              (ball).

The solver marches in the backward time tau = -t >= 0, where the PDE reads

    dV/dtau = min{0, H(s, grad V)}.

This is ToolboxLS's forward form dV/dtau + G = 0 with the Hamiltonian G = -min{0, H}; its local
Lax-Friedrichs approximation G^ = G(p_bar) - sum_i alpha_i (p+_i - p-_i)/2 applied to G = -H gives the rate

    dV/dtau = min{0, H(s, p_bar) + sum_i alpha_i(s) (p+_i - p-_i) / 2},   p_bar = (p+ + p-) / 2,

with alpha_i(s) = |F_i(s)| + delta_i >= max |dH/dp_i| (fixed per grid point: F does not change in time).
The dissipation enters with a + sign in tau (a - sign in the ToolboxLS form with G); it is the same
scheme as hj_reachability's time-signed Hamiltonian, and diffusive: for convex V, p+ > p-.

Per-node disturbance (design.md sec. 7): delta_i(s) replaces delta_i, H = p . F(s) - sum_i delta_i(s) |p_i|,
alpha_i(s) = |F_i(s)| + delta_i(s).

Control among K candidate fields F_1..F_K (design.md sec. 7), `control="max"` (avoid the target: the
control maximises, the disturbance minimises, i.e. helps reach it) or `control="min"` (reach it: the control
minimises, the disturbance maximises, i.e. opposes reaching it, the paper's +sum_i |p_i| d_i):

    H_max(s, p) = max_k p . F_k(s) - sum_i delta_i(s) |p_i|,
    H_min(s, p) = min_k p . F_k(s) + sum_i delta_i(s) |p_i|,       alpha_i(s) = max_k |F_k,i(s)| + delta_i(s),

and the LF rate is min{0, H(s, p_bar) + sum_i alpha_i(s) (p+_i - p-_i) / 2} as above. The dot products
p_bar . F_k couple the axes, so per axis the kernels keep p_bar_i and the dissipation (``lf_dissipation``)
and take the max (min) over k once all axes are done.

Everything here is plain arithmetic, shared by the numba kernels and the torch path.
"""

from __future__ import annotations

import numpy as np

from verifier.levelset._numba_compat import const_like

__all__ = ["lf_axis_terms", "lf_dissipation", "best_control"]


def lf_axis_terms(f, alpha, p_minus, p_plus):
    """Per-axis pieces of the LF rate: ``(f * p_bar + alpha * (p+ - p-) / 2, p_bar)``.

    The rate is the sum over axes of the first term, minus ``sum_i delta_i |p_bar_i|`` (box) or
    ``delta * |p_bar|`` (ball), then ``min(0, .)`` (the tube).
    """
    half = const_like(f, 0.5)
    p_bar = half * (p_minus + p_plus)
    return f * p_bar + alpha * half * (p_plus - p_minus), p_bar


def lf_dissipation(alpha, p_minus, p_plus):
    """Per-axis dissipation and mean gradient: ``(alpha * (p+ - p-) / 2, p_bar)`` (control stacks, where
    the field term p_bar . F_k is formed per candidate k)."""
    half = const_like(alpha, 0.5)
    p_bar = half * (p_minus + p_plus)
    return alpha * half * (p_plus - p_minus), p_bar


def best_control(fields, grad, control: str):
    """Index of the best candidate per node: argmax_k (control "max") or argmin_k ("min") of
    grad . F_k(s); ``fields`` (K, *shape, n), ``grad`` (*shape, n); int array ``shape`` (ties: lowest k)."""
    dots = np.einsum("k...i,...i->k...", fields, grad)
    return (np.argmax(dots, axis=0) if control == "max" else np.argmin(dots, axis=0)).astype(np.int64)
