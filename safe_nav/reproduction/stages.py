"""The reproduce stages: data -> model -> policy -> verify -> ground truth per controller, then figures.

Each builder returns a :class:`~safe_nav.reproduction.cache.Stage` whose config, inputs and code version
make its cache key. Every model folder is a run folder (:mod:`safe_nav.runs`); verification and ground
truth go through the same run-folder API as ``safe-nav verify``.

Layout (``--out``, default ``results/``)::

    results/<env>/model_<N>/env_config.json, data.npz, model.pt, model_report.json, error_bound.json,
                            policy_ep<K>.zip, policy_report.json,
                            verify_ep<K>/verification.json + .npz   (the verifier's SafetyReport)
                            verify_ep<K>/report.json + .npz          (the same, with ground truth filled)
                            verify_ep<K>/ground_truth.npz            (starts, true labels, claimed S_safe)
    results/<env>/figures/*.png
    results/tables/table1_validation_std.{md,csv}, controllers.{md,csv}, stage_times.{md,csv}
    results/summary.json

Each stage writes into a fresh folder that is put in place only once its outputs are complete
(:data:`~safe_nav.reproduction.cache.FolderMode`): the safe set, the figures and a sweep's report folders
are written whole and swapped in; a controller's verification folder is swapped in whole with the files of
its other stage kept; a model folder, which other stages fill beside it, gets a stage's files once they
are all written.
"""

from __future__ import annotations

import os
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav.reproduction.cache import (
    TRAINING_PACKAGES,
    VERIFIER_PACKAGES,
    Stage,
    code_version,
    link_stages,
    write_json,
)
from safe_nav.reproduction.figures import figure_names, figure_writer, figures_code
from safe_nav.reproduction.naming import (
    closed_loop_bound_name,
    controller_bound,
    controller_bound_file,
    controller_file,
    controller_folder,
    controller_folder_name,
    controller_inputs,
    controller_policy,
    model_folder,
    variant_suffix,
)
from safe_nav.reproduction.plan import EnvPlan, ReproduceConfig, Seeds, Variant
from safe_nav.runs import MODEL_REPORT, check_ground_truth, load_run, verify_policy

# The cores a verification keeps busy (numba's parallel stages on a large grid), a scheduling hint.
VERIFY_CPUS = min(2, os.cpu_count() or 1)


def model_config(plan: EnvPlan) -> Any:
    from training.model import ModelConfig

    cfg = ModelConfig(ensemble=plan.model_ensemble)
    return replace(cfg, epochs=plan.model_epochs) if plan.model_epochs is not None else cfg


def policy_config(plan: EnvPlan) -> Any:
    from training.agent import PolicyConfig

    cfg = PolicyConfig.paper(episodes=tuple(plan.episodes))  # the Results tables' SAC, unchanged
    if plan.policy_n_envs is not None:
        cfg = replace(cfg, n_envs=plan.policy_n_envs)
    if plan.policy_learning_starts is not None:
        cfg = replace(cfg, learning_starts=plan.policy_learning_starts)
    return cfg


def data_stage(plan: EnvPlan, n: int, folder: Path, seeds: Seeds) -> Stage:
    """Random transitions over the arena (``training.collect_random``) and the folder's env record."""
    config = {
        "env_id": plan.env_id,
        "samples": n,
        "seed": seeds.data,
        "episode_steps": plan.collect_episode_steps,
        **({} if plan.env_config is None else {"env_config": plan.env_config}),
        "code": code_version(TRAINING_PACKAGES, data_stage),
    }

    def run(out: Path) -> dict[str, Any]:
        from training.data import collect_random
        from training.envs import record_run_env

        env = plan.make_env()
        try:
            record_run_env(folder, env, plan.env_id, into=out)  # the folder's record checked, then kept
        finally:
            env.close()
        data = collect_random(plan.env_id, n, seed=seeds.data, episode_steps=plan.collect_episode_steps,
                              config=plan.env_config)
        data.save(out / "data.npz")
        return {"counts": data.counts}

    return Stage(f"{plan.folder_name}/model_{n}/data", folder, config, [], ["env_config.json", "data.npz"],
                 run, mode="run")


def model_stage(plan: EnvPlan, n: int, folder: Path, seeds: Seeds) -> Stage:
    """The learnt model and its bounds on the validation split (``training.mbrl.fit_and_save_model``)."""
    mcfg = model_config(plan)
    config = {"model": asdict(mcfg), "seed": seeds.model, "alpha": plan.alpha,
              "code": code_version(TRAINING_PACKAGES, model_stage)}

    def run(out: Path) -> dict[str, Any]:
        from training.data import TransitionData
        from training.mbrl import fit_and_save_model

        data = TransitionData.load(folder / "data.npz", env_id=plan.env_id, env_config=plan.env_config)
        _, _, summary = fit_and_save_model(data, out, mcfg, seeds.model, plan.alpha)
        return {"val_std": summary["val_std"], "val_mse": summary["val_mse"]}

    return Stage(f"{plan.folder_name}/model_{n}/model", folder, config, [folder / "data.npz"],
                 ["model.pt", "error_bound.json", MODEL_REPORT], run, mode="run")


def policy_stage(plan: EnvPlan, n: int, folder: Path, seeds: Seeds, progress: bool = False) -> Stage:
    """One SAC run on the learnt model, checkpointed after each of ``plan.episodes`` episodes."""
    from training.agent import checkpoint_name

    pcfg = policy_config(plan)
    config = {"policy": asdict(pcfg), "seed": seeds.policy,
              "code": code_version(TRAINING_PACKAGES, policy_stage)}
    outputs = [checkpoint_name(k) for k in plan.episodes] + ["policy_report.json"]

    def run(out: Path) -> dict[str, Any]:
        from training.agent import train_policy
        from training.model import LearnedModel

        model = LearnedModel.load(folder / "model.pt", env_id=plan.env_id, env_config=plan.env_config)
        _, report = train_policy(model, out, pcfg, seed=seeds.policy, progress=progress)
        if report.interrupted:
            raise KeyboardInterrupt
        summary = asdict(report)
        # the checkpoints where they will be once moved in, not in the fresh folder written now
        summary["checkpoints"] = {k: str(folder / Path(v).name) for k, v in summary["checkpoints"].items()}
        write_json(out / "policy_report.json", summary)
        keys = ("episodes", "timesteps", "mean_return_last100", "collisions_per_episode_last100",
                "success_rate_last100")
        return {k: summary[k] for k in keys}

    return Stage(f"{plan.folder_name}/model_{n}/policy", folder, config, [folder / "model.pt"], outputs, run,
                 mode="run")


def calibrate_stage(plan: EnvPlan, n: int, controller: str, model_dir: Path, seeds: Seeds) -> Stage:
    """The controller's closed-loop bound: ``calibration_episodes`` real-env episodes from S0, 30 % held
    out (``training.calibration``), written as ``error_bound_<policy stem>.json`` beside the model."""
    out = closed_loop_bound_name(controller)
    config = {"episodes": plan.calibration_episodes, "alpha": plan.alpha, "holdout": 0.3, "seed": seeds.data,
              "code": code_version(TRAINING_PACKAGES, calibrate_stage, controller_policy)}
    inputs = controller_inputs(model_dir, controller, model_dir / "error_bound.json")

    def run(_out: Path) -> dict[str, Any]:  # "direct": one file, written atomically into model_dir
        from training.calibration import CalibrationConfig, calibrate_policy, save_result

        with load_run(model_dir, env_id=plan.env_id) as loaded:
            policy = controller_policy(loaded, controller)
            cfg = CalibrationConfig(episodes=plan.calibration_episodes, holdout_fraction=0.3,
                                    alpha=plan.alpha)
            rng = np.random.default_rng(seeds.data)
            result = calibrate_policy(loaded.model, policy, loaded.env, rng, cfg)
            extra = {"seed": seeds.data, "alpha": plan.alpha, "holdout_fraction": 0.3, "starts": "S0"}
            from verifier.fingerprint import policy_fingerprint

            save_result(model_dir / out, result, loaded.model, model_dir / "model.pt",
                        model_dir / (controller_file(controller) or controller), extra,
                        model_dir / "error_bound.json", policy_fingerprint(policy, loaded.geometry))
        return {"summary": {k: v for k, v in result.summary().items() if k != "coverage"}}

    return Stage(f"{plan.folder_name}/model_{n}/calibrate_{controller}", model_dir, config, inputs, [out],
                 run, mode="direct")


def verify_stage(plan: EnvPlan, n: int, controller: str, folder: Path, variant: Variant | None = None,
                 progress: bool = False) -> Stage:
    """FRT over the augmented learnt model and the true dynamics, BRTs, verdict (``safe_nav.runs``), with
    the plan's bound (``variant`` None) or a variant's."""
    model_dir = folder.parent
    kind = plan.bound_kind if variant is None else variant.kind
    grid = plan.grid if variant is None or variant.grid is None else variant.grid
    bound_file = controller_bound_file(model_dir, controller, variant)
    config = {"grid": grid, "scheme": plan.scheme, "horizon": plan.horizon, "bound": kind,
              "code": code_version(VERIFIER_PACKAGES, verify_stage, verify_policy, controller_policy)}
    inputs = controller_inputs(model_dir, controller, bound_file)

    def run(out: Path) -> dict[str, Any]:
        from verifier import SolverSettings

        with load_run(model_dir, env_id=plan.env_id) as loaded:
            policy = controller_policy(loaded, controller)
            bound = controller_bound(loaded, controller, kind, bound_file, policy)
            report = verify_policy(loaded, policy, bound, grid=grid, horizon=plan.horizon,
                                   solver=SolverSettings(scheme=plan.scheme), progress=progress)
        report.save(out / "verification.json")
        return {"verdict": report.verdict, "hit_obstacles": report.hit_obstacles,
                "safe_fraction": report.safe_fraction, "timings": report.timings}

    return Stage(controller_folder_name(plan, n, controller, variant), folder,
                 config, inputs, ["verification.json", "verification.npz"], run, cpus=VERIFY_CPUS,
                 mode="shared")


def ground_truth_stage(plan: EnvPlan, n: int, controller: str, folder: Path, seeds: Seeds,
                       variant: Variant | None = None) -> Stage:
    """True-dynamics rollouts from S0 (with the bound's coverage on them) and adversarial rollouts of the
    augmented model (``safe_nav.runs``)."""
    model_dir = folder.parent
    kind = plan.bound_kind if variant is None else variant.kind
    bound_file = controller_bound_file(model_dir, controller, variant)
    config = {
        "starts": plan.gt_starts,
        "seed": seeds.ground_truth,
        "adversarial_sequences": plan.adversarial_sequences,
        "bound": kind,
        "code": code_version(VERIFIER_PACKAGES, ground_truth_stage, check_ground_truth, controller_policy),
    }
    inputs = controller_inputs(model_dir, controller, bound_file) + [folder / "verification.json",
                                                                      folder / "verification.npz"]

    def run(out: Path) -> dict[str, Any]:
        from safe_nav_core.io import atomic_write
        from verifier.report import SafetyReport

        report = SafetyReport.load(folder / "verification.json")
        with load_run(model_dir, env_id=plan.env_id) as loaded:
            policy = controller_policy(loaded, controller)
            bound = controller_bound(loaded, controller, kind, bound_file, policy)
            truth = check_ground_truth(loaded, report, policy, bound, starts=plan.gt_starts,
                                       seed=seeds.ground_truth,
                                       adversarial_sequences=plan.adversarial_sequences)
            claimed = report.is_safe_start(truth.starts, geometry=loaded.geometry)
        atomic_write(out / "ground_truth.npz", lambda tmp: np.savez_compressed(
            tmp, starts=truth.starts, unsafe=truth.unsafe, claimed=claimed))
        report.save(out / "report.json")
        return {"ground_truth": report.ground_truth, "adversarial": report.adversarial}

    return Stage(f"{plan.folder_name}/model_{n}/ground_truth_{controller}{plan.tag}{variant_suffix(variant)}",
                 folder, config, inputs, ["report.json", "report.npz", "ground_truth.npz"], run,
                 mode="shared")


def safe_set_stage(plan: EnvPlan, n: int, model_dir: Path) -> Stage:
    """The maximal safe set S* of the model with its validation 3-sigma bound, on the controllers' grid
    when ``plan.safe_set_grid`` is theirs (then every controller's coverage of S* n S0 is measured)."""
    folder = model_dir / "safe_set"
    config = {"grid": plan.safe_set_grid, "bound": plan.bound_kind, "actions": plan.safe_set_actions,
              "scheme": plan.scheme, "horizon": plan.horizon,
              "code": code_version(VERIFIER_PACKAGES, safe_set_stage)}
    inputs = [model_dir / "env_config.json", model_dir / "model.pt", model_dir / "error_bound.json"]

    def run(out: Path) -> dict[str, Any]:
        from verifier import SolverSettings
        from verifier.maximal_safe_set import action_lattice, safe_set

        with load_run(model_dir, env_id=plan.env_id) as loaded:
            bound = loaded.bound(plan.bound_kind, calibration="validation")
            lattice = plan.safe_set_actions
            actions = None if lattice is None else action_lattice(loaded.env, *lattice)
            report = safe_set(loaded.env, loaded.model, bound, actions=actions, grid=plan.safe_set_grid,
                              horizon=plan.horizon, solver=SolverSettings(scheme=plan.scheme))
        report.save(out / "safe_set.json")
        return {"s0_fraction": report.s0_fraction, "actions": len(report.actions), "timings": report.timings}

    return Stage(f"{plan.folder_name}/model_{n}/safe_set", folder, config, inputs,
                 ["safe_set.json", "safe_set.npz"], run, cpus=VERIFY_CPUS, mode="own")


def figures_stage(plan: EnvPlan, env_dir: Path) -> Stage:
    """The env's figures from every controller's report (:mod:`safe_nav.reproduction.figures`)."""
    folder = env_dir / f"figures{plan.tag}"
    inputs = []
    for n in plan.samples:
        for c in plan.controllers:
            for variant in (None, *plan.variants):
                v = controller_folder(env_dir.parent, plan, n, c, variant)
                inputs += [v / "report.json", v / "report.npz", v / "ground_truth.npz"]
        if plan.safe_set_grid is not None:
            inputs += [model_folder(env_dir, n) / "safe_set" / f"safe_set.{ext}" for ext in ("json", "npz")]
    writer = figure_writer(plan)
    config = {"env_id": plan.env_id, "samples": plan.samples, "episodes": plan.episodes,
              "code": figures_code(writer)}

    def run(out: Path) -> dict[str, Any]:
        return {"figures": writer(plan, env_dir, out)}

    return Stage(f"{plan.folder_name}/figures{plan.tag}", folder, config, inputs, figure_names(plan), run,
                 mode="own")


def plan_stages(plan: EnvPlan, out: Path, seeds: Seeds, figures: bool = True,
                progress: bool = False, prefix: str = "") -> list[Stage]:
    """The stages of one env's plan, in an order where each stage's inputs come before it (their names
    prefixed by ``prefix``)."""
    stages: list[Stage] = []
    env_dir = Path(out) / plan.folder_name
    for n in plan.samples:
        model_dir = model_folder(env_dir, n)
        stages.append(data_stage(plan, n, model_dir, seeds))
        stages.append(model_stage(plan, n, model_dir, seeds))
        stages.append(policy_stage(plan, n, model_dir, seeds, progress))
        if plan.safe_set_grid is not None:
            stages.append(safe_set_stage(plan, n, model_dir))
        for c in plan.controllers:
            if any(v.calibration == "closed_loop" for v in plan.variants):
                stages.append(calibrate_stage(plan, n, c, model_dir, seeds))
            for variant in (None, *plan.variants):
                vdir = controller_folder(out, plan, n, c, variant)
                stages.append(verify_stage(plan, n, c, vdir, variant, progress))
                stages.append(ground_truth_stage(plan, n, c, vdir, seeds, variant))
    if figures:
        stages.append(figures_stage(plan, env_dir))
    for stage in stages:
        stage.name = prefix + stage.name
    return stages


def merge_stages(stages: list[Stage]) -> list[Stage]:
    """The stages once each, with ``after`` set: two plans that differ only in their verification (a
    sweep's bounds and grids) share their data, model and policy stages, which must then be the same
    stage (same folder, config and outputs); anything else under one name is an error."""
    unique: dict[str, Stage] = {}
    for stage in stages:
        seen = unique.get(stage.name)
        if seen is None:
            unique[stage.name] = stage
        elif (seen.folder, seen.config, seen.outputs) != (stage.folder, stage.config, stage.outputs):
            raise ValueError(f"two different stages named {stage.name!r}: give their plans distinct tags")
    return link_stages(list(unique.values()))


def build_stages(config: ReproduceConfig) -> list[Stage]:
    """Every stage of the plan, in an order where each stage's inputs come before it, with ``after``
    set to the stages it waits for."""
    stages = [s for plan in config.plans for s in plan_stages(plan, config.out, config.seeds, config.figures,
                                                                   config.progress, config.stage_prefix)]
    return merge_stages(stages)


def run_verify_stage(run_dir: Path, policy: str, bound_kind: str, grid: int | None, folder: Path,
                     name: str, *, scheme: str = "weno5", gt_starts: int = 2000, seed: int = 0,
                     calibration: str = "validation") -> Stage:
    """Verify one policy of an existing run folder (a sweep over checkpoints trained elsewhere) and check
    it against ground truth; writes ``report.json`` (+ .npz) into ``folder``, never into the run folder."""
    run_dir = Path(run_dir)
    config = {"run": str(run_dir.resolve()), "policy": policy, "bound": bound_kind, "grid": grid,
              "scheme": scheme, "gt_starts": gt_starts, "seed": seed, "calibration": calibration,
              "code": code_version(VERIFIER_PACKAGES, run_verify_stage, verify_policy, check_ground_truth)}
    bound_file = run_dir / "error_bound.json"
    if calibration == "auto":
        from training.error_bound import path_for

        bound_file = path_for(run_dir, run_dir / policy)
    inputs = [run_dir / "model.pt", bound_file, run_dir / policy]
    if (run_dir / "env_config.json").is_file():
        inputs.append(run_dir / "env_config.json")

    def run(out: Path) -> dict[str, Any]:
        from verifier import SolverSettings

        with load_run(run_dir) as loaded:
            pol = loaded.policy(policy)
            bound = loaded.bound(bound_kind, policy, calibration)
            report = verify_policy(loaded, pol, bound, grid=grid, solver=SolverSettings(scheme=scheme),
                                   seed=seed)
            if gt_starts > 0:
                check_ground_truth(loaded, report, pol, bound, starts=gt_starts, seed=seed)
        report.save(out / "report.json")
        return {"verdict": report.verdict, "safe_fraction": report.safe_fraction}

    return Stage(name, folder, config, inputs, ["report.json", "report.npz"], run, cpus=VERIFY_CPUS,
                 mode="own")
