"""Executors: who runs the stages of a plan. The artefacts are the same files whichever runs them.

- :class:`LocalExecutor` (the default): in this process, stage after stage, in the plan's order.
- :class:`RayExecutor`: every stage a Ray task that waits for the tasks of the stages it reads
  (``Stage.after``), asking for ``Stage.cpus`` CPUs (a verification its solver threads, training one).
  ``address`` None starts a local Ray instance (or uses the one this process already started with
  ``ray.init``); ``"auto"`` or ``"ray://host:10001"`` joins an existing cluster, whose workers must have
  this project installed and see the output folder at the same path (a shared file system).

Both run a stage through :meth:`Stage.execute`, which checks the stage's cache first: a cached stage is
never recomputed, on any executor.
"""

from __future__ import annotations

import abc
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from safe_nav.reproduction.cache import Stage

log = logging.getLogger("safe_nav.reproduction")


@dataclass
class StageOutcome:
    """What running (or finding cached) one stage gave."""

    stamp: dict[str, Any]
    cached: bool
    seconds: float  # wall time of this run


Report = Callable[[Stage, StageOutcome], None]


def _execute(stage: Stage, threads: int) -> StageOutcome:
    """Run one stage (in this process or in a Ray worker): torch's threads set, cache checked first."""
    from training.threads import set_torch_threads

    set_torch_threads(threads)
    t0 = time.perf_counter()
    stamp, cached = stage.execute()
    return StageOutcome(stamp, cached, time.perf_counter() - t0)


class Executor(abc.ABC):
    """Runs every stage of a plan once its inputs exist; ``report`` is called as each one ends."""

    name: str = ""

    def __init__(self, threads: int = 1, progress: bool = False) -> None:
        self.threads = threads
        self.progress = progress

    @abc.abstractmethod
    def run(self, stages: Sequence[Stage], report: Report) -> dict[str, StageOutcome]:
        """Outcomes by stage name; raises the first stage's error (the other stages are stopped)."""


class LocalExecutor(Executor):
    name = "local"

    def run(self, stages: Sequence[Stage], report: Report) -> dict[str, StageOutcome]:
        from safe_nav_core.progress import progress_bar

        outcomes: dict[str, StageOutcome] = {}
        bar = progress_bar(len(stages), "reproduce", "stage", enabled=self.progress)
        for stage in stages:
            bar.set_description(stage.name)
            outcomes[stage.name] = _execute(stage, self.threads)
            report(stage, outcomes[stage.name])
            bar.update(1)
        bar.close()
        return outcomes


class RayExecutor(Executor):
    name = "ray"

    def __init__(self, threads: int = 1, progress: bool = False, address: str | None = None) -> None:
        super().__init__(threads, progress)
        self.address = address

    def _connect(self) -> Any:
        try:
            import ray
        except ImportError as err:
            raise RuntimeError("the ray executor needs Ray: pip install -e \".[ray]\" (or pip install "
                               "'ray[default]')") from err
        if not ray.is_initialized():
            ray.init(address=self.address, include_dashboard=False, log_to_driver=False,
                     ignore_reinit_error=True)
        return ray

    def run(self, stages: Sequence[Stage], report: Report) -> dict[str, StageOutcome]:
        ray = self._connect()

        def task(stage: Stage, threads: int, *_upstream: StageOutcome) -> StageOutcome:
            return _execute(stage, threads)

        remote = ray.remote(task)
        refs: dict[str, Any] = {}
        for stage in stages:  # the plan's order puts every producer before its consumers
            upstream = [refs[name] for name in stage.after]
            refs[stage.name] = remote.options(num_cpus=stage.cpus, name=stage.name, max_retries=0).remote(
                stage, self.threads, *upstream)
        by_ref = {ref: stage for stage, ref in zip(stages, refs.values(), strict=True)}
        outcomes: dict[str, StageOutcome] = {}
        pending = list(by_ref)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                stage = by_ref[done[0]]
                try:
                    outcomes[stage.name] = ray.get(done[0])
                except ray.exceptions.RayTaskError as err:  # the stage's own exception, not Ray's wrapper
                    cause = getattr(err, "cause", None)
                    raise (cause if isinstance(cause, BaseException) else err) from None
                report(stage, outcomes[stage.name])
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return {stage.name: outcomes[stage.name] for stage in stages}


EXECUTORS = {"local": LocalExecutor, "ray": RayExecutor}


def make_executor(name: str, threads: int = 1, progress: bool = False,
                  address: str | None = None) -> Executor:
    if name == "local":
        if address is not None:
            raise ValueError("--address is for the ray executor: add --executor ray")
        return LocalExecutor(threads, progress)
    if name == "ray":
        return RayExecutor(threads, progress, address)
    raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, not {name!r}")
