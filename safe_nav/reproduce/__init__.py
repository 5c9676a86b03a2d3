"""``safe-nav reproduce``: the paper's experiments as one cached pipeline of stages.

- :mod:`~safe_nav.reproduce.plan`: what to run (envs, models, policies, grids, seeds);
- :mod:`~safe_nav.reproduce.cache`: stages, their keys (config, inputs, code version) and stamps;
- :mod:`~safe_nav.reproduce.stages`: the stages of a plan, data to ground truth;
- :mod:`~safe_nav.reproduce.executors`: who runs them (in this process, or on Ray);
- :mod:`~safe_nav.reproduce.figures` and :mod:`~safe_nav.reproduce.tables`: what is drawn and tabulated;
- :mod:`~safe_nav.reproduce.pipeline`: ``reproduce(config)``, all of it.
"""

from safe_nav.reproduce.pipeline import ControllerResult, ReproduceResult, reproduce
from safe_nav.reproduce.plan import (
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
