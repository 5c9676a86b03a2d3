"""SafeNav's application layer: the ``safe-nav`` CLI, run folders, the reproduce pipeline and sweeps.

The library packages stay libraries and never import this one:

- ``safe_nav_envs``: the Gymnasium environments;
- ``training``: data, learnt models, error bounds, agents;
- ``verifier``: grids, the level-set solver, reachable tubes, verdicts, the safe-start wrapper;
- ``safe_nav_core``: what those share (atomic writes, the two protocols).

Here (the names below are imported on first use, so ``safe-nav --help`` loads neither torch nor numba):

>>> from safe_nav import load_run, verify_run
>>> with load_run("runs/SafeLandNav-v0/default") as run:
...     report, path = verify_run(run, "policy_ep600.zip")
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING

from safe_nav_core.lazy import lazy_exports

try:
    __version__ = version("safe-nav")
except PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"

# public name -> the module that defines it
_EXPORTS = {
    "Run": "safe_nav.runs",
    "load_run": "safe_nav.runs",
    "verify_run": "safe_nav.runs",
    "verify_policy": "safe_nav.runs",
    "check_ground_truth": "safe_nav.runs",
    "run_pipeline": "safe_nav.runs",
    "ReproduceConfig": "safe_nav.reproduction",
    "EnvPlan": "safe_nav.reproduction",
    "reproduce": "safe_nav.reproduction",
    "SweepConfig": "safe_nav.reproduction.sweep",
    "run_sweep": "safe_nav.reproduction.sweep",
}

__all__ = [
    "__version__",
    "EnvPlan",
    "ReproduceConfig",
    "Run",
    "SweepConfig",
    "check_ground_truth",
    "load_run",
    "reproduce",
    "run_pipeline",
    "run_sweep",
    "verify_policy",
    "verify_run",
]

if TYPE_CHECKING:
    from safe_nav.reproduction import EnvPlan, ReproduceConfig, reproduce
    from safe_nav.reproduction.sweep import SweepConfig, run_sweep
    from safe_nav.runs import Run, check_ground_truth, load_run, run_pipeline, verify_policy, verify_run


__getattr__, __dir__ = lazy_exports("safe_nav", _EXPORTS, globals())
