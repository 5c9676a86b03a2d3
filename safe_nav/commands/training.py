"""``safe-nav collect | train-model | train-policy | calibrate | mbrl``: the training commands of the CLI.

Run folder (``--out``, default ``runs/<env>/n<samples>-seed<seed>``, with ``-cfg<hash>`` appended for an
env configured by ``--env-config``)::

    env_config.json     the env the folder was made for: {"env_id": ..., "config": {...}} (every command)
    data.npz            transitions (collect)
    model.pt            learnt dynamics model: an ensemble of --ensemble members, default 5 (train-model)
    error_bound.json    modeling-error bounds on the validation split: "3sigma" (default), "conformal",
                        "local" (q · σ(s, a), σ from the ensemble; names model.pt and its hash)
    model_report.json   validation MSE, std and max |residual| per dimension, epochs, seconds
    policy_ep100.zip    SB3 SAC zips after 100, 300, 600 episodes in the learnt model (train-policy)
    policy_report.json  episodes, timesteps, seconds, returns; evaluation in the learnt model and the real env
    error_bound_policy_ep600.json
                        bounds calibrated on that policy's closed-loop transitions in the real env, all four
                        kinds with their coverage on held-out episodes (calibrate; mbrl from iteration 1 on)

Each command reuses what the folder already holds (train-policy trains a model first when model.pt is
missing, train-model collects data first when data.npz is missing; a data.npz with fewer transitions than
--samples is trained on as it is, never replaced).

The env is ``--env`` configured by ``--env-config FILE.json`` (``safe_nav_envs.load_env_config``: a plain
dict of ``gym.make`` keywords, or a record ``{"env_id": ..., "config": {...}}`` whose env id is then the
default of ``--env``); without it, the env's default configuration. A command writes the configuration to
the run folder's ``env_config.json`` or, when the folder already has one, checks it: a folder made for
another env or configuration is refused with a ``ValueError`` naming the fields that differ (every file in
it is also checked on load: data, model and bounds record the configuration's hash).
``safe-nav calibrate`` takes the env from its run folder (``training.envs.load_run_env``); an
``--env-config`` given there must be the folder's.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from safe_nav.options import (
    DEFAULT_ENV,
    add_env_config,
    add_episodes,
    add_parser,
    add_progress,
    add_seed,
    add_threads,
    positive_int,
    probability,
    progress_of,
    resolve_env,
)

DEFAULT_ENSEMBLE = 5


def _set_threads(threads: int) -> None:
    """torch's thread count (torch is imported here, not at import time: ``safe-nav --help`` stays fast)."""
    from training.threads import set_torch_threads

    set_torch_threads(threads)


def default_out(args: argparse.Namespace) -> Path:
    from training.envs import config_fingerprint

    name = f"n{args.samples}-seed{args.seed}"
    config = getattr(args, "env_config", None)
    if config is not None:
        h = config_fingerprint(args.env, config)
        if h is not None and h != config_fingerprint(args.env):
            name += f"-cfg{h[:8]}"
    return Path("runs") / args.env / name


def _out(args: argparse.Namespace) -> Path:
    """The run folder of a training command, created, with ``env_config.json`` written or checked."""
    resolve_env(args)
    from safe_nav.runs import make_run_folder

    out = Path(args.out) if args.out else default_out(args)
    return make_run_folder(out, args.env, args.env_config, getattr(args, "created_dirs", None))


def _expected_config(args: argparse.Namespace) -> dict[str, Any]:
    """The configuration files in the run folder must have been made for (``{}``: the defaults)."""
    return dict(args.env_config or {})


def _common(p: argparse.ArgumentParser, samples_help: str) -> None:
    p.add_argument("--env", default=None, help=f"environment id (none: the --env-config file's, else "
                   f"{DEFAULT_ENV})")
    add_env_config(p)
    p.add_argument("--samples", type=positive_int, default=1000, help=samples_help)
    add_seed(p, "seed of data, split, weights and policy")
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (none: runs/<env>/n<samples>-seed<seed>)")
    add_threads(p)
    add_progress(p)


def _fmt(values: Any) -> str:
    from safe_nav.runs import fmt_vector

    return fmt_vector(values)


# -------------------------------------------------------------------- collect
def cmd_collect(args: argparse.Namespace) -> int:
    from training.data import collect_policy, collect_random

    _set_threads(args.threads)
    out = _out(args)
    t0 = time.perf_counter()
    if args.policy:
        from training.policy import load_policy

        policy = load_policy(args.policy, args.env, env_config=args.env_config)
        progress = progress_of(args)
        data = collect_policy(
            args.env, policy, args.samples, args.seed, args.noise, progress, config=args.env_config
        )
    else:
        data = collect_random(
            args.env,
            args.samples,
            args.seed,
            args.episode_steps,
            progress=progress_of(args),
            config=args.env_config,
        )
    path = data.save(out / "data.npz")
    c = data.counts
    print(
        f"collect: {len(data)} transitions of {args.env} ({data.source}, seed {args.seed}) -> {path} "
        f"| episodes {c['episodes']}, collisions {c['collisions']}, goal {c['successes']}, "
        f"out of arena {c['out_of_arena']} | {time.perf_counter() - t0:.1f}s"
    )
    return 0


# -------------------------------------------------------------------- train-model
def _load_or_collect(args: argparse.Namespace, out: Path) -> Any:
    from training.data import TransitionData, collect_random

    path = Path(args.data) if getattr(args, "data", None) else out / "data.npz"
    if path.exists() or getattr(args, "data", None):  # existing data is never replaced
        data = TransitionData.load(path, env_id=args.env, env_config=_expected_config(args))
        _check_actions(data, path, args)
        if len(data) > args.samples:
            return data.subset(args.samples)
        if len(data) < args.samples:
            command = getattr(args, "command", "train-model")
            print(f"{command}: {path} holds {len(data)} transitions, fewer than --samples {args.samples}: "
                  f"training on those {len(data)} (the file is kept; collect more with safe-nav collect)",
                  file=sys.stderr)
        return data
    data = collect_random(
        args.env, args.samples, args.seed, progress=progress_of(args), config=args.env_config
    )
    data.save(out / "data.npz")
    return data


def _check_actions(data: Any, path: Path, args: argparse.Namespace) -> None:
    """The transitions' actions must be the env's: its number of columns, inside its action box."""
    import numpy as np

    from training.envs import env_spec

    space = env_spec(args.env, args.env_config).action_space
    low, high = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
    actions = np.asarray(data.actions, dtype=np.float64)
    if actions.shape[1] != low.size:
        raise ValueError(f"{path}: its actions have {actions.shape[1]} column(s) but {args.env} takes "
                         f"{low.size} numbers per action: the file was not collected in this env "
                         "(safe-nav collect)")
    tol = 1e-6 * np.maximum(1.0, np.abs(high - low))
    outside = np.any((actions < low - tol) | (actions > high + tol), axis=1)
    if outside.any():
        first = actions[np.flatnonzero(outside)[0]].tolist()
        raise ValueError(f"{path}: {int(outside.sum())} of {len(actions)} actions lie outside {args.env}'s "
                         f"action box [{low.tolist()}, {high.tolist()}] (first {first}): the file was not "
                         "collected in this env (safe-nav collect)")


def action_noise(text: str) -> float:
    """``--noise``: a finite standard deviation >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, not {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0 (a noise std), got {text!r}")
    return value


def _train_model(args: argparse.Namespace, out: Path) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    from training.mbrl import fit_and_save_model
    from training.model import ModelConfig

    data = _load_or_collect(args, out)
    config = ModelConfig(optimizer=args.optimizer, hidden=tuple(args.hidden), ensemble=args.ensemble)
    return fit_and_save_model(data, out, config, args.seed, args.alpha, progress=progress_of(args))


MODEL_FILES = ("model.pt", "error_bound.json", "model_report.json")  # what train-model writes


def _dependants(out: Path) -> list[str]:
    """The files of a run folder made with its model.pt: policies, closed-loop bounds, reports."""
    names = [p.name for p in sorted(out.glob("policy_ep*.zip"))]
    names += [p.name for p in sorted(out.glob("error_bound_*.json"))]
    return names + [p.name for p in sorted(out.glob("verify_*")) if p.is_dir()]


def keep_previous_model(out: Path, force: bool) -> Path | None:
    """Before train-model replaces ``out/model.pt``: refuse without ``force``, naming what was made with
    it; with ``force`` keep it (and its error_bound.json and model_report.json) as hard links in
    ``out/previous_model_<sha256[:8]>/``, and return that folder. None: there was no model."""
    import os
    import shutil

    from safe_nav_core.io import file_sha256

    model = out / "model.pt"
    if not model.exists():
        return None
    made = _dependants(out)
    if not force:
        more = ", ..." if len(made) > 4 else ""
        uses = f" and {len(made)} file(s) made with it ({', '.join(made[:4])}{more})" if made else ""
        raise ValueError(f"{out} already holds a model.pt{uses}: a new model would replace it (and every "
                         "later verify of those files would fail on the model hash). Use a fresh --out, or "
                         "--force to train anyway, keeping the old model in previous_model_<hash>/")
    keep = out / f"previous_model_{file_sha256(model)[:8]}"
    keep.mkdir(exist_ok=True)
    for name in MODEL_FILES:
        if (out / name).is_file() and not (keep / name).exists():
            try:
                os.link(out / name, keep / name)  # the writers replace files, never edit them: safe
            except OSError:
                shutil.copy2(out / name, keep / name)
    return keep


def cmd_train_model(args: argparse.Namespace) -> int:
    _set_threads(args.threads)
    out = _out(args)
    kept = keep_previous_model(out, args.force)
    if kept is not None:
        print(f"train-model: the previous model.pt of {out} is kept in {kept} (with its error_bound.json "
              "and model_report.json); files made with it still name model.pt", file=sys.stderr)
    _, bounds, summary = _train_model(args, out)
    conf, loc = bounds.get("conformal"), bounds.get("local")
    print(
        f"train-model: {summary['samples']} samples of {args.env}, ensemble of {summary['ensemble']} "
        f"-> {out / 'model.pt'} | val MSE {summary['val_mse']:.3e}, val std {_fmt(summary['val_std'])}, "
        f"bound 3sigma {_fmt(bounds['3sigma'].d)}"
        + (
            f", conformal(alpha={conf.alpha:g}) {_fmt(conf.d)}"
            if conf
            else f", conformal: too few validation residuals for alpha={args.alpha:g}"
        )
        + (f", local q={loc.q:.2f} (max {_fmt(loc.d)})" if loc else "")
        + f" | {summary['epochs_run']} epochs, {summary['seconds']:.1f}s ({summary['cpu_seconds']:.1f}s CPU)"
    )
    return 0


# -------------------------------------------------------------------- train-policy
def _model_line(model: Any, out: Path) -> str:
    """Validation MSE and the 3-sigma bound of the model (from its file and error_bound.json)."""
    from training import error_bound as eb

    rep = model.info.get("train_report", {})
    parts = [f"model val MSE {rep['val_mse']:.3e}" if "val_mse" in rep else "model val MSE ?"]
    try:
        parts.append(f"bound 3sigma {_fmt(eb.load(out / 'error_bound.json', env_id=model.env_id).d)}")
    except (FileNotFoundError, ValueError):
        pass
    return ", ".join(parts)


def cmd_train_policy(args: argparse.Namespace) -> int:
    from training import agent as ag
    from training.envs import env_spec
    from training.model import LearnedModel
    from training.policy import SB3StatePolicy

    _set_threads(args.threads)
    out = _out(args)
    model_path = Path(args.model) if args.model else out / "model.pt"
    if model_path.is_file():
        model = LearnedModel.load(model_path, env_id=args.env, env_config=_expected_config(args))
    elif args.model:
        raise FileNotFoundError(f"model file not found: {model_path}")
    else:
        model, _, _ = _train_model(args, out)
    spec = env_spec(args.env, args.env_config)
    config = replace(ag.PolicyConfig(), episodes=args.episodes, threads=args.threads)
    if args.n_envs is not None:
        config = replace(config, n_envs=args.n_envs)
    agent, report = ag.train_policy(model, out, config, args.seed, spec=spec, progress=progress_of(args))
    policy = SB3StatePolicy(agent, env_id=args.env, geometry=spec.geometry)
    starts = ag.initial_states(spec, args.eval_starts, args.seed + 12345)
    m_eval = ag.evaluate_model(policy, model, starts, spec)
    r_eval = ag.evaluate_real(policy, args.env, starts, spec)
    from safe_nav_core.io import atomic_write_json

    atomic_write_json(
        out / "policy_report.json",
        asdict(report)
        | {"eval_model": asdict(m_eval), "eval_real": asdict(r_eval), "eval_starts": len(starts)},
    )
    status = " (interrupted: checkpoints kept)" if report.interrupted else ""
    print(
        f"train-policy: {_model_line(model, out)} | {report.episodes} episodes, {report.timesteps} steps "
        f"in {report.seconds:.0f}s{status}; checkpoints {sorted(report.checkpoints)} in {out} | "
        f"from {len(starts)} S0 starts: learnt model {m_eval.line()} | real env {r_eval.line()}"
    )
    return 130 if report.interrupted else 0


# -------------------------------------------------------------------- calibrate
def _coverage_line(kind: str, bound: Any) -> str:
    c = bound.coverage or {}
    nan = float("nan")
    if getattr(bound, "is_trajectory", False):
        return (
            f"  {kind:<13} q={bound.q:.4f} m ({bound.score}), "
            f"q_path={nan if bound.q_path is None else bound.q_path:.4f} m, "
            f"q_time={bound.q_time:.4f} m | held-out: episodes "
            f"{c.get('episode_coverage', nan):.1%} ({bound.score}), "
            f"{c.get('time_episode_coverage', nan):.1%} (time), "
            f"max score/q {c.get('max_score_over_q', nan):.2f}; coverage >= "
            f"{c.get('pac_coverage_95', nan):.3f} with 95 % confidence"
        )
    q = f" q={bound.q:.2f}" if bound.q is not None else ""
    return (
        f"  {kind:<13}{q} d_max {_fmt(bound.d)} mean d {_fmt(c.get('mean_d', []))} | held-out: steps "
        f"{c.get('step_coverage', nan):.1%}, episodes {c.get('episode_coverage', nan):.1%}, "
        f"max |r|/d {c.get('max_ratio', nan):.2f}"
    )


def cmd_calibrate(args: argparse.Namespace) -> int:
    from safe_nav.runs import calibrate_run

    t0 = time.perf_counter()
    result, out, policy_path, starts_from, env_id = calibrate_run(
        args.run, args.policy, model_file=args.model, env_config_file=args.env_config_file,
        report=args.report, episodes=args.episodes, holdout=args.holdout, alpha=args.alpha, seed=args.seed,
        out=args.out, threads=args.threads)
    s = result.summary()
    print(
        f"calibrate: {policy_path} on {env_id}, {s['calibration_episodes']} episodes "
        f"({s['calibration_steps']} steps) for calibration, {s['holdout_episodes']} held out, starts from "
        f"{starts_from}, outcomes {s['outcomes']} -> {out} | {time.perf_counter() - t0:.1f}s"
    )
    for kind, bound in result.bounds.items():
        print(_coverage_line(kind, bound))
    return 0


# -------------------------------------------------------------------- mbrl
def cmd_mbrl(args: argparse.Namespace) -> int:
    from training.agent import PolicyConfig
    from training.mbrl import MBRLConfig, run_mbrl
    from training.model import ModelConfig

    _set_threads(args.threads)
    out = _out(args)
    if (out / "data.npz").exists():  # mbrl collects its own data: never over a user's
        raise ValueError(f"{out} already holds data.npz, which mbrl would replace with its own collection: "
                         f"use a fresh --out (or train on these data: safe-nav train-model --out {out})")
    config = MBRLConfig(
        env_id=args.env,
        env_config=args.env_config,
        samples=args.samples,
        iterations=args.iterations,
        policy_samples=args.policy_samples,
        seed=args.seed,
        calibration_episodes=args.calibration_episodes,
        model=ModelConfig(ensemble=args.ensemble),
        policy=replace(PolicyConfig(), episodes=args.episodes, threads=args.threads),
    )
    report = run_mbrl(config, out, progress=progress_of(args))
    for it in report.iterations:
        print(
            f"mbrl iteration {it.iteration}: {it.samples} samples, val MSE {it.val_mse:.3e}, "
            f"bound 3sigma {_fmt(it.bound_3sigma)}, {it.policy_episodes} episodes | "
            f"learnt model: return {it.model_eval['mean_return']:.2f}, "
            f"collisions/episode {it.model_eval['collision_rate']:.2f} | "
            f"real env: return {it.real_eval['mean_return']:.2f}, "
            f"success {it.real_eval['success_rate']:.0%}, "
            f"collisions/episode {it.real_eval['collision_rate']:.2f}"
        )
        for stem, cl in it.closed_loop.items():
            cov = cl["coverage"].get("local_episode") or {}
            print(
                f"  closed-loop bound {cl['file']}: local_episode held-out coverage of steps "
                f"{cov.get('step_coverage', float('nan')):.1%}, of episodes "
                f"{cov.get('episode_coverage', float('nan')):.1%} ({stem})"
            )
    return 0


def _add_model_options(p: argparse.ArgumentParser, hidden: bool = False) -> None:
    """The model's training options (``train-policy`` takes them, unlisted, for a model it must train)."""
    def shown(text: str) -> str:
        return argparse.SUPPRESS if hidden else text

    p.add_argument("--data", type=Path, default=None,
                   help=shown("transition file (none: <out>/data.npz, collected if absent)"))
    p.add_argument("--alpha", type=probability, default=0.05, help=shown("conformal level"))
    p.add_argument("--optimizer", choices=("lbfgs", "adam"), default="lbfgs", help=shown("model optimizer"))
    p.add_argument("--hidden", type=positive_int, nargs="+", default=[64, 64], help=shown("hidden widths"))
    p.add_argument("--ensemble", type=positive_int, default=DEFAULT_ENSEMBLE,
                   help=shown("ensemble members, their spread scales the local bound (1: one model)"))


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = add_parser(subparsers, "collect", "collect transitions (s, a, Δs) from an environment")
    _common(p, "number of transitions")
    p.add_argument("--episode-steps", type=positive_int, default=10, help="random episodes' length")
    p.add_argument("--policy", type=Path, default=None, help="collect with this SB3 policy zip (from S0)")
    p.add_argument("--noise", type=action_noise, default=0.0, help="Gaussian action noise with --policy")
    p.set_defaults(func=cmd_collect)

    p = add_parser(subparsers, "train-model", "learn the dynamics model and its error bound")
    _common(p, "transitions to train on")
    _add_model_options(p)
    p.add_argument("--force", action="store_true",
                   help="replace the run folder's model.pt, keeping the old one in previous_model_<hash>/")
    p.set_defaults(func=cmd_train_model)

    p = add_parser(subparsers, "train-policy", "train an SB3 SAC policy on the learnt model")
    _common(p, "transitions for the model if it must be trained first")
    add_episodes(p)
    p.add_argument("--model", type=Path, default=None, help="model file (none: <out>/model.pt)")
    _add_model_options(p, hidden=True)
    p.add_argument("--n-envs", type=positive_int, default=None,
                   help="learnt-model envs stepped together (none: PolicyConfig's, 16)")
    p.add_argument("--eval-starts", type=positive_int, default=50, help="S0 starts for the final evaluation")
    p.set_defaults(func=cmd_train_policy)

    p = add_parser(subparsers, "calibrate",
                   "calibrate the error bound on a policy's closed-loop transitions in the real env")
    p.add_argument("--run", type=Path, required=True, help="run folder with model.pt (and error_bound.json)")
    p.add_argument("--policy", required=True, help="policy zip (a path, or a name in the run folder)")
    p.add_argument("--episodes", type=positive_int, default=200, help="episodes from S0")
    add_seed(p, "seed of starts and split")
    p.add_argument("--alpha", type=probability, default=0.05, help="conformal level")
    p.add_argument("--holdout", type=probability, default=0.3, help="share of episodes held out")
    p.add_argument("--report", type=Path, default=None,
                   help="verifier report.json, relative to --run or a path: start only in its S_safe")
    p.add_argument("--model", type=Path, default=None,
                   help="model file, relative to --run or a path (none: <run>/model.pt)")
    p.add_argument("--out", type=Path, default=None,
                   help="bound file (none: <run>/error_bound_<policy stem>.json)")
    add_threads(p)
    add_env_config(p)
    p.set_defaults(func=cmd_calibrate)

    p = add_parser(subparsers, "mbrl", "Algorithm 1: data, model, policy, then k-1 policy-data rounds")
    _common(p, "random transitions of iteration 0")
    p.add_argument("--iterations", type=positive_int, default=1, help="model/policy rounds (1: the paper)")
    p.add_argument("--policy-samples", type=positive_int, default=1000,
                   help="policy transitions per further round")
    add_episodes(p)
    p.add_argument("--ensemble", type=positive_int, default=DEFAULT_ENSEMBLE, help="ensemble members")
    p.add_argument("--calibration-episodes", type=positive_int, default=200,
                   help="real-env episodes per checkpoint for the closed-loop bound, from iteration 1 on")
    p.set_defaults(func=cmd_mbrl)


__all__ = ["add_commands"]
