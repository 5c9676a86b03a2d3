"""The subcommands of ``safe-nav``, one module per group; each defines ``add_commands(subparsers)``.

- ``envs``: list the environments, roll one out;
- ``training``: collect, train-model, train-policy, calibrate, mbrl;
- ``verify``: verify, run;
- ``safe_set``: safe-set (the maximal safe set S* and its shield);
- ``reproduce``: reproduce (the paper's experiments), sweep (a grid of them, on Ray or here).
"""
