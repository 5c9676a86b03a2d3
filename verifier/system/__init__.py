"""Verify a user's own system: any plant (equations or a vectorised function, continuous or discrete
time), any controller (ONNX as the field ships it, an SB3 zip, a function), the field's specs (avoid,
stay in, in a box on a time window, goal at the end, reach-avoid), from a problem file that runs no code.

The layer imports nothing of ``safe_nav_envs`` (a layout test checks it): the nav envs' verification lives
beside it in ``verifier.verification``. Modules, one concept each: ``expressions`` (the whitelisted
expression reader), ``plant``, ``sets``, ``specs``, ``controllers`` (the ONNX interpreter and the
input/output maps), ``sampled_data`` (the value iteration on the period map, its band), ``replay``
(solve_ivp), ``falsify``, ``problem_file`` (YAML), ``verify_system`` (the problem, the options, the report).
"""

from __future__ import annotations

__all__: list[str] = []
