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

``verify_run`` is the whole ``safe-nav verify``; its steps are public too (calibrate, verify, ground
truth, figures, the table), for a script that does one differently::

    from safe_nav import calibrate_run, check_ground_truth, format_report, load_run, verify_policy
    from verifier import counterexample_trajectories, write_report_figures

    calibrate_run(folder, "policy_ep600.zip")                # error_bound_policy_ep600.json
    with load_run(folder) as run:
        policy = run.policy("policy_ep600.zip")
        bound = run.bound("trajectory", "policy_ep600.zip")  # the file calibrate_run wrote
        report = verify_policy(run, policy, bound)
        truth = check_ground_truth(run, report, policy, bound)  # fills report.ground_truth
        env = run.env.unwrapped
        paths = counterexample_trajectories(report, env.geometry, policy, run.model, env.true_step,
                                            env.process_actions)
        write_report_figures(report, env.geometry, out, truth.starts, truth.unsafe, trajectories=paths)
    print(format_report(report))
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
    "calibrate_run": "safe_nav.runs",
    "safe_set_run": "safe_nav.runs",
    "run_pipeline": "safe_nav.runs",
    "format_report": "safe_nav.report_text",
    "report_summary": "safe_nav.report_text",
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
    "calibrate_run",
    "check_ground_truth",
    "format_report",
    "load_run",
    "report_summary",
    "reproduce",
    "run_pipeline",
    "run_sweep",
    "safe_set_run",
    "verify_policy",
    "verify_run",
]

if TYPE_CHECKING:
    from safe_nav.report_text import format_report, report_summary
    from safe_nav.reproduction import EnvPlan, ReproduceConfig, reproduce
    from safe_nav.reproduction.sweep import SweepConfig, run_sweep
    from safe_nav.runs import (
        Run,
        calibrate_run,
        check_ground_truth,
        load_run,
        run_pipeline,
        safe_set_run,
        verify_policy,
        verify_run,
    )


__getattr__, __dir__ = lazy_exports("safe_nav", _EXPORTS, globals())
