"""Third-order WENO (Jiang-Shu weights, eps = 1e-6), paired with TVD-RK3.

Left derivative at node i from the differences ``(v1, v2, v3) = (D_{i-1}, D_i, D_{i+1})``,
``D_k = (u_k - u_{k-1}) / dx``. The two second-order candidates (quadratics through {i-2, i-1, i} and
{i-1, i, i+1}) are

    q0 = (3 v2 - v1) / 2,      q1 = (v2 + v3) / 2,

their ideal weights (which give the third-order cubic through {i-2..i+1}) gamma = (1/3, 2/3), the
smoothness indicators beta0 = (v2 - v1)^2, beta1 = (v3 - v2)^2, and

    alpha_k = gamma_k / (beta_k + eps)^2,  p- = (alpha0 q0 + alpha1 q1) / (alpha0 + alpha1).

The right derivative is the mirror image, ``p+ = one_sided(D_{i+2}, D_{i+1}, D_i)``.
"""

from verifier.levelset._numba_compat import const_like

NAME = "weno3"
WIDTH = 2
RK_ORDER = 3
# grid nodes from which the time loop's stages run in parallel when a core is spare, by dimension
# (1-D uses 2-D's, 4-D and up 3-D's): the measured crossovers, verifier.levelset.solver.parallel_rule
PARALLEL_MIN_NODES = {2: 40_000, 3: 12_000}
EPS = 1e-6


def one_sided(v1, v2, v3):
    """WENO3 reconstruction of the upwind derivative."""
    half = const_like(v2, 0.5)
    eps = const_like(v2, EPS)
    q0 = half * (const_like(v2, 3.0) * v2 - v1)
    q1 = half * (v2 + v3)
    b0 = (v2 - v1) * (v2 - v1) + eps
    b1 = (v3 - v2) * (v3 - v2) + eps
    # alpha0 / alpha1 with gamma = (1/3, 2/3): alpha0 = 1 / (3 b0^2), alpha1 = 2 / (3 b1^2); multiply both by
    # 3 b0^2 b1^2 (one division instead of three; the weights are unchanged).
    a0 = b1 * b1
    a1 = const_like(v2, 2.0) * b0 * b0
    return (a0 * q0 + a1 * q1) / (a0 + a1)
