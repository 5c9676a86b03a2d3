"""The reproduce plan: which envs, models, policies and grids, and the seeds (section 4 and A.4-A.5).

Land (SafeLandNav-v0): models (ensembles of 5) on 300, 600 and 1000 random transitions over the arena, each
with its error bounds (3 sigma used as in the paper; conformal and local recorded), ONE SAC run per model
checkpointed after 100, 300 and 600 episodes (the paper's 9 controllers) and, beyond the paper, after 20
and 50 episodes, plus a plain go-to-goal controller that clips obstacle 2 (controllers whose ground truth
is partly unsafe). Every controller is also verified with the local bound q sigma(s, a), calibrated on the
validation split and on its own closed-loop episodes in the real env, and with the trajectory bound of
those episodes (``training.trajectory_bound``), and each model's maximal safe set S* is computed.
Aerial (SafeAerialNav-v0): one model on 1000 transitions, one policy and the go-to-goal controller, on an
81^3 grid, the same variants. Dubins (SafeDubinsNav-v0, beyond the paper): one model
and policy on (x, y, heading).

A plan is plain data (frozen dataclasses): the stages (:mod:`safe_nav.reproduction.stages`) are built from it,
and a sweep (:mod:`safe_nav.reproduction.sweep`) is a list of plans.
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
CALIBRATIONS = ("validation", "closed_loop")
BASELINES = ("goal",)  # controllers that are code, not checkpoints: "goal" is training.GoToGoal


@dataclass(frozen=True)
class Variant:
    """One more verification of every controller: with the bound ``kind`` calibrated on the model's
    validation split or on the controller's own closed-loop transitions in the real env, on the plan's
    grid or its own (``grid``)."""

    kind: str
    calibration: str = "validation"
    grid: int | str | None = None  # None: the plan's grid; "auto": refined until conclusive

    def __post_init__(self) -> None:
        if self.calibration not in CALIBRATIONS:
            raise ValueError(f"calibration must be one of {', '.join(CALIBRATIONS)}, "
                             f"not {self.calibration!r}")
        from training.error_bound import FILE_KINDS

        if self.kind not in FILE_KINDS:
            raise ValueError(f"unknown bound kind {self.kind!r}; choose from {', '.join(FILE_KINDS)}")
        if self.kind == "trajectory" and self.calibration != "closed_loop":
            raise ValueError("the trajectory bound comes from the controller's closed-loop episodes: "
                             "Variant('trajectory', 'closed_loop')")

    @property
    def suffix(self) -> str:
        """The folder suffix of its verifications, e.g. ``_local_closedloop``."""
        return f"_{self.kind}" + ("_closedloop" if self.calibration == "closed_loop" else "")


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
    baselines: tuple[str, ...] = ()  # code controllers verified beside the checkpoints (BASELINES)
    variants: tuple[Variant, ...] = ()  # verifications beyond the main one (bound_kind, validation split)
    calibration_episodes: int = 200  # real-env episodes of each controller for a closed-loop variant
    model_ensemble: int = 5  # members of the learnt model (the local bound's sigma is their spread)
    safe_set_grid: int | None = None  # S* of each model on this grid (None: no safe set stage)
    safe_set_actions: tuple[int, int, int] | None = None  # (speeds, headings, pitches); None: the default

    def __post_init__(self) -> None:
        unknown = [b for b in self.baselines if b not in BASELINES]
        if unknown:
            raise ValueError(f"unknown baseline controllers {unknown}; choose from {', '.join(BASELINES)}")

    @property
    def controllers(self) -> tuple[str, ...]:
        """Every verified controller: ``ep<K>`` for each checkpoint, then the baselines."""
        return tuple(f"ep{k}" for k in self.episodes) + tuple(self.baselines)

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
    small = {"samples": (300,), "gt_starts": 300, "model_epochs": 60, "policy_learning_starts": 300,
             "calibration_episodes": 40}
    # the local per-step bound from both sources
    local = (Variant("local"), Variant("local", "closed_loop"))
    # the trajectory route's nominal paths keep only q plus the band from C: refined until conclusive
    trajectory = (Variant("trajectory", "closed_loop", grid="auto"),)
    if env_id == LAND:
        if quick:
            return EnvPlan(LAND, episodes=(10, 30), grid=61, baselines=("goal",),
                           variants=local + (Variant("trajectory", "closed_loop"),),
                           safe_set_grid=61, safe_set_actions=(2, 8, 1), **small)
        return EnvPlan(LAND, samples=(300, 600, 1000), episodes=(20, 50, 100, 300, 600), grid=201,
                       gt_starts=2000, baselines=("goal",), variants=local + trajectory, safe_set_grid=201)
    if env_id == AERIAL:
        if quick:
            return EnvPlan(env_id, episodes=(10,), grid=31, **small)
        return EnvPlan(env_id, samples=(1000,), episodes=(600,), grid=81, gt_starts=2000, baselines=("goal",),
                       variants=local + trajectory, safe_set_grid=81, safe_set_actions=(2, 8, 3))
    if env_id == DUBINS:
        if quick:
            return EnvPlan(env_id, episodes=(10,), grid=31, **small)
        return EnvPlan(env_id, samples=(1000,), episodes=(600,), grid=81, gt_starts=2000,
                       variants=(Variant("trajectory", "closed_loop"),))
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
    stage_prefix: str = ""  # prepended to every stage name (a sweep runs several plans in one executor)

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
