"""The reproduce plan: which envs, models, policies and grids, and the seeds (section 4 and A.4-A.5).

Land (SafeLandNav-v0): models on 300, 600 and 1000 random transitions over the arena, each with its error
bound (3 sigma used, the conformal one recorded), ONE SAC run per model checkpointed after 100, 300 and 600
episodes (9 controllers). Aerial (SafeAerialNav-v0): one model on 1000 transitions and one policy, on an
81^3 grid. Dubins (SafeDubinsNav-v0, beyond the paper): the same on (x, y, heading).

A plan is plain data (frozen dataclasses): the stages (:mod:`safe_nav.reproduce.stages`) are built from it,
and a sweep (:mod:`safe_nav.sweep`) is a list of plans.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

LAND = "SafeLandNav-v0"
AERIAL = "SafeAerialNav-v0"
DUBINS = "SafeDubinsNav-v0"
ENV_IDS = (LAND, AERIAL, DUBINS)  # the envs of the paper's plan (safe_nav_envs.ENV_IDS: every env)
EXECUTORS = ("local", "ray")


@dataclass(frozen=True)
class Seeds:
    """Every seed of the plan; recorded in ``summary.json`` and in each stage's stamp."""

    data: int = 0
    model: int = 0
    policy: int = 0
    ground_truth: int = 0


@dataclass(frozen=True)
class EnvPlan:
    """What to run on one env: models on ``samples`` transitions, policies after ``episodes`` episodes."""

    env_id: str
    samples: tuple[int, ...]
    episodes: tuple[int, ...]
    grid: int
    gt_starts: int
    bound_kind: str = "3sigma"
    alpha: float = 0.05
    scheme: str = "weno5"
    horizon: float | None = None  # None: the env's time limit
    collect_episode_steps: int = 10
    model_epochs: int | None = None  # None: training.model.ModelConfig's default
    policy_n_envs: int | None = None
    policy_learning_starts: int | None = None
    adversarial_sequences: int = 12
    env_config: dict[str, Any] | None = None  # gym.make keywords of a configured env (None: the defaults)
    # Suffix of the verification folders and figures: "" for the paper's plan; a sweep names its
    # bound/grid variants by it (their training stages are shared, their verifications are not).
    tag: str = ""

    @property
    def folder_name(self) -> str:
        """``<env_id>``, or ``<env_id>-cfg<hash>`` for a configured env (its own stages and tables)."""
        from training.envs import config_fingerprint

        tag = None if self.env_config is None else config_fingerprint(self.env_id, self.env_config)
        return self.env_id if not tag else f"{self.env_id}-cfg{tag[:8]}"

    def make_env(self) -> Any:
        from training.envs import make_env

        return make_env(self.env_id, self.env_config)


def default_plan(env_id: str, quick: bool = False) -> EnvPlan:
    """The paper's plan for ``env_id``; ``quick``: small sizes that run in about a minute (CI)."""
    small = {"samples": (300,), "gt_starts": 300, "model_epochs": 60, "policy_learning_starts": 300}
    if env_id == LAND:
        if quick:
            return EnvPlan(LAND, episodes=(10, 30), grid=61, **small)
        return EnvPlan(LAND, samples=(300, 600, 1000), episodes=(100, 300, 600), grid=201, gt_starts=2000)
    if env_id in (AERIAL, DUBINS):
        if quick:
            return EnvPlan(env_id, episodes=(10,), grid=31, **small)
        return EnvPlan(env_id, samples=(1000,), episodes=(600,), grid=81, gt_starts=2000)
    raise ValueError(f"unknown env {env_id!r} for the paper's plan; choose from {', '.join(ENV_IDS)}")


@dataclass(frozen=True)
class ReproduceConfig:
    """The whole plan: where to write, which envs, the seeds, torch's thread count and the executor.

    ``executor``: "local" (default, in this process, stage after stage) or "ray" (independent stages as
    Ray tasks; ``address`` an existing cluster, None a local Ray instance). The artefacts are the same
    files either way.
    """

    out: Path = Path("results")
    plans: tuple[EnvPlan, ...] = field(default_factory=lambda: tuple(default_plan(e) for e in ENV_IDS))
    seeds: Seeds = Seeds()
    quick: bool = False
    threads: int = 1
    progress: bool = True
    figures: bool = True
    executor: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, not {self.executor!r}")

    @classmethod
    def create(
        cls,
        envs: Sequence[str] = ENV_IDS,
        quick: bool = False,
        out: str | os.PathLike[str] = "results",
        **kwargs: Any,
    ) -> ReproduceConfig:
        return cls(out=Path(out), plans=tuple(default_plan(e, quick) for e in envs), quick=quick, **kwargs)
