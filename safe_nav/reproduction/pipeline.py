"""``reproduce(config)``: run (or reuse) every stage of a plan, then write the tables and ``summary.json``.

Each controller is verified (FRT over the augmented learnt model and over the true dynamics, BRT per
obstacle and of the union) and checked against ground truth (true-dynamics rollouts and adversarial
rollouts of the augmented model); then the figures (:mod:`~safe_nav.reproduction.figures`), the tables
(:mod:`~safe_nav.reproduction.tables`) and ``summary.json``. The stages and their cache are in
:mod:`~safe_nav.reproduction.stages` and :mod:`~safe_nav.reproduction.cache`; who runs them in
:mod:`~safe_nav.reproduction.executors`.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from safe_nav.reproduction import tables
from safe_nav.reproduction.cache import Stage, StageRecord, write_json
from safe_nav.reproduction.executors import StageOutcome, make_executor
from safe_nav.reproduction.figures import figure_names
from safe_nav.reproduction.naming import controller_folder, model_folder
from safe_nav.reproduction.plan import ReproduceConfig
from safe_nav.reproduction.stages import build_stages
from safe_nav.runs import MODEL_REPORT

log = logging.getLogger("safe_nav.reproduction")


@dataclass
class ControllerResult:
    """One verification of one controller: where its report is, and the numbers the tables show.

    ``controller``: ``ep<K>`` (the SAC checkpoint after K episodes) or a baseline (``goal``);
    ``variant``: "" for the main verification (the plan's bound on the validation split), else the
    variant's suffix (``_local``, ``_local_closedloop``); ``coverage``: the share of S* n S0 that its
    S_safe covers (None without a safe set on the same grid).
    """

    env_id: str
    samples: int
    controller: str
    report_path: Path
    ground_truth_path: Path
    stage_seconds: dict[str, float]
    variant: str = ""
    coverage: float | None = None

    @property
    def episodes(self) -> int | None:
        return int(self.controller[2:]) if self.controller.startswith("ep") else None


@dataclass
class ReproduceResult:
    config: ReproduceConfig
    stages: list[StageRecord]
    controllers: list[ControllerResult]
    models: dict[str, dict[int, dict[str, Any]]]  # env -> samples -> train/bound summary
    figures: list[Path]
    tables: list[Path]
    summary_path: Path
    seconds: float

    @property
    def all_cached(self) -> bool:
        return all(s.cached for s in self.stages)


def log_stage(progress: bool) -> Any:
    """The executors' report of a finished stage: one log line (above the progress bar in a terminal)."""
    def report(stage: Stage, outcome: StageOutcome) -> None:
        line = f"{stage.name:<48s} {'cached' if outcome.cached else 'done':>6s}  {outcome.seconds:8.2f} s" + (
            f"  (computed in {outcome.stamp['seconds']:.1f} s)" if outcome.cached else "")
        from safe_nav_core.progress import interactive

        if progress and interactive():  # above the bar; without a terminal the bar is lines of the log
            from tqdm.auto import tqdm

            tqdm.write(line)
        else:
            log.info(line)

    return report


def _safe_set(model_dir: Path) -> Any:
    from verifier.maximal_safe_set import SafeSetReport

    return SafeSetReport.load(model_dir / "safe_set" / "safe_set.json")


def _coverage(folder: Path, star: Any) -> float | None:
    """The share of S* n S0 the report's S_safe covers (None: no S*, or S* on another grid)."""
    if star is None:
        return None
    from verifier.maximal_safe_set import coverage
    from verifier.report import SafetyReport

    report = SafetyReport.load(folder / "report.json")
    if list(report.grid_shape) != list(star.grid_shape):
        return None
    return coverage(report, star, check_bound=False)


def reproduce(config: ReproduceConfig) -> ReproduceResult:
    """Run (or reuse) every stage of ``config``'s plan on its executor, then write the tables and
    ``summary.json``."""
    t_start = time.perf_counter()
    Path(config.out).mkdir(parents=True, exist_ok=True)
    stages = build_stages(config)
    executor = make_executor(config.executor, config.threads, config.progress, config.address)
    outcomes = executor.run(stages, log_stage(config.progress and config.executor == "local"))
    return collect_results(config, stages, outcomes, t_start)


def collect_results(config: ReproduceConfig, stages: list[Stage], outcomes: dict[str, StageOutcome],
                    t_start: float) -> ReproduceResult:
    """Read back what the stages of ``config`` wrote, write the tables and ``summary.json``."""
    out = Path(config.out)
    stages = [s for s in stages if s.name in outcomes]
    records = [StageRecord(s.name, outcomes[s.name].cached, outcomes[s.name].seconds,
                           float(outcomes[s.name].stamp.get("seconds", 0.0))) for s in stages]
    seconds = {name: float(o.stamp["seconds"]) for name, o in outcomes.items()}

    controllers: list[ControllerResult] = []
    models: dict[str, dict[int, dict[str, Any]]] = {}
    figures: list[Path] = []
    for plan in config.plans:
        env, env_dir = plan.folder_name, out / plan.folder_name
        models.setdefault(env, {})
        for n in plan.samples:
            mdir, prefix = model_folder(env_dir, n), f"{config.stage_prefix}{env}/model_{n}"
            models[env][n] = {
                "model_report": json.loads((mdir / MODEL_REPORT).read_text()),
                "error_bound": json.loads((mdir / "error_bound.json").read_text()),
                "policy_report": json.loads((mdir / "policy_report.json").read_text()),
                "seconds": {s: seconds[f"{prefix}/{s}"] for s in ("data", "model", "policy")},
            }
            if plan.safe_set_grid is not None:
                models[env][n]["safe_set"] = json.loads((mdir / "safe_set" / "safe_set.json").read_text())
                models[env][n]["seconds"]["safe_set"] = seconds[f"{prefix}/safe_set"]
            star = _safe_set(mdir) if plan.safe_set_grid is not None else None
            for c in plan.controllers:
                for variant in (None, *plan.variants):
                    vdir = controller_folder(out, plan, n, c, variant)
                    suffix = "" if variant is None else variant.suffix
                    stage_seconds = dict(models[env][n]["seconds"]) | {
                        "verify": seconds[f"{prefix}/verify_{c}{plan.tag}{suffix}"],
                        "ground_truth": seconds[f"{prefix}/ground_truth_{c}{plan.tag}{suffix}"],
                    }
                    if f"{prefix}/calibrate_{c}" in seconds and variant is not None \
                            and variant.calibration == "closed_loop":
                        stage_seconds["calibrate"] = seconds[f"{prefix}/calibrate_{c}"]
                    controllers.append(ControllerResult(env, n, c, vdir / "report.json",
                                                        vdir / "ground_truth.npz", stage_seconds, suffix,
                                                        _coverage(vdir, star)))
        if config.figures:
            figures += [env_dir / f"figures{plan.tag}" / name for name in figure_names(plan)]

    table_paths = tables.write_tables(out / "tables", controllers, models, records)
    result = ReproduceResult(config, records, controllers, models, figures, table_paths, out / "summary.json",
                             time.perf_counter() - t_start)
    write_json(result.summary_path, summary_dict(result))
    result.seconds = time.perf_counter() - t_start
    return result


def summary_dict(result: ReproduceResult) -> dict[str, Any]:
    """Everything in one JSON-able dict: config and seeds, models, controllers (full reports), stages."""
    cfg = result.config
    return {
        "config": {
            "out": str(cfg.out),
            "quick": cfg.quick,
            "threads": cfg.threads,
            "executor": cfg.executor,
            "plans": [asdict(p) for p in cfg.plans],
        },
        "seeds": asdict(cfg.seeds),
        "models": {env: {str(n): m for n, m in ms.items()} for env, ms in result.models.items()},
        "controllers": [
            {
                "row": tables.controller_row(c),
                "variant": c.variant,
                "coverage": c.coverage,
                "report_path": str(c.report_path),
                "report": json.loads(c.report_path.read_text()),
            }
            for c in result.controllers
        ],
        "stages": [asdict(s) for s in result.stages],
        "all_cached": result.all_cached,
        "seconds_this_run": result.seconds,
        "compute_seconds_total": sum(s.compute_seconds for s in result.stages),
        "figures": [str(p) for p in result.figures],
        "tables": [str(p) for p in result.tables],
    }
