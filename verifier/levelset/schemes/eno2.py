"""Second-order ENO differences (paired with the two-stage TVD Runge-Kutta / Heun scheme).

Left derivative at node i, with divided differences ``D_k = (u_k - u_{k-1}) / dx`` and the one-sided call
``one_sided(D_{i-1}, D_i, D_{i+1})``: of the two quadratics through {i-2, i-1, i} and {i-1, i, i+1} take
the one with the smaller second difference (ENO: the smoother stencil), i.e.

    p- = D_i + (1/2) * (D_i - D_{i-1})      if |D_i - D_{i-1}| <= |D_{i+1} - D_i|
    p- = D_i + (1/2) * (D_{i+1} - D_i)      otherwise.

The right derivative is the mirror image, ``p+ = one_sided(D_{i+2}, D_{i+1}, D_i)``.
"""

from verifier.levelset._numba_compat import const_like, select

NAME = "eno2"
WIDTH = 2
RK_ORDER = 2
# grid nodes from which the time loop's stages run in parallel when a core is spare, by dimension
# (1-D uses 2-D's, 4-D and up 3-D's): the measured crossovers, verifier.levelset.solver.parallel_rule
PARALLEL_MIN_NODES = {2: 8_000, 3: 12_000}


def one_sided(v1, v2, v3):
    """ENO2 reconstruction; ``v2`` is the difference next to the node on the upwind side."""
    a = v2 - v1  # second difference of the far (upwind) stencil
    b = v3 - v2  # second difference of the centred stencil
    return v2 + const_like(v2, 0.5) * select(abs(a) <= abs(b), a, b)
