"""The level-set solver core: grids, disturbance sets, the Hamiltonian, the upwind schemes, time
integration, boundary rules, ``brt``/``frt`` and their numba and torch backends.

It imports nothing from the rest of ``verifier`` (a layout test checks this): the verification, safe
sets, the shield and the plots are built on it, never the other way round.
"""
