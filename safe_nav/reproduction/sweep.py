"""``safe-nav sweep``: many verifications from one file, cached like reproduce, on any executor.

A sweep file (YAML, read with ``yaml.safe_load``, or JSON) names the grid of runs::

    out: sweeps/land               # where everything goes
    envs: [SafeLandNav-v0]         # train from scratch: the reproduce stages of each env ...
    samples: [300, 1000]           # ... on these model sizes,
    seeds: [0, 1]                  # ... these seeds (data, model, policy and ground truth),
    episodes: [100, 600]           # ... these policy checkpoints
    bounds: [3sigma, conformal]    # every controller verified with each bound kind
    grids: [null, 101]             # ... on each grid (null: the env's default, 201 / 81)
    gt_starts: 2000
    quick: false                   # the quick plan's sizes (CI)
    runs: [runs/SafeLandNav-v0/n1000-seed0]   # and/or: verify the checkpoints of existing run folders

Each (env, seed) is a reproduce plan whose bound/grid variants share the data, model and policy stages;
each existing run folder gives one verification stage per (checkpoint, bound, grid), written under
``out/runs/`` (a sweep never writes into a run folder). All the stages go to one executor, so with
``--executor ray`` the verifications of every seed and grid run side by side. ``sweep_summary.csv`` and
``.md`` hold one row per report: verdict, S_safe / S0, ground truth, held-out coverage and times.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from safe_nav.options import BOUND_KINDS, DEFAULT_BOUND_KIND, SCHEMES
from safe_nav.reproduction.cache import Stage, write_json
from safe_nav.reproduction.executors import make_executor
from safe_nav.reproduction.naming import controller_folder
from safe_nav.reproduction.pipeline import collect_results, log_stage
from safe_nav.reproduction.plan import EXECUTORS, ReproduceConfig, Seeds, default_plan
from safe_nav.reproduction.stages import merge_stages, plan_stages, run_verify_stage
from safe_nav.reproduction.tables import write_table

SUMMARY_COLUMNS = (
    ("source", "source"), ("env", "env"), ("seed", "seed"), ("samples", "samples"), ("policy", "policy"),
    ("bound", "bound"), ("grid", "grid"), ("verdict", "verdict"), ("safe_fraction", "S_safe / S0"),
    ("gt_verdict", "G.T. verdict"), ("gt_safe_fraction", "G.T. safe / S0"), ("false_safe", "false safe"),
    ("step_coverage", "held-out step coverage"), ("episode_coverage", "held-out episode coverage"),
    ("verify_s", "verify (s)"), ("ground_truth_s", "ground truth (s)"), ("report", "report"),
)


@dataclass(frozen=True)
class SweepConfig:
    """A sweep (see the module docstring); :meth:`load` reads and checks a sweep file."""

    out: Path = Path("sweeps/default")
    envs: tuple[str, ...] = ()
    samples: tuple[int, ...] = (1000,)
    seeds: tuple[int, ...] = (0,)
    episodes: tuple[int, ...] = (100, 300, 600)
    bounds: tuple[str, ...] = ("3sigma",)
    grids: tuple[int | None, ...] = (None,)
    gt_starts: int = 2000
    quick: bool = False
    runs: tuple[Path, ...] = ()
    scheme: str = "weno5"
    threads: int = 1
    progress: bool = False
    executor: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        bad = [b for b in self.bounds if b not in BOUND_KINDS]
        if bad:
            raise ValueError(f"sweep bounds {bad} unknown; choose from {', '.join(BOUND_KINDS)}")
        if self.executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, not {self.executor!r}")
        for name, least in (("samples", 1), ("seeds", 0), ("episodes", 1)):
            values = getattr(self, name)
            if not values or any(not isinstance(v, int) or isinstance(v, bool) or v < least for v in values):
                what = "non-negative" if least == 0 else "positive"
                raise ValueError(f"sweep {name} must be a non-empty list of {what} integers, got "
                                 f"{list(values)}")
        if any(g is not None and (not isinstance(g, int) or g < 8) for g in self.grids) or not self.grids:
            raise ValueError(f"sweep grids must be null or integers >= 8, got {list(self.grids)}")
        if not isinstance(self.gt_starts, int) or isinstance(self.gt_starts, bool) or self.gt_starts < 0:
            raise ValueError(f"sweep gt_starts must be a non-negative integer, got {self.gt_starts!r}")
        if not isinstance(self.quick, bool):
            raise ValueError(f"sweep quick must be true or false, got {self.quick!r}")
        if self.scheme not in SCHEMES:
            raise ValueError(f"sweep scheme must be one of {', '.join(SCHEMES)}, got {self.scheme!r}")
        if not self.envs and not self.runs:
            raise ValueError("a sweep needs envs (to train) or runs (existing run folders), or both")
        for env in self.envs:
            default_plan(env)  # raises for an env without a plan
        for run in self.runs:
            if not (Path(run) / "model.pt").is_file():
                raise FileNotFoundError(f"sweep run folder {run} has no model.pt")
            out, folder = Path(self.out).resolve(), Path(run).resolve()
            if out == folder or folder in out.parents:
                raise ValueError(f"sweep out {self.out} is (or lies inside) the run folder {run}, which a "
                                 "sweep only reads: choose another out folder")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SweepConfig:
        """Read a sweep file (``.yaml``/``.yml`` with ``yaml.safe_load``, else JSON); unknown keys and
        wrong types are a ``ValueError`` that names the file."""
        path = Path(path)
        text = path.read_text(encoding="utf-8")
        try:
            if path.suffix in (".yaml", ".yml"):
                import yaml

                raw = yaml.safe_load(text)
            else:
                raw = json.loads(text)
        except Exception as err:  # any parse error: name the file
            raise ValueError(f"{path}: not a valid sweep file ({err})") from err
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: a sweep file holds a mapping of settings, not {type(raw).__name__}")
        known = {f.name for f in fields(cls)} - {"threads", "progress", "executor", "address"}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ValueError(f"{path}: unknown sweep settings {unknown}; known: {sorted(known)}")
        kwargs: dict[str, Any] = {}
        for key, value in raw.items():
            if key in ("out",):
                if not isinstance(value, str) or not value:
                    raise ValueError(f"{path}: sweep out must be a folder path (a string), got {value!r}")
                kwargs[key] = Path(value)
            elif key == "runs":
                kwargs[key] = tuple(Path(v) if Path(v).is_absolute() else path.parent / v
                                    for v in _as_list(value, key, path))
            elif key in ("envs", "samples", "seeds", "episodes", "bounds", "grids"):
                kwargs[key] = tuple(_as_list(value, key, path))
            else:
                kwargs[key] = value
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: {err}") from err

    def tag(self, bound: str, grid: int | None) -> str:
        """The folder suffix of one bound/grid variant ("" for 3sigma, the default kind, on the default
        grid)."""
        return ("" if bound == DEFAULT_BOUND_KIND else f"_{bound}") + ("" if grid is None else f"_grid{grid}")

    def reproduce_configs(self) -> list[ReproduceConfig]:
        """One reproduce config per seed: every env, with a plan per bound/grid variant."""
        configs = []
        for seed in self.seeds:
            plans = []
            for env in self.envs:
                base = replace(default_plan(env, self.quick), samples=tuple(self.samples),
                               episodes=tuple(self.episodes), gt_starts=self.gt_starts, scheme=self.scheme,
                               baselines=(), variants=(), safe_set_grid=None)
                for bound in self.bounds:
                    for grid in self.grids:
                        plans.append(replace(base, bound_kind=bound, grid=base.grid if grid is None else grid,
                                             tag=self.tag(bound, grid)))
            configs.append(ReproduceConfig(out=self.out / f"seed{seed}", plans=tuple(plans),
                                           seeds=Seeds(seed, seed, seed, seed), quick=self.quick,
                                           threads=self.threads, progress=False, figures=False,
                                           executor=self.executor, address=self.address,
                                           stage_prefix=f"seed{seed}/"))
        return configs

    def run_stages(self) -> list[tuple[dict[str, Any], Stage]]:
        """The verification stages of the existing run folders, with their summary keys."""
        out = []
        for i, run in enumerate(self.runs):
            run = Path(run)
            names = [f"policy_ep{k}.zip" for k in self.episodes]
            checkpoints = [name for name in names if (run / name).is_file()]
            if not checkpoints:
                raise FileNotFoundError(f"sweep run folder {run} has none of the checkpoints {names}")
            for policy in checkpoints:
                for bound in self.bounds:
                    for grid in self.grids:
                        variant = self.tag(bound, grid) or f"_{DEFAULT_BOUND_KIND}"
                        rel = f"runs/{i:02d}-{run.name}/{Path(policy).stem}{variant}"
                        stage = run_verify_stage(run, policy, bound, grid, self.out / rel, rel,
                                                 scheme=self.scheme, gt_starts=self.gt_starts,
                                                 seed=self.seeds[0])
                        out.append(({"source": str(run), "seed": self.seeds[0], "policy": policy,
                                     "bound": bound, "grid": grid}, stage))
        return out


def _as_list(value: Any, key: str, path: Path) -> list[Any]:
    if isinstance(value, (list, tuple)):
        return list(value)
    if isinstance(value, (str, int)) or value is None:
        return [value]
    raise ValueError(f"{path}: {key} must be a list, got {type(value).__name__}")


@dataclass
class SweepResult:
    config: SweepConfig
    rows: list[dict[str, Any]]
    csv_path: Path
    md_path: Path
    markdown: str
    stages_total: int
    stages_cached: int
    seconds: float


def _row(keys: dict[str, Any], report_path: Path, stage_seconds: float, gt_seconds: float | None) -> dict:
    report = json.loads(report_path.read_text())
    gt = report.get("ground_truth") or {}
    cov = gt.get("coverage") or {}
    return keys | {
        "env": report.get("env_id"),
        "verdict": report.get("verdict"),
        "safe_fraction": report.get("safe_fraction"),
        "gt_verdict": gt.get("verdict"),
        "gt_safe_fraction": gt.get("true_safe_fraction"),
        "false_safe": gt.get("false_safe"),
        "step_coverage": cov.get("step_coverage"),
        "episode_coverage": cov.get("episode_coverage"),
        "verify_s": round(stage_seconds, 2),
        "ground_truth_s": None if gt_seconds is None else round(gt_seconds, 2),
        "report": str(report_path),
    }


def run_sweep(config: SweepConfig) -> SweepResult:
    """Run (or reuse) every stage of the sweep on its executor; write ``sweep_summary.{csv,md}`` and
    ``sweep_summary.json`` into ``config.out``."""
    t0 = time.perf_counter()
    config.out.mkdir(parents=True, exist_ok=True)
    repro = config.reproduce_configs() if config.envs else []
    stages: list[Stage] = [s for rc in repro for plan in rc.plans
                           for s in plan_stages(plan, rc.out, rc.seeds, figures=False,
                                                prefix=rc.stage_prefix)]
    run_items = config.run_stages()
    stages = merge_stages(stages + [stage for _, stage in run_items])
    executor = make_executor(config.executor, config.threads, config.progress, config.address)
    outcomes = executor.run(stages, log_stage(False))
    seconds = {name: float(o.stamp["seconds"]) for name, o in outcomes.items()}

    rows = []
    for rc in repro:
        result = collect_results(rc, stages, outcomes, t0)
        by_plan = {(p.folder_name, p.tag): p for p in rc.plans}
        for plan in by_plan.values():
            for c in result.controllers:
                if c.report_path.parent != controller_folder(rc.out, plan, c.samples, c.controller):
                    continue
                keys = {"source": "trained", "seed": rc.seeds.data, "samples": c.samples,
                        "policy": f"policy_{c.controller}.zip", "bound": plan.bound_kind, "grid": plan.grid}
                rows.append(_row(keys, c.report_path, c.stage_seconds["verify"],
                                 c.stage_seconds["ground_truth"]))
    for keys, stage in run_items:
        rows.append(_row(keys | {"samples": None}, stage.folder / "report.json", seconds[stage.name], None))

    csv_path, md_path = write_table(config.out / "sweep_summary", rows, SUMMARY_COLUMNS)
    markdown = md_path.read_text()
    write_json(config.out / "sweep_summary.json", {"rows": rows, "seconds": time.perf_counter() - t0,
                                                    "executor": config.executor})
    cached = sum(o.cached for o in outcomes.values())
    return SweepResult(config, rows, csv_path, md_path, markdown, len(stages), cached,
                       time.perf_counter() - t0)


__all__ = ["SweepConfig", "SweepResult", "run_sweep"]
