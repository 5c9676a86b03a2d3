"""Fifth-order WENO of Jiang and Shu for Hamilton-Jacobi equations (eps = 1e-6), paired with TVD-RK3.

Left derivative at node i from the five divided differences ``(v1..v5) = (D_{i-2}, ..., D_{i+2})``,
``D_k = (u_k - u_{k-1}) / dx`` (Jiang & Peng 2000; Osher & Fedkiw, Level Set Methods, sec. 3.4):

    q1 =  v1/3 - 7 v2/6 + 11 v3/6
    q2 = -v2/6 + 5 v3/6 +    v4/3
    q3 =  v3/3 + 5 v4/6 -    v5/6

    S1 = 13/12 (v1 - 2 v2 + v3)^2 + 1/4 (v1 - 4 v2 + 3 v3)^2
    S2 = 13/12 (v2 - 2 v3 + v4)^2 + 1/4 (v2 - v4)^2
    S3 = 13/12 (v3 - 2 v4 + v5)^2 + 1/4 (3 v3 - 4 v4 + v5)^2

    alpha_k = gamma_k / (S_k + eps)^2,  gamma = (0.1, 0.6, 0.3),
    p- = sum_k alpha_k q_k / sum_k alpha_k.

The right derivative is the mirror image, ``p+ = one_sided(D_{i+3}, D_{i+2}, D_{i+1}, D_i, D_{i-1})``.
eps is an absolute 1e-6 on indicators in derivative units (as hj_reachability; ToolboxLS scales it).
"""

from verifier.levelset._numba_compat import const_like

NAME = "weno5"
WIDTH = 3
RK_ORDER = 3
# grid nodes from which the time loop's stages run in parallel when a core is spare, by dimension
# (1-D uses 2-D's, 4-D and up 3-D's): the measured crossovers, verifier.levelset.solver.parallel_rule
PARALLEL_MIN_NODES = {2: 3_700, 3: 4_900}
EPS = 1e-6


def one_sided(v1, v2, v3, v4, v5):
    """WENO5 reconstruction of the upwind derivative."""
    c13 = const_like(v3, 13.0 / 12.0)
    c14 = const_like(v3, 0.25)
    two = const_like(v3, 2.0)
    three = const_like(v3, 3.0)
    four = const_like(v3, 4.0)
    sixth = const_like(v3, 1.0 / 6.0)
    eps = const_like(v3, EPS)
    # Candidate third-order approximations (times 6).
    q1 = two * v1 - const_like(v3, 7.0) * v2 + const_like(v3, 11.0) * v3
    q2 = -v2 + const_like(v3, 5.0) * v3 + two * v4
    q3 = two * v3 + const_like(v3, 5.0) * v4 - v5
    # Smoothness indicators.
    t1 = v1 - two * v2 + v3
    u1 = v1 - four * v2 + three * v3
    t2 = v2 - two * v3 + v4
    u2 = v2 - v4
    t3 = v3 - two * v4 + v5
    u3 = three * v3 - four * v4 + v5
    s1 = c13 * t1 * t1 + c14 * u1 * u1 + eps
    s2 = c13 * t2 * t2 + c14 * u2 * u2 + eps
    s3 = c13 * t3 * t3 + c14 * u3 * u3 + eps
    # alpha_k = gamma_k / s_k^2 scaled by 10 s1^2 s2^2 s3^2 (one division; the weights are unchanged):
    #   alpha1 ~ 1 * (s2 s3)^2, alpha2 ~ 6 * (s1 s3)^2, alpha3 ~ 3 * (s1 s2)^2.
    s12 = s1 * s2
    s13 = s1 * s3
    s23 = s2 * s3
    a1 = s23 * s23
    a2 = const_like(v3, 6.0) * s13 * s13
    a3 = three * s12 * s12
    return sixth * (a1 * q1 + a2 * q2 + a3 * q3) / (a1 + a2 + a3)
