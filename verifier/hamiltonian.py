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

Everything here is plain arithmetic, shared by the numba kernels and the torch path.
"""

from __future__ import annotations

from verifier._numba_compat import const_like

__all__ = ["lf_axis_terms"]


def lf_axis_terms(f, alpha, p_minus, p_plus):
    """Per-axis pieces of the LF rate: ``(f * p_bar + alpha * (p+ - p-) / 2, p_bar)``.

    The rate is the sum over axes of the first term, minus ``sum_i delta_i |p_bar_i|`` (box) or
    ``delta * |p_bar|`` (ball), then ``min(0, .)`` (the tube).
    """
    half = const_like(f, 0.5)
    p_bar = half * (p_minus + p_plus)
    return f * p_bar + alpha * half * (p_plus - p_minus), p_bar
