"""``safe-nav reproduce``: the paper's experiments (section 4, Appendix A.4-A.5) as one cached pipeline.

Land (SafeLandNav-v0): models on 300, 600 and 1000 random transitions over the arena, each with its error
bound (3 sigma used, the conformal one recorded), ONE SAC run per model checkpointed after 100, 300 and 600
episodes (9 controllers); each controller is verified (FRT over the augmented learnt model and over the
true dynamics, BRT per obstacle and of the union) and checked against ground truth (true-dynamics
rollouts and adversarial rollouts of the augmented model). Aerial (SafeAerialNav-v0): one model on 1000
transitions, one policy, verified on an 81^3 grid. Then the figures, the tables (``verifier.tables``) and
``summary.json``.

Caching: every stage writes its outputs into the run folder plus a stamp ``.<stage>.stamp.json`` beside
them with the stage's config, the sha256 of each input file (the upstream stages' outputs) and of each
output file, and the seconds it took. On a rerun a stage is skipped iff its stamp's key (a hash of its
config and its inputs' hashes) is unchanged and its outputs still exist with the recorded hashes; so
changing a setting, or an upstream output, redoes exactly the stages downstream of it.

Layout (``--out``, default ``results/``)::

    results/<env>/model_<N>/data.npz, model.pt, train_report.json, error_bound.json,
                            policy_ep<K>.zip, policy_report.json,
                            verify_ep<K>/verification.json + .npz   (the verifier's SafetyReport)
                            verify_ep<K>/report.json + .npz          (the same, with ground truth filled)
                            verify_ep<K>/ground_truth.npz            (starts, true labels, claimed S_safe)
    results/<env>/figures/*.png
    results/tables/table1_validation_std.{md,csv}, controllers.{md,csv}, stage_times.{md,csv}
    results/summary.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

LAND = "SafeLandNav-v0"
AERIAL = "SafeAerialNav-v0"
DUBINS = "SafeDubinsNav-v0"
ENV_IDS = (LAND, AERIAL, DUBINS)
STAMP_VERSION = 1


# ------------------------------------------------------------------------------------------- config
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
    if env_id == LAND:
        if quick:
            return EnvPlan(
                LAND,
                samples=(300,),
                episodes=(10, 30),
                grid=61,
                gt_starts=300,
                model_epochs=60,
                policy_learning_starts=300,
            )
        return EnvPlan(LAND, samples=(300, 600, 1000), episodes=(100, 300, 600), grid=201, gt_starts=2000)
    if env_id == AERIAL:
        if quick:
            return EnvPlan(
                AERIAL,
                samples=(300,),
                episodes=(10,),
                grid=31,
                gt_starts=300,
                model_epochs=60,
                policy_learning_starts=300,
            )
        return EnvPlan(AERIAL, samples=(1000,), episodes=(600,), grid=81, gt_starts=2000)
    if env_id == DUBINS:
        if quick:
            return EnvPlan(DUBINS, samples=(300,), episodes=(10,), grid=31, gt_starts=300, model_epochs=60,
                           policy_learning_starts=300)
        return EnvPlan(DUBINS, samples=(1000,), episodes=(600,), grid=81, gt_starts=2000)
    raise ValueError(f"unknown env {env_id!r}; choose from {ENV_IDS}")


@dataclass(frozen=True)
class ReproduceConfig:
    """The whole plan: where to write, which envs, the seeds, and torch's thread count."""

    out: Path = Path("results")
    plans: tuple[EnvPlan, ...] = field(default_factory=lambda: tuple(default_plan(e) for e in ENV_IDS))
    seeds: Seeds = Seeds()
    quick: bool = False
    threads: int = 1
    progress: bool = True
    figures: bool = True

    @classmethod
    def create(
        cls,
        envs: Sequence[str] = ENV_IDS,
        quick: bool = False,
        out: str | os.PathLike[str] = "results",
        **kwargs: Any,
    ) -> ReproduceConfig:
        return cls(out=Path(out), plans=tuple(default_plan(e, quick) for e in envs), quick=quick, **kwargs)


# ------------------------------------------------------------------------------------------- caching
def file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _json_default(obj: Any) -> Any:
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _plain(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays turned into plain Python values."""
    return None if obj is None else json.loads(json.dumps(obj, default=_json_default))


def canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, default=_json_default)


def write_json(path: Path, obj: Any) -> Path:
    from training.io import atomic_write_text

    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


@dataclass
class Stage:
    """One cached step: ``run()`` writes ``outputs`` (paths relative to ``folder``) from ``inputs``."""

    name: str  # unique in the plan, e.g. "SafeLandNav-v0/model_300/policy"
    folder: Path
    config: dict[str, Any]
    inputs: list[Path]
    outputs: list[str]
    run: Callable[[], dict[str, Any] | None]

    @property
    def stamp_path(self) -> Path:
        return self.folder / f".{self.name.rsplit('/', 1)[-1]}.stamp.json"

    def key(self) -> tuple[str, dict[str, str]]:
        inputs = {str(p): file_hash(p) for p in self.inputs}
        digest = hashlib.sha256(canonical({"config": self.config, "inputs": inputs}).encode()).hexdigest()
        return digest, inputs

    def cached_stamp(self) -> dict[str, Any] | None:
        """The stamp if the outputs are up to date with the current config and inputs, else None."""
        try:
            stamp = json.loads(self.stamp_path.read_text())
        except (OSError, json.JSONDecodeError):
            return None
        if stamp.get("version") != STAMP_VERSION or stamp.get("key") != self.key()[0]:
            return None
        for rel, digest in stamp.get("outputs", {}).items():
            p = self.folder / rel
            if not p.is_file() or file_hash(p) != digest:
                return None
        if set(stamp.get("outputs", {})) != set(self.outputs):
            return None
        return stamp

    def execute(self) -> tuple[dict[str, Any], bool]:
        """Run unless cached; returns (stamp, cached)."""
        stamp = self.cached_stamp()
        if stamp is not None:
            return stamp, True
        self.folder.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        info = self.run() or {}
        seconds = time.perf_counter() - t0
        key, inputs = self.key()
        missing = [rel for rel in self.outputs if not (self.folder / rel).is_file()]
        if missing:
            raise RuntimeError(f"stage {self.name} did not write {missing}")
        stamp = {
            "version": STAMP_VERSION,
            "stage": self.name,
            "key": key,
            "config": self.config,
            "inputs": inputs,
            "outputs": {rel: file_hash(self.folder / rel) for rel in self.outputs},
            "seconds": seconds,
            "info": info,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        }
        write_json(self.stamp_path, stamp)
        return stamp, False


# ------------------------------------------------------------------------------------------- result
@dataclass
class StageRecord:
    name: str
    cached: bool
    seconds: float  # wall time of this run (about 0 when cached)
    compute_seconds: float  # what the stage took when it was computed (from its stamp)


@dataclass
class ControllerResult:
    """One verified controller: where its report is, and the numbers the tables show."""

    env_id: str
    samples: int
    episodes: int
    report_path: Path
    ground_truth_path: Path
    stage_seconds: dict[str, float]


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


# ------------------------------------------------------------------------------------------- stages
def _model_config(plan: EnvPlan) -> Any:
    from training.model import ModelConfig

    cfg = ModelConfig()
    return replace(cfg, epochs=plan.model_epochs) if plan.model_epochs is not None else cfg


def _policy_config(plan: EnvPlan) -> Any:
    from training.agent import PolicyConfig

    cfg = PolicyConfig(episodes=tuple(plan.episodes))
    if plan.policy_n_envs is not None:
        cfg = replace(cfg, n_envs=plan.policy_n_envs)
    if plan.policy_learning_starts is not None:
        cfg = replace(cfg, learning_starts=plan.policy_learning_starts)
    return cfg


def _geometry_and_true_step(plan: EnvPlan) -> tuple[Any, Any]:
    env = plan.make_env()
    try:
        return env.unwrapped.geometry, env.unwrapped.true_step
    finally:
        env.close()


def _code_version(*packages: str) -> str:
    """A hash of the sources of ``packages``: a stage's key changes when the code it runs changes."""
    import hashlib

    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _data_stage(plan: EnvPlan, n: int, folder: Path, seeds: Seeds) -> Stage:
    from training.data import collect_random

    config = {
        "env_id": plan.env_id,
        "samples": n,
        "seed": seeds.data,
        "episode_steps": plan.collect_episode_steps,
        **({} if plan.env_config is None else {"env_config": plan.env_config}),
    }

    def run() -> dict[str, Any]:
        data = collect_random(plan.env_id, n, seed=seeds.data, episode_steps=plan.collect_episode_steps,
                              config=plan.env_config)
        data.save(folder / "data.npz")
        return {"counts": data.counts}

    return Stage(f"{plan.folder_name}/model_{n}/data", folder, config, [], ["data.npz"], run)


def _model_stage(plan: EnvPlan, n: int, folder: Path, seeds: Seeds) -> Stage:
    from training import error_bound as eb
    from training.data import TransitionData
    from training.model import train_model

    mcfg = _model_config(plan)
    config = {"model": asdict(mcfg), "seed": seeds.model, "alpha": plan.alpha}

    def run() -> dict[str, Any]:
        data = TransitionData.load(folder / "data.npz", env_id=plan.env_id, env_config=plan.env_config)
        model, report = train_model(data, mcfg, seed=seeds.model)
        model.save(folder / "model.pt")
        bounds = eb.compute_bounds(report.val_residuals, alpha=plan.alpha)
        geometry, _ = _geometry_and_true_step(plan)
        eb.save(folder / "error_bound.json", bounds, env_id=plan.env_id, state_names=geometry.state_names,
                env_config_hash=model.env_config_hash)
        summary = report.summary()
        write_json(folder / "train_report.json", summary)
        return {"val_std": summary["val_std"], "val_mse": summary["val_mse"]}

    return Stage(
        f"{plan.folder_name}/model_{n}/model",
        folder,
        config,
        [folder / "data.npz"],
        ["model.pt", "error_bound.json", "train_report.json"],
        run,
    )


def _policy_stage(plan: EnvPlan, n: int, folder: Path, seeds: Seeds) -> Stage:
    from training.agent import checkpoint_name, train_policy
    from training.model import LearnedModel

    pcfg = _policy_config(plan)
    config = {"policy": asdict(pcfg), "seed": seeds.policy}
    outputs = [checkpoint_name(k) for k in plan.episodes] + ["policy_report.json"]

    def run() -> dict[str, Any]:
        model = LearnedModel.load(folder / "model.pt", env_id=plan.env_id, env_config=plan.env_config)
        _, report = train_policy(model, folder, pcfg, seed=seeds.policy)
        if report.interrupted:
            raise KeyboardInterrupt
        summary = asdict(report)
        write_json(folder / "policy_report.json", summary)
        return {
            k: summary[k]
            for k in (
                "episodes",
                "timesteps",
                "mean_return_last100",
                "collisions_per_episode_last100",
                "success_rate_last100",
            )
        }

    return Stage(f"{plan.folder_name}/model_{n}/policy", folder, config, [folder / "model.pt"], outputs, run)


def _verify_stage(plan: EnvPlan, n: int, k: int, folder: Path) -> Stage:
    from training import error_bound as eb
    from training.agent import checkpoint_name
    from training.model import LearnedModel
    from training.policy import load_policy
    from verifier.verify import verify

    model_dir = folder.parent
    config = {"grid": plan.grid, "scheme": plan.scheme, "horizon": plan.horizon, "bound": plan.bound_kind,
              "code": _code_version("verifier", "safe_nav_envs")}
    inputs = [model_dir / "model.pt", model_dir / "error_bound.json", model_dir / checkpoint_name(k)]

    def run() -> dict[str, Any]:
        env = plan.make_env()
        model = LearnedModel.load(inputs[0], env_id=plan.env_id, env_config=env)
        bound = eb.load(inputs[1], kind=plan.bound_kind, env_id=plan.env_id, env_config=env)
        policy = load_policy(inputs[2], env_id=plan.env_id, env_config=env)
        try:  # the env itself: its action processing and hard state bounds are part of what is verified
            report = verify(env, model, policy, bound, grid=plan.grid, horizon=plan.horizon,
                            scheme=plan.scheme)
        finally:
            env.close()
        report.save(folder / "verification.json")
        return {
            "verdict": report.verdict,
            "hit_obstacles": report.hit_obstacles,
            "safe_fraction": report.safe_fraction,
            "timings": report.timings,
        }

    return Stage(
        f"{plan.folder_name}/model_{n}/verify_ep{k}",
        folder,
        config,
        inputs,
        ["verification.json", "verification.npz"],
        run,
    )


def _ground_truth_stage(plan: EnvPlan, n: int, k: int, folder: Path, seeds: Seeds) -> Stage:
    from training.agent import checkpoint_name
    from training.model import LearnedModel
    from training.policy import load_policy
    from verifier.ground_truth import evaluate as gt_evaluate
    from verifier.verify import SafetyReport

    model_dir = folder.parent
    config = {
        "starts": plan.gt_starts,
        "seed": seeds.ground_truth,
        "adversarial_sequences": plan.adversarial_sequences,
        "code": _code_version("verifier", "safe_nav_envs"),
    }
    inputs = [
        model_dir / "model.pt",
        model_dir / checkpoint_name(k),
        folder / "verification.json",
        folder / "verification.npz",
    ]

    def run() -> dict[str, Any]:
        env = plan.make_env()
        unwrapped = env.unwrapped
        geometry, true_step, process = unwrapped.geometry, unwrapped.true_step, unwrapped.process_actions
        model = LearnedModel.load(inputs[0], env_id=plan.env_id, env_config=env)
        policy = load_policy(inputs[1], env_id=plan.env_id, env_config=env)
        report = SafetyReport.load(folder / "verification.json")
        truth = gt_evaluate(
            report,
            geometry,
            policy,
            model,
            true_step,
            starts=plan.gt_starts,
            rng=np.random.default_rng(seeds.ground_truth),
            adversarial_sequences=plan.adversarial_sequences,
            process_actions=process,
        )
        claimed = report.is_safe_start(truth.starts, geometry=geometry)
        np.savez_compressed(
            folder / "ground_truth.npz", starts=truth.starts, unsafe=truth.unsafe, claimed=claimed
        )
        report.save(folder / "report.json")
        return {"ground_truth": report.ground_truth, "adversarial": report.adversarial}

    return Stage(
        f"{plan.folder_name}/model_{n}/ground_truth_ep{k}",
        folder,
        config,
        inputs,
        ["report.json", "report.npz", "ground_truth.npz"],
        run,
    )


# ------------------------------------------------------------------------------------------- figures
def _load_gt(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    with np.load(folder / "ground_truth.npz") as z:
        return z["starts"], z["unsafe"]


def write_land_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """environment.png, frt_grid.png (models x policies), brt_grid.png (zoom on S0 with the G.T. starts)."""
    from matplotlib.figure import Figure

    from verifier.plots import plot_brt, plot_environment, plot_frt, save_figure, zoom_on_initial_set
    from verifier.verify import SafetyReport

    geometry, _ = _geometry_and_true_step(plan)
    written = []
    fig = Figure(figsize=(5.5, 5))
    plot_environment(fig.subplots(), geometry)
    save_figure(fig, out_dir / "environment.png")
    written.append("environment.png")
    rows, cols = len(plan.samples), len(plan.episodes)
    reports = {
        (n, k): SafetyReport.load(env_dir / f"model_{n}" / f"verify_ep{k}" / "report.json")
        for n in plan.samples
        for k in plan.episodes
    }
    for kind in ("frt", "brt"):
        fig = Figure(figsize=(4.4 * cols, 4.2 * rows))
        axes = np.atleast_2d(fig.subplots(rows, cols, squeeze=False))
        for i, n in enumerate(plan.samples):
            for j, k in enumerate(plan.episodes):
                report, ax = reports[(n, k)], axes[i, j]
                tag = f"{n} samples, ep {k}"
                if kind == "frt":
                    true = (report.frt_true or {}).get("verdict", "n/a")
                    plot_frt(
                        ax,
                        report,
                        geometry,
                        title=f"{tag}: learnt {report.verdict}{report.hit_obstacles or ''}, true {true}",
                    )
                else:
                    starts, unsafe = _load_gt(env_dir / f"model_{n}" / f"verify_ep{k}")
                    gt = report.ground_truth or {}
                    plot_brt(
                        ax,
                        report,
                        geometry,
                        starts,
                        unsafe,
                        title=f"{tag}: S_safe {report.safe_fraction:.2f}, "
                        f"G.T. {gt.get('true_safe_fraction', float('nan')):.2f}",
                    )
                    zoom_on_initial_set(ax, geometry, pad=0.25)
                    ax.set_aspect("equal")
                if (i, j) != (0, 0) and ax.get_legend() is not None:
                    ax.get_legend().remove()  # one legend per figure, on the first panel
        name = f"{kind}_grid.png"
        save_figure(fig, out_dir / name)
        written.append(name)
    return written


def write_aerial_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """environment.png, then per controller frt_3d / brt_3d from three viewpoints."""
    from matplotlib.figure import Figure

    from verifier.plots import figure_3d, plot_environment, save_figure
    from verifier.verify import SafetyReport

    geometry, _ = _geometry_and_true_step(plan)
    fig = Figure(figsize=(5.5, 5))
    plot_environment(fig.add_subplot(projection="3d"), geometry)
    save_figure(fig, out_dir / "environment.png")
    written = ["environment.png"]
    for n in plan.samples:
        for k in plan.episodes:
            folder = env_dir / f"model_{n}" / f"verify_ep{k}"
            report = SafetyReport.load(folder / "report.json")
            starts, unsafe = _load_gt(folder)
            suffix = "" if len(plan.samples) * len(plan.episodes) == 1 else f"_model{n}_ep{k}"
            names = ["frt_learnt"] + (["frt_true"] if "frt_true" in report.values else [])
            fig = figure_3d(report, geometry, names, title=f"FRT ({report.verdict})")
            save_figure(fig, out_dir / f"frt_3d{suffix}.png")
            fig = figure_3d(
                report,
                geometry,
                ["brt_union"],
                starts=starts,
                unsafe=unsafe,
                title=f"BRT (S_safe {report.safe_fraction:.2f})",
            )
            save_figure(fig, out_dir / f"brt_3d{suffix}.png")
            written += [f"frt_3d{suffix}.png", f"brt_3d{suffix}.png"]
    return written


def write_dubins_figures(plan: EnvPlan, env_dir: Path, out_dir: Path) -> list[str]:
    """Per controller: (x, y) slices of the tubes and S_safe at a few headings, and the isosurfaces of
    the FRT and the BRT in (x, y, theta)."""
    from verifier.plots import figure_heading_slices, figure_state_isosurface, save_figure
    from verifier.verify import SafetyReport

    geometry, _ = _geometry_and_true_step(plan)
    written = []
    for n in plan.samples:
        for k in plan.episodes:
            report = SafetyReport.load(env_dir / f"model_{n}" / f"verify_ep{k}" / "report.json")
            suffix = "" if len(plan.samples) * len(plan.episodes) == 1 else f"_model{n}_ep{k}"
            save_figure(figure_heading_slices(report, geometry), out_dir / f"slices{suffix}.png")
            save_figure(figure_state_isosurface(report, ["frt_learnt"], f"FRT ({report.verdict})"),
                        out_dir / f"frt_3d{suffix}.png")
            brt_title = f"BRT (S_safe {report.safe_fraction:.2f})"
            save_figure(figure_state_isosurface(report, ["brt_union"], brt_title),
                        out_dir / f"brt_3d{suffix}.png")
            written += [f"slices{suffix}.png", f"frt_3d{suffix}.png", f"brt_3d{suffix}.png"]
    return written


def _figure_names(plan: EnvPlan) -> list[str]:
    if plan.env_id == DUBINS:
        single = len(plan.samples) * len(plan.episodes) == 1
        return [f"{kind}{'' if single else f'_model{n}_ep{k}'}.png" for n in plan.samples
                for k in plan.episodes for kind in ("slices", "frt_3d", "brt_3d")]
    if plan.env_id == AERIAL or len(plan.samples) == 0:
        single = len(plan.samples) * len(plan.episodes) == 1
        names = ["environment.png"]
        for n in plan.samples:
            for k in plan.episodes:
                suffix = "" if single else f"_model{n}_ep{k}"
                names += [f"frt_3d{suffix}.png", f"brt_3d{suffix}.png"]
        return names
    return ["environment.png", "frt_grid.png", "brt_grid.png"]


def _code_hash(writer: Callable[..., Any]) -> str:
    """Hash of the figure code (``writer`` and ``verifier.plots``): new plotting code redoes the figures."""
    import inspect

    from verifier import plots

    text = inspect.getsource(writer) + Path(plots.__file__).read_text(encoding="utf-8")
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _make_figures_stage(plan: EnvPlan, env_dir: Path) -> Stage:
    folder = env_dir / "figures"
    inputs = []
    for n in plan.samples:
        for k in plan.episodes:
            v = env_dir / f"model_{n}" / f"verify_ep{k}"
            inputs += [v / "report.json", v / "report.npz", v / "ground_truth.npz"]
    writer = {AERIAL: write_aerial_figures, DUBINS: write_dubins_figures}.get(plan.env_id, write_land_figures)
    config = {
        "env_id": plan.env_id,
        "samples": plan.samples,
        "episodes": plan.episodes,
        "code": _code_hash(writer),
    }

    def run() -> dict[str, Any]:
        return {"figures": writer(plan, env_dir, folder)}

    return Stage(f"{plan.folder_name}/figures", folder, config, inputs, _figure_names(plan), run)


# ------------------------------------------------------------------------------------------- plan
def build_stages(config: ReproduceConfig) -> list[Stage]:
    """Every stage of the plan, in an order where each stage's inputs come before it."""
    stages: list[Stage] = []
    for plan in config.plans:
        env_dir = Path(config.out) / plan.folder_name
        for n in plan.samples:
            model_dir = env_dir / f"model_{n}"
            stages.append(_data_stage(plan, n, model_dir, config.seeds))
            stages.append(_model_stage(plan, n, model_dir, config.seeds))
            stages.append(_policy_stage(plan, n, model_dir, config.seeds))
            for k in plan.episodes:
                vdir = model_dir / f"verify_ep{k}"
                stages.append(_verify_stage(plan, n, k, vdir))
                stages.append(_ground_truth_stage(plan, n, k, vdir, config.seeds))
        if config.figures:
            stages.append(_make_figures_stage(plan, env_dir))
    return stages


def reproduce(config: ReproduceConfig) -> ReproduceResult:
    """Run (or reuse) every stage of ``config``'s plan, then write the tables and ``summary.json``."""
    import torch
    from tqdm.auto import tqdm

    from verifier import tables

    torch.set_num_threads(config.threads)
    t_start = time.perf_counter()
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    stages = build_stages(config)
    records: list[StageRecord] = []
    stamps: dict[str, dict[str, Any]] = {}
    bar = tqdm(stages, desc="reproduce", unit="stage", disable=not config.progress)
    for stage in bar:
        bar.set_description(stage.name)
        t0 = time.perf_counter()
        stamp, cached = stage.execute()
        wall = time.perf_counter() - t0
        stamps[stage.name] = stamp
        records.append(StageRecord(stage.name, cached, wall, float(stamp.get("seconds", 0.0))))
        line = f"{stage.name:<48s} {'cached' if cached else 'done':>6s}  {wall:8.2f} s" + (
            f"  (computed in {stamp['seconds']:.1f} s)" if cached else ""
        )
        if config.progress:
            tqdm.write(line)
        else:
            print(line, flush=True)
    bar.close()

    controllers: list[ControllerResult] = []
    models: dict[str, dict[int, dict[str, Any]]] = {}
    figures: list[Path] = []
    for plan in config.plans:
        env_dir = out / plan.folder_name
        models[plan.folder_name] = {}
        for n in plan.samples:
            mdir = env_dir / f"model_{n}"
            models[plan.folder_name][n] = {
                "train_report": json.loads((mdir / "train_report.json").read_text()),
                "error_bound": json.loads((mdir / "error_bound.json").read_text()),
                "policy_report": json.loads((mdir / "policy_report.json").read_text()),
                "seconds": {s: stamps[f"{plan.folder_name}/model_{n}/{s}"]["seconds"]
                            for s in ("data", "model", "policy")},
            }
            for k in plan.episodes:
                vdir = mdir / f"verify_ep{k}"
                controllers.append(
                    ControllerResult(
                        plan.folder_name,
                        n,
                        k,
                        vdir / "report.json",
                        vdir / "ground_truth.npz",
                        {
                            "data": stamps[f"{plan.folder_name}/model_{n}/data"]["seconds"],
                            "model": stamps[f"{plan.folder_name}/model_{n}/model"]["seconds"],
                            "policy": stamps[f"{plan.folder_name}/model_{n}/policy"]["seconds"],
                            "verify": stamps[f"{plan.folder_name}/model_{n}/verify_ep{k}"]["seconds"],
                            "ground_truth":
                                stamps[f"{plan.folder_name}/model_{n}/ground_truth_ep{k}"]["seconds"],
                        },
                    )
                )
        if config.figures:
            figures += [env_dir / "figures" / name for name in _figure_names(plan)]

    table_paths = tables.write_tables(out / "tables", controllers, models, records)
    result = ReproduceResult(
        config,
        records,
        controllers,
        models,
        figures,
        table_paths,
        out / "summary.json",
        time.perf_counter() - t_start,
    )
    write_json(result.summary_path, summary_dict(result))
    result.seconds = time.perf_counter() - t_start
    return result


def summary_dict(result: ReproduceResult) -> dict[str, Any]:
    """Everything in one JSON-able dict: config and seeds, models, controllers (full reports), stages."""
    from verifier import tables

    cfg = result.config
    return {
        "config": {
            "out": str(cfg.out),
            "quick": cfg.quick,
            "threads": cfg.threads,
            "plans": [asdict(p) for p in cfg.plans],
        },
        "seeds": asdict(cfg.seeds),
        "models": {env: {str(n): m for n, m in ms.items()} for env, ms in result.models.items()},
        "controllers": [
            {
                "row": tables.controller_row(c),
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


# ------------------------------------------------------------------------------------------- CLI
def add_reproduce_command(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``safe-nav reproduce`` to the ``safe-nav`` parser (called from ``verifier.commands``)."""
    parser = subparsers.add_parser(
        "reproduce",
        help="reproduce the paper's experiments (cached), with figures and tables",
        description="Land: models on 300/600/1000 samples x policies after 100/300/600 episodes; aerial: "
        "one model and policy. Verification, ground truth, figures, tables and summary.json in --out. "
        "Every stage is cached in the run folder; a rerun only redoes what changed.",
    )
    parser.add_argument("--env", choices=(*ENV_IDS, "all"), default="all", help="which env (default all)")
    parser.add_argument("--quick", action="store_true", help="small sizes for CI (about a minute per env)")
    parser.add_argument("--env-config", dest="env_config_file", metavar="FILE.json", default=None,
                        help="reproduce on a configured env (gym.make keywords as JSON, or an "
                        "env_config.json record; needs one --env); its stages go to <out>/<env>-cfg<hash>/")
    parser.add_argument("--out", type=Path, default=Path("results"), help="run folder (default results/)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar, one line per stage")
    parser.set_defaults(func=run_reproduce)
    return parser


def run_reproduce(args: argparse.Namespace) -> int:
    envs = ENV_IDS if args.env == "all" else (args.env,)
    config = ReproduceConfig.create(
        envs, quick=args.quick, out=args.out, progress=not getattr(args, "no_progress", False)
    )
    if getattr(args, "env_config_file", None):
        from safe_nav_envs.config import env_config, load_env_config

        if args.env == "all":
            raise ValueError("--env-config needs one --env (the env the configuration is for)")
        _, cfg = load_env_config(args.env_config_file, args.env)
        config = replace(config, plans=(replace(config.plans[0], env_config=env_config(args.env, cfg)),))
    result = reproduce(config)
    from verifier import tables

    print()
    print(tables.controllers_markdown([tables.controller_row(c) for c in result.controllers]))
    print(
        f"\n{len(result.stages)} stages, {sum(s.cached for s in result.stages)} cached, "
        f"{result.seconds:.1f} s; tables in {Path(args.out) / 'tables'}, summary {result.summary_path}"
    )
    return 0
