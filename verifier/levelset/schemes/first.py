"""First-order upwind differences (paired with forward Euler in time).

With the divided differences ``D_i = (u_i - u_{i-1}) / dx``, the left and right derivatives at node i are
``p- = D_i`` and ``p+ = D_{i+1}``: exact for linear functions, first order in general.
"""

NAME = "first"
WIDTH = 1  # ghost cells per side
RK_ORDER = 1  # forward Euler
# grid nodes from which the time loop's stages run in parallel when a core is spare, by dimension
# (1-D uses 2-D's, 4-D and up 3-D's): the measured crossovers, verifier.levelset.solver.parallel_rule
PARALLEL_MIN_NODES = {2: 40_000, 3: 29_000}


def one_sided(v1):
    """The upwind derivative from the one difference on the upwind side."""
    return v1
