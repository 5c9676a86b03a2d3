"""Algorithm 1 of the paper (Appendix A.2): the model-based RL loop.

Iteration 0 collects random-action data D(0) over the free arena, learns f̂θ on it (with its error
bound) and trains a policy on the learnt model. Each further iteration k collects transitions with the
current policy in the real env from S0, appends them (D(k) = D(k-1) ∪ ξ), relearns the model and
retrains the policy from scratch on it. ``iterations=1`` is what the paper's experiments do (one model
on random data, policies sampled after 100, 300 and 600 episodes).

Error bounds: every iteration writes error_bound.json, calibrated on the model's validation split. From
iteration ``closed_loop_from`` (default 1, the second) on, each policy checkpoint is also rolled out in
the real env from S0 (``calibration_episodes`` fresh episodes, never added to the training data) and
gets its closed-loop bound file ``error_bound_<checkpoint stem>.json`` (``training.calibration``).

The env is ``config.env_id`` with the configuration ``config.env_config`` (the keywords of ``gym.make``;
None: the defaults). The run folder records it in ``env_config.json`` (``safe_nav_envs.save_env_config``);
a folder that already records another env or configuration is refused (``ValueError``), and every file
in it records the configuration's hash (data, model, bounds).

Files (``out_dir`` is a run folder, e.g. ``runs/SafeLandNav-v0/n1000-seed0``)::

    env_config.json  data.npz  model.pt  error_bound.json  model_report.json  policy_ep100.zip ...
    policy_report.json
    iter1/{env_config.json, data.npz, model.pt, ..., error_bound_policy_ep100.json ...}   # iteration 1, ...
    mbrl_report.json
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav_core.io import atomic_write_json
from training import error_bound as eb
from training.agent import PolicyConfig, evaluate_model, evaluate_real, initial_states, train_policy
from training.calibration import CalibrationConfig, bound_file_for, calibrate_policy, save_result
from training.data import TransitionData, collect_policy, collect_random
from training.envs import config_fingerprint, env_spec, make_env, record_run_env, spec_of
from training.model import LearnedModel, ModelConfig, train_model
from training.policy import SB3StatePolicy, load_policy
from training.threads import set_torch_threads


@dataclass(frozen=True)
class MBRLConfig:
    """The settings of :func:`run_mbrl` (the module docstring describes the loop).

    Attributes:
        env_id: the env's id.
        env_config: its configuration (``gym.make`` keywords); None: the defaults.
        samples: random-action transitions of iteration 0.
        iterations: rounds of the loop (1: the paper's experiments).
        policy_samples: transitions collected with the current policy in each later iteration.
        exploration_noise: the std of their Gaussian action noise, scaled by the half-width of the
            action box.
        alpha: the miscoverage level of the conformal bounds and of the closed-loop calibration.
        eval_starts: S0 starts on which each checkpoint is evaluated.
        seed: the seed of iteration 0; iteration k uses ``seed + 1000 k``.
        closed_loop_from: the first iteration whose checkpoints get a closed-loop bound file (None:
            none).
        calibration_episodes: real-env episodes of each closed-loop calibration.
        model: the :class:`~training.model.ModelConfig` of every model.
        policy: the :class:`~training.agent.PolicyConfig` of every SAC run.
    """

    env_id: str = "SafeLandNav-v0"
    env_config: dict[str, Any] | None = None
    samples: int = 1000
    iterations: int = 1
    policy_samples: int = 1000
    exploration_noise: float = 0.1
    alpha: float = 0.05
    eval_starts: int = 50
    seed: int = 0
    closed_loop_from: int | None = 1
    calibration_episodes: int = 200
    model: ModelConfig = field(default_factory=ModelConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)


@dataclass
class IterationReport:
    iteration: int
    folder: str
    samples: int
    val_mse: float
    val_std: tuple[float, ...]
    bound_3sigma: tuple[float, ...]
    bound_conformal: tuple[float, ...] | None
    checkpoints: dict[int, str]
    policy_episodes: int
    model_eval: dict[str, float]
    real_eval: dict[str, float]
    seconds: dict[str, float]
    closed_loop: dict[str, dict[str, Any]] = field(default_factory=dict)


@dataclass
class MBRLReport:
    config: dict[str, Any]
    iterations: list[IterationReport]

    @property
    def final(self) -> IterationReport:
        return self.iterations[-1]


def fit_and_save_model(
    data: TransitionData, folder: Path, config: ModelConfig, seed: int, alpha: float, progress: bool = False
) -> tuple[LearnedModel, dict[str, eb.ErrorBound], dict[str, Any]]:
    """Train the model on ``data``; write model.pt, error_bound.json and model_report.json to ``folder``.

    error_bound.json holds the 3sigma, conformal and local kinds calibrated on the validation split (its
    σ from the model), names model.pt and records the model's ``weights_hash()`` and the data's env
    configuration hash.
    """
    model, report = train_model(data, config, seed=seed, progress=progress)
    model_hash = model.weights_hash()
    bounds = eb.compute_bounds(report.val_residuals, alpha, sigma=report.val_sigma, model_hash=model_hash)
    known = config_fingerprint(data.env_id) is not None
    state_names = env_spec(data.env_id, data.env_config).geometry.state_names if known else None
    model.save(folder / "model.pt")
    eb.save(
        folder / "error_bound.json",
        bounds,
        env_id=data.env_id,
        state_names=state_names,
        model_file="model.pt",
        model_hash=model_hash,
        env_config_hash=model.env_config_hash,
    )
    summary = report.summary() | {"env_id": data.env_id, "samples": len(data), "seed": seed}
    if model.env_config_hash is not None:
        summary["env_config_hash"] = model.env_config_hash
    atomic_write_json(folder / "model_report.json", summary)
    return model, bounds, summary


def calibrate_checkpoints(
    model: LearnedModel, folder: Path, checkpoints: dict[int, str], config: MBRLConfig, seed: int
) -> dict[str, dict[str, Any]]:
    """Closed-loop bound files for every checkpoint; returns file name and held-out coverage per checkpoint.

    The starts and the split come from their own generator (``seed`` and the checkpoint's episode count),
    apart from the data collection's."""
    out: dict[str, dict[str, Any]] = {}
    calib = CalibrationConfig(episodes=config.calibration_episodes, alpha=config.alpha)
    env = make_env(config.env_id, config.env_config)
    try:
        for episodes, path in sorted(checkpoints.items()):
            policy = load_policy(path, env_id=config.env_id, env_config=env)
            rng = np.random.default_rng(np.random.SeedSequence([seed, episodes, 2]))
            result = calibrate_policy(model, policy, env, rng, calib)
            name = bound_file_for(path)
            save_result(folder / name, result, model, folder / "model.pt", path, {"seed": seed}, None)
            out[Path(path).stem] = {"file": name, "coverage": result.summary()["coverage"]}
    finally:
        env.close()
    return out


def run_mbrl(config: MBRLConfig, out_dir: str | os.PathLike[str], progress: bool = False) -> MBRLReport:
    """Run Algorithm 1 (see the module docstring); returns the per-iteration report (also as JSON)."""
    if config.iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {config.iterations}")
    set_torch_threads(config.policy.threads)
    out = Path(out_dir)
    env = make_env(config.env_id, config.env_config)
    try:
        spec = spec_of(env, config.env_id)
        out.mkdir(parents=True, exist_ok=True)
        record_run_env(out, env, config.env_id)  # or refuse a folder of another env configuration
    finally:
        env.close()
    starts = initial_states(spec, config.eval_starts, config.seed + 12345)
    reports: list[IterationReport] = []
    data: TransitionData | None = None
    policy: SB3StatePolicy | None = None
    for k in range(config.iterations):
        folder = out if k == 0 else out / f"iter{k}"
        folder.mkdir(parents=True, exist_ok=True)
        if k > 0:
            env = make_env(config.env_id, config.env_config)
            try:
                record_run_env(folder, env, config.env_id)
            finally:
                env.close()
        seed_k = config.seed + 1000 * k
        t0 = time.perf_counter()
        if data is None:
            data = collect_random(config.env_id, config.samples, seed_k, progress=progress, config=spec)
        else:
            assert policy is not None
            new = collect_policy(
                config.env_id,
                policy,
                config.policy_samples,
                seed_k,
                config.exploration_noise,
                progress,
                config=spec,
            )
            data = data.append(new)
        data.save(folder / "data.npz")
        t1 = time.perf_counter()
        model, bounds, msum = fit_and_save_model(data, folder, config.model, seed_k, config.alpha, progress)
        t2 = time.perf_counter()
        agent, prep = train_policy(model, folder, config.policy, seed=seed_k, spec=spec, progress=progress)
        atomic_write_json(folder / "policy_report.json", asdict(prep))
        t3 = time.perf_counter()
        closed_loop: dict[str, dict[str, Any]] = {}
        if config.closed_loop_from is not None and k >= config.closed_loop_from:
            closed_loop = calibrate_checkpoints(model, folder, prep.checkpoints, config, seed_k)
        t4 = time.perf_counter()
        policy = SB3StatePolicy(agent, env_id=config.env_id, geometry=spec.geometry)
        m_eval = evaluate_model(policy, model, starts, spec)
        r_eval = evaluate_real(policy, config.env_id, starts, spec)
        reports.append(
            IterationReport(
                iteration=k,
                folder=str(folder),
                samples=len(data),
                val_mse=msum["val_mse"],
                val_std=tuple(msum["val_std"]),
                bound_3sigma=bounds["3sigma"].d,
                bound_conformal=bounds["conformal"].d if "conformal" in bounds else None,
                checkpoints=prep.checkpoints,
                policy_episodes=prep.episodes,
                model_eval=asdict(m_eval),
                real_eval=asdict(r_eval),
                seconds={"collect": t1 - t0, "model": t2 - t1, "policy": t3 - t2, "calibrate": t4 - t3},
                closed_loop=closed_loop,
            )
        )
        if prep.interrupted:
            break
    report = MBRLReport(config=asdict(config), iterations=reports)
    atomic_write_json(out / "mbrl_report.json", asdict(report))
    return report
