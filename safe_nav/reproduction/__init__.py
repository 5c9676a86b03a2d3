"""``safe-nav reproduce``: the paper's experiments as one cached pipeline of stages.

- :mod:`~safe_nav.reproduction.plan`: what to run (envs, models, policies, grids, seeds);
- :mod:`~safe_nav.reproduction.cache`: stages, their keys (config, inputs, code version) and stamps;
- :mod:`~safe_nav.reproduction.stages`: the stages of a plan, data to ground truth;
- :mod:`~safe_nav.reproduction.executors`: who runs them (in this process, or on Ray);
- :mod:`~safe_nav.reproduction.figures` and :mod:`~safe_nav.reproduction.tables`: what is drawn and tabulated;
- :mod:`~safe_nav.reproduction.naming`: the names of the controllers and of their result folders;
- :mod:`~safe_nav.reproduction.pipeline`: ``reproduce(config)``, all of it;
- :mod:`~safe_nav.reproduction.sweep`: ``run_sweep``, many plans' verifications in one cached run.
"""

from safe_nav.reproduction.pipeline import ControllerResult, ReproduceResult, reproduce
from safe_nav.reproduction.plan import (
    AERIAL,
    DUBINS,
    ENV_IDS,
    LAND,
    EnvPlan,
    ReproduceConfig,
    Seeds,
    default_plan,
)

__all__ = [
    "AERIAL",
    "DUBINS",
    "ENV_IDS",
    "LAND",
    "ControllerResult",
    "EnvPlan",
    "ReproduceConfig",
    "ReproduceResult",
    "Seeds",
    "default_plan",
    "reproduce",
]
