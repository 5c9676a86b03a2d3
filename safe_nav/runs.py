"""The run folder: one API to load what training wrote, verify a policy of it and write the report.

A run folder (written by ``safe-nav collect / train-model / train-policy / calibrate``, by
:func:`run_pipeline` and by the reproduce stages)::

    runs/<env>/<name>/env_config.json  data.npz  model.pt  model_report.json  error_bound.json
                      policy_ep100.zip ... policy_report.json  error_bound_policy_ep600.json (calibrate)
    runs/<env>/<name>/verify_<policy>_<fingerprint>[_<bound>][_grid<N>][_closedloop][_<scheme>]/
        report.json  report.npz  *.png

``load_run(path)`` gives a :class:`Run`: the env rebuilt with the folder's configuration, the model, its
bounds and its policies (loaded on demand, unpickling nothing unless asked to trust the file). Every
caller that verifies a run (``safe-nav verify`` and ``run``, the reproduce stages, the benchmarks, a
sweep) goes through :func:`verify_policy` and :func:`check_ground_truth`.

A report folder carries the policy file's stem and its behavioural fingerprint, so the reports of two
policies (two checkpoints, or a file from elsewhere with the same name) never replace each other, and it
is written whole (report, then figures) or replaced whole: stale figures never stay beside a new report.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from safe_nav_core.io import folder_swap, sweep_stale
from safe_nav_core.limits import regular_file

if TYPE_CHECKING:
    import gymnasium as gym

    from safe_nav_core.interfaces import StatePolicy
    from training.error_bound import ErrorBound
    from training.model import LearnedModel
    from verifier.ground_truth import TrueRollouts
    from verifier.levelset.settings import SolverSettings
    from verifier.report import SafetyReport

MODEL_FILE = "model.pt"
# The default bound: calibrated on the policy's own closed-loop transitions in the real env (split conformal,
# coverage measured on held-out episodes): "local" (q·σ(s, a)) for an ensemble, "conformal" for one model.
CALIBRATED = "calibrated"
TRAJECTORY = "trajectory"  # training.trajectory_bound: closed-loop episodes against the model's own path
CALIBRATION_EPISODES = 200
BOUND_FILE = "error_bound.json"
MODEL_REPORT = "model_report.json"  # validation MSE, std, max |residual| (training.mbrl and reproduce)
CALIBRATIONS = ("auto", "validation")
SAFE_SET_DIR = "safe_set"  # <run>/safe_set/: safe-nav safe-set's S* and its figures


@dataclass
class Run:
    """A loaded run folder. Close it (or use it as a context manager) to close the env.

    Attributes:
        path: the folder.
        env: the env it was made for, with its configuration (``env_config.json``; the defaults for an
            old folder without one).
        model: the learnt model (``model.pt``, loaded ``weights_only``), checked against the env.
        policies: ``{file name: path}`` of the policy checkpoints in the folder (``policy_ep*.zip``).
    """

    path: Path
    env: gym.Env
    model: LearnedModel
    policies: dict[str, Path] = field(default_factory=dict)

    @property
    def env_id(self) -> str:
        return self.model.env_id

    @property
    def geometry(self) -> Any:
        return self.env.unwrapped.geometry

    def policy_path(self, policy: str | os.PathLike[str]) -> Path:
        """A policy file: a relative name in the folder first (``policy_ep600.zip`` is the run's, whatever
        the working directory holds), else the path as given."""
        path = resolve_in_run(self.path, policy)
        if not regular_file(path, "policy file"):
            known = ", ".join(sorted(self.policies)) or "none"
            raise FileNotFoundError(f"policy file {path} not found (the run folder has: {known}); train "
                                    "one with safe-nav train-policy")
        return path

    def policy(self, policy: str | os.PathLike[str], trusted: bool = False, **options: Any) -> Any:
        """The policy as a batched ``StatePolicy`` (``training.load_policy``: refuses files whose loading
        would run code unless ``trusted``; ``options``: its ``vecnormalize`` and ``action_rescale``; a
        ``vecnormalize`` file, like the policy, is the folder's when it holds it)."""
        from training.policy import load_policy

        stats = options.get("vecnormalize")
        if isinstance(stats, (str, os.PathLike)):  # a file: the folder's first, as the policy's
            options = {**options, "vecnormalize": run_input(self.path, stats, "vecnormalize")}
        return load_policy(self.policy_path(policy), env_id=self.env_id, trusted=trusted, env_config=self.env,
                           **options)

    def bound_file(self, policy: str | os.PathLike[str] | None = None, calibration: str = "auto") -> Path:
        """``auto``: the policy's closed-loop bound file (``safe-nav calibrate``) when it exists, else the
        validation split's ``error_bound.json``; ``validation``: always the latter."""
        from training.error_bound import path_for

        if calibration not in CALIBRATIONS:
            raise ValueError(f"calibration must be one of {', '.join(CALIBRATIONS)}, not {calibration!r}")
        if calibration == "auto" and policy is not None:
            return path_for(self.path, self.policy_path(policy))
        return self.path / BOUND_FILE

    def bound(self, kind: str = "3sigma", policy: str | os.PathLike[str] | None = None,
              calibration: str = "auto", file: str | os.PathLike[str] | None = None,
              controller: Any = None) -> ErrorBound:
        """One error bound of the folder (see :meth:`bound_file`; ``file``: that bound file instead),
        checked against the model and the env, and against the policy it is for: a closed-loop bound file
        must record ``policy``'s SHA-256 (or, for a ``controller`` in code without a file, its
        behavioural fingerprint); one used with neither is refused."""
        from training import trajectory_bound
        from training.bound_checks import check_policy
        from training.error_bound import load, read_file

        path = self.bound_file(policy, calibration) if file is None else Path(file)
        policy_file = None if policy is None else self.policy_path(policy)
        print_ = None
        if policy_file is None and controller is not None:
            from verifier.fingerprint import policy_fingerprint

            print_ = policy_fingerprint(controller, self.geometry)
        if policy_file is None and print_ is None:  # no policy named: only a bound of no policy will do
            check_policy(read_file(path), path)
        loader = trajectory_bound.load if kind == trajectory_bound.KIND else load
        kw = {} if kind == trajectory_bound.KIND else {"kind": kind}
        return loader(path, **kw, env_id=self.env_id, model=self.model, env_config=self.env,
                      policy_file=policy_file, policy_fingerprint=print_)

    def calibrated_kind(self) -> str:
        """The kind ``bound="calibrated"`` stands for: ``local`` for an ensemble (σ from the members'
        spread), ``conformal`` for a single model (its σ is a constant floor)."""
        return "local" if self.model.ensemble_size > 1 else "conformal"

    def closed_loop_bound_file(self, policy: str | os.PathLike[str], seed: int = 0,
                               episodes: int = CALIBRATION_EPISODES, trusted: bool = False,
                               loaded: Any = None) -> Path:
        """The policy's closed-loop bound file (``error_bound_<policy stem>.json``), calibrated now
        (``training.calibration.calibrate_policy``: ``episodes`` real-env episodes from S0, 30 % held out)
        when it is missing or was made for another policy file (its recorded SHA-256 differs). ``loaded``:
        the controller already loaded from that file, with its options (None: load it here)."""
        from training.calibration import (
            CalibrationConfig,
            calibrate_policy,
            closed_loop_path,
            is_calibrated_for,
            save_result,
        )

        policy_path = self.policy_path(policy)
        path = closed_loop_path(self.path, policy_path)  # a file from elsewhere: its own, by its hash
        if not is_calibrated_for(path, policy_path):
            import logging

            logging.getLogger("safe_nav").info(
                f"calibrating the bound of {policy_path.name} on {episodes} closed-loop episodes in the real "
                f"env -> {path.name}")
            rng = np.random.default_rng(np.random.SeedSequence([seed, 2]))
            controller = self.policy(policy_path, trusted=trusted) if loaded is None else loaded
            result = calibrate_policy(self.model, controller, self.env, rng,
                                      CalibrationConfig(episodes=episodes))
            save_result(path, result, self.model, self.path / MODEL_FILE, policy_path, {"seed": seed},
                        self.path / BOUND_FILE)
        return path

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> Run:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def resolve_in_run(run: str | os.PathLike[str], name: str | os.PathLike[str]) -> Path:
    """A file named on the command line: a relative name that the run folder holds is the run's (not a
    file of that name in the working directory); anything else is the path as given. The one rule of every
    input file a command reads beside ``--run``: ``--policy``, ``--report``, ``--model``,
    ``--vecnormalize``."""
    path = Path(name)
    if not path.is_absolute() and (Path(run) / path).exists():
        return Path(run) / path
    return path


def run_input(run: str | os.PathLike[str], name: str | os.PathLike[str], what: str) -> Path:
    """:func:`resolve_in_run`, and FileNotFoundError naming every place looked in when the file is in
    neither (``what``: e.g. "--report")."""
    path = resolve_in_run(run, name)
    if path.is_file():
        return path
    if Path(name).is_absolute():
        raise FileNotFoundError(f"{what} {name}: no such file")
    raise FileNotFoundError(f"{what} {name}: no such file in the run folder ({Path(run) / name}) nor in the "
                            f"working directory ({Path.cwd() / name})")


def make_run_folder(out: Path, env_id: str, env_config: dict[str, Any] | None = None,
                    created: list[Path] | None = None) -> Path:
    """Create the run folder ``out`` (appended to ``created`` when new: the CLI removes it again if the
    command fails before writing anything into it) and write or check its ``env_config.json``."""
    from training.envs import make_env, record_run_env

    out = Path(out)
    if not out.exists():
        out.mkdir(parents=True)
        if created is not None:
            created.append(out)
    env = make_env(env_id, env_config)
    try:
        record_run_env(out, env, env_id)
    finally:
        env.close()
    return out


def load_run(path: str | os.PathLike[str], env_id: str | None = None) -> Run:
    """Load a run folder (see the module docstring).

    Raises:
        FileNotFoundError: the folder or its ``model.pt`` is missing (the message says what to run).
        ValueError: the files were made for another env or env configuration than the folder records.
    """
    from training.envs import load_run_env
    from training.model import LearnedModel

    run = Path(path)
    if not run.is_dir():
        raise FileNotFoundError(f"run folder {run} not found: make one with safe-nav run or safe-nav "
                                "train-model --out DIR")
    model_path = run / MODEL_FILE
    if not regular_file(model_path, "model file"):
        raise FileNotFoundError(f"{model_path} not found: train a model first (safe-nav train-model --out "
                                f"{run})")
    env = load_run_env(run, env_id=env_id)
    try:
        model = LearnedModel.load(model_path, env_config=env)
    except BaseException:
        env.close()
        raise
    policies = {p.name: p for p in sorted(run.glob("policy_ep*.zip"))}
    return Run(run, env, model, policies)


def verify_policy(run: Run, policy: StatePolicy, bound: ErrorBound, *, grid: int | str | None = None,
                  horizon: float | None = None, solver: SolverSettings | None = None, seed: int = 0,
                  progress: bool = False) -> SafetyReport:
    """``verifier.verification`` of a loaded policy on the run's model and env (its action processing and
    hard state bounds are part of what is verified)."""
    from verifier.verification import verify

    return verify(run.env, run.model, policy, bound, grid=grid, horizon=horizon, solver=solver,
                  progress=progress, rng=np.random.default_rng(seed))


def check_ground_truth(run: Run, report: SafetyReport, policy: StatePolicy, bound: ErrorBound | None = None,
                       *, starts: int = 2000, seed: int = 0, adversarial_sequences: int = 12,
                       progress: bool = False) -> TrueRollouts | None:
    """Fill ``report.ground_truth`` and ``report.adversarial`` (``verifier.ground_truth.evaluate``: the
    real env's dynamics from ``starts`` starts in S0, and the bound's coverage on those episodes)."""
    from verifier import ground_truth

    env = run.env.unwrapped
    return ground_truth.evaluate(report, env.geometry, policy, run.model, env.true_step, starts=starts,
                                 rng=np.random.default_rng(seed), adversarial_sequences=adversarial_sequences,
                                 process_actions=env.process_actions, error_bound=bound, progress=progress)


# the options that change a report's content, their defaults and their tag in the folder name
REPORT_OPTIONS = {"cfl": (0.75, "cfl{}"), "dtype": ("float32", "{}"), "gt_starts": (2000, "gt{}"),
                  "seed": (0, "seed{}"), "plots": (True, "noplots")}


def report_folder_name(policy_path: Path, report: SafetyReport, bound_kind: str, grid: int | str | None,
                       bound_file: Path, scheme: str, options: dict[str, Any] | None = None) -> str:
    """``verify_<policy>_<fingerprint>[_<bound>][_grid<N>][_closedloop][_<scheme>][_<options>]``: every
    option that changes the report's content gives its own folder, so that no verify replaces the report
    of another (``options``: the ``REPORT_OPTIONS`` that differ from their defaults are named, e.g.
    ``_float64_gt0_seed3_noplots``)."""
    from training.error_bound import DEFAULT_KIND
    from verifier.levelset.schemes import DEFAULT as DEFAULT_SCHEME

    suffix = "" if bound_kind == DEFAULT_KIND else f"_{bound_kind}"
    suffix += "" if grid is None else f"_grid{grid}"
    suffix += "" if bound_file.name == BOUND_FILE else "_closedloop"
    suffix += "" if scheme == DEFAULT_SCHEME else f"_{scheme}"
    for key, (default, tag) in REPORT_OPTIONS.items():
        value = (options or {}).get(key, default)
        if value != default:
            suffix += "_" + tag.format(f"{value:g}" if isinstance(value, float) else value)
    return f"verify_{policy_path.stem}_{report.fingerprints['policy'][:8]}{suffix}"


def check_writable(folder: Path) -> None:
    """Refuse, before any work, a folder the report cannot be written into (read-only, not ours)."""
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"the run folder {folder} is not writable: the report could not be written "
                              "after the verification; make it writable (chmod u+w) or copy the run folder")


def resolve_bound(run: Run, policy_path: Path, bound_kind: str = CALIBRATED, calibration: str = "auto",
                  seed: int = 0, trusted: bool = False, policy: Any = None) -> tuple[ErrorBound, str, Path]:
    """The bound to verify ``policy_path`` with, its kind and its file.

    ``calibrated`` (the default): the closed-loop bound file of the policy (made now if missing, see
    :meth:`Run.closed_loop_bound_file`), kind :meth:`Run.calibrated_kind`. Another kind: from
    :meth:`Run.bound_file` (``calibration`` auto or validation), e.g. ``3sigma`` of the validation split
    for the paper's reproduction. ``trajectory``: the trajectory bound of the policy's closed-loop bound
    file (made now if missing), which only closed-loop episodes give."""
    from training.error_bound import KINDS

    if bound_kind in (TRAJECTORY, CALIBRATED):  # both only from the policy's own closed-loop episodes
        if calibration != "auto":
            raise ValueError(f"the {bound_kind} bound is calibrated on closed-loop data, not on the "
                             "validation split: use calibration='auto' (--calibration auto), or name a "
                             f"per-step kind ({', '.join(KINDS)})")
        path = run.closed_loop_bound_file(policy_path, seed=seed, trusted=trusted, loaded=policy)
        kind = TRAJECTORY if bound_kind == TRAJECTORY else run.calibrated_kind()
        return run.bound(kind, policy_path, file=path), kind, path
    path = run.bound_file(policy_path, calibration)
    return run.bound(bound_kind, policy_path, calibration), bound_kind, path


def verify_run(
    run: str | os.PathLike[str] | Run,
    policy_file: str | os.PathLike[str],
    bound_kind: str = TRAJECTORY,
    grid: int | str | None = None,
    *,
    solver: SolverSettings | None = None,
    gt_starts: int = 2000,
    seed: int = 0,
    plots: bool = True,
    trusted: bool = False,
    progress: bool = False,
    calibration: str = "auto",
    policy_options: dict[str, Any] | None = None,
) -> tuple[SafetyReport, Path]:
    """Verify one policy of a run folder and check it against ground truth (``gt_starts`` > 0); writes
    ``verify_<policy>_<fingerprint>[...]/report.json`` (+ .npz, figures) beside the run's files. Returns
    the report and the path of ``report.json``. ``policy_options``: ``load_policy``'s ``vecnormalize``
    and ``action_rescale``; ``solver``: the ``verifier.SolverSettings`` of the verification.

    ``bound_kind``: ``trajectory`` (the default: the trajectory route of the policy's closed-loop
    episodes, whose default ``grid`` is ``"auto"`` in 2-D: its nominal paths keep only q plus the grid's
    band from C), ``calibrated`` (a per-step box on the same episodes, see :func:`resolve_bound`) or a kind
    of the bound files (``3sigma``: the paper's)."""
    loaded = run if isinstance(run, Run) else load_run(run)
    try:
        check_writable(loaded.path)
        _sweep(loaded.path)
        if gt_starts:  # its cost is known before the verification: refuse it now, not after
            from verifier.ground_truth_cost import check_ground_truth_cost

            geometry = loaded.geometry
            check_ground_truth_cost(geometry, gt_starts, int(round(geometry.horizon / geometry.dt)))
        policy_path = loaded.policy_path(policy_file)
        import logging

        logging.getLogger("safe_nav").info(f"verifying the policy file {policy_path.resolve()}")
        policy = loaded.policy(policy_path, trusted=trusted, **(policy_options or {}))
        bound, bound_kind, bound_file = resolve_bound(loaded, policy_path, bound_kind, calibration, seed,
                                                      policy=policy)
        if grid is None and bound_kind == TRAJECTORY and loaded.geometry.dim == 2:
            grid = "auto"  # its paths keep only q plus the band from C; a 3-D refinement takes minutes
        report = verify_policy(loaded, policy, bound, grid=grid, solver=solver, seed=seed, progress=progress)
        truth = None
        if gt_starts > 0:
            truth = check_ground_truth(loaded, report, policy, bound, starts=gt_starts, seed=seed,
                                       progress=progress)
        settings = solver or _default_solver()
        options = {"cfl": settings.cfl, "dtype": settings.dtype, "gt_starts": gt_starts, "seed": seed,
                   "plots": plots}
        out = loaded.path / report_folder_name(policy_path, report, bound_kind, grid, bound_file,
                                               report.scheme, options)
        paths = None
        if plots:  # the counterexample's evidence, drawn in the figures
            from verifier.ground_truth import counterexample_trajectories

            env = loaded.env.unwrapped
            paths = counterexample_trajectories(report, env.geometry, policy, loaded.model, env.true_step,
                                                env.process_actions)
        path = write_report_folder(out, report, loaded.geometry, truth if plots else None, plots, paths)
    finally:
        if not isinstance(run, Run):
            loaded.close()
    return report, path


def _sweep(folder: Path) -> None:
    """Remove what killed writers left in the run folder (``safe_nav_core.io.sweep_stale``), saying so."""
    import logging

    for entry in sweep_stale(folder):
        logging.getLogger("safe_nav").info(f"removed {entry.name}, left in {folder} by a process that was "
                                           "killed while writing")


def _default_solver() -> SolverSettings:
    from verifier.levelset.settings import SolverSettings

    return SolverSettings()


def safe_set_run(run: str | os.PathLike[str], grid=None, bound_kind: str = "3sigma",
                 horizon: float | None = None, *, solver: SolverSettings | None = None,
                 report_path: Path | None = None, plots: bool = True, progress: bool = False):
    """Compute and write ``<run>/safe_set/`` (``safe-nav safe-set``); returns ``(SafeSetReport, path of
    safe_set.json, coverage)``.

    ``grid``: nodes per axis, a ``Grid`` or None (the report's grid with ``report_path``, else the default).
    ``report_path``: a controller's ``report.json``, relative to ``run`` (as a policy is) or a path.
    """
    from training.threads import set_torch_threads
    from verifier.maximal_safe_set import coverage, safe_set
    from verifier.report import SafetyReport

    set_torch_threads(1)
    if report_path is not None:
        report_path = run_input(run, report_path, "--report")
    safety = SafetyReport.load(report_path) if report_path is not None else None
    if safety is not None and grid is None:
        grid = safety.grid  # coverage needs S* on the controller's grid
    with load_run(run) as loaded:
        bound = loaded.bound(bound_kind, calibration="validation")
        report = safe_set(loaded.env, loaded.model, bound, grid=grid, horizon=horizon, solver=solver,
                          progress=progress)
        cov = None if safety is None else coverage(safety, report, check_bound=False)  # checked first
        out = loaded.path / SAFE_SET_DIR
        with folder_swap(out) as tmp:  # written whole, then swapped in: no stale S* or figures
            report.save(tmp / "safe_set.json")
            if plots:
                from verifier.safe_set_plots import write_safe_set_figures

                write_safe_set_figures(report, loaded.geometry, tmp, safety)
    return report, out / "safe_set.json", cov


def calibrate_run(run: str | os.PathLike[str], policy_file: str | os.PathLike[str], *,
                  model_file: str | os.PathLike[str] | None = None,
                  env_config_file: str | os.PathLike[str] | None = None,
                  report: str | os.PathLike[str] | None = None, episodes: int = CALIBRATION_EPISODES,
                  holdout: float = 0.3, alpha: float = 0.05, seed: int = 0,
                  out: str | os.PathLike[str] | None = None, threads: int | None = 1
                  ) -> tuple[Any, Path, Path, str, str]:
    """Calibrate a policy's bound on its own closed-loop episodes in the real env (``safe-nav calibrate``,
    ``training.calibration``) and write ``error_bound_<policy>.json`` into the run folder (or ``out``).

    The env is the run folder's (``env_config_file``, when given, must be the folder's configuration); with
    ``report`` the episodes start in that report's S_safe instead of all of S0. ``policy_file``,
    ``model_file`` and ``report`` are relative to ``run`` when it holds them, else paths as given
    (:func:`resolve_in_run`). Returns ``(result, bound
    file, policy path, where the starts came from, env id)``."""
    from safe_nav_envs.config import check_env_config, load_env_config
    from training.calibration import CalibrationConfig, calibrate_policy, closed_loop_path, save_result
    from training.envs import load_run_env, make_env, run_env_record
    from training.model import LearnedModel
    from training.policy import load_policy
    from training.threads import set_torch_threads

    set_torch_threads(threads)
    run = Path(run)
    model_path = run_input(run, model_file, "--model") if model_file else run / MODEL_FILE
    if not model_path.is_file():
        raise FileNotFoundError(f"model file not found: {model_path} (train one: safe-nav train-model)")
    if report:
        report = run_input(run, report, "--report")
    model = LearnedModel.load(model_path)
    if env_config_file:  # must be the run folder's configuration (when it records one)
        env_id, config = load_env_config(env_config_file, model.env_id)
        env = make_env(env_id or model.env_id, config)
        recorded = run_env_record(run)
        if recorded is not None:
            try:
                check_env_config(recorded, env, what=f"run folder {run}")
            except ValueError:
                env.close()
                raise
    else:
        env = load_run_env(run, env_id=model.env_id)
    try:
        model.check_env(env, what=f"model {model_path}")
        policy_path = resolve_in_run(run, policy_file)
        path = Path(out) if out else closed_loop_path(run, policy_path)
        check_bound_out(path, run, policy_path, model_path)
        policy = load_policy(policy_path, env_id=model.env_id, env_config=env)
        accept, starts_from = _report_starts(report, env, model, policy)
    except BaseException:
        env.close()
        raise
    config = CalibrationConfig(episodes=episodes, holdout_fraction=holdout, alpha=alpha)
    try:
        result = calibrate_policy(model, policy, env, np.random.default_rng(seed), config, accept)
    finally:
        env.close()
    extra = {"seed": seed, "alpha": alpha, "holdout_fraction": holdout, "starts": starts_from}
    save_result(path, result, model, model_path, policy_path, extra, run / BOUND_FILE)
    return result, path, policy_path, starts_from, model.env_id


# what calibrate --out must never replace: the files a run folder holds, by their suffix
PROTECTED_SUFFIXES = (".pt", ".zip", ".onnx", ".npz", ".pkl", ".npy")


def check_bound_out(path: Path, run: Path, policy_path: Path, model_path: Path) -> None:
    """Refuse, before any work, a ``calibrate --out`` that would replace something other than this
    policy's own closed-loop bound: a folder, the model, the policy, data, a report, a configuration, the
    validation split's bound or the bound of another policy file."""
    from training.bound_checks import is_closed_loop
    from training.error_bound import BOUND_FORMAT, read_json

    what = f"calibrate --out {path}"
    if path.is_dir():
        raise ValueError(f"{what}: a folder; --out names the bound file to write (e.g. "
                         f"{path / 'bound.json'})")
    if path.suffix.lower() != ".json":
        raise ValueError(f"{what}: a bound file is JSON, name it *.json (a {path.suffix or 'suffix-less'} "
                         "file could be a model, a policy or data)")
    for other in (policy_path, model_path):
        if path.exists() and other.exists() and path.resolve() == other.resolve():
            raise ValueError(f"{what}: that is the {other.name} being calibrated; choose another file")
    if not path.exists():
        return
    if not regular_file(path, "bound file"):
        return
    try:
        payload = read_json(path, "file")
    except ValueError:
        payload = None
    if not isinstance(payload, dict) or payload.get("format") != BOUND_FORMAT:
        raise ValueError(f"{what}: the file exists and is not a SafeNav error-bound file (a report, a "
                         "configuration or other data?): it is kept; choose another --out")
    if not is_closed_loop(payload) or payload.get("policy_file") != policy_path.name:
        owner = f"policy {payload.get('policy_file')}" if is_closed_loop(payload) else "validation split"
        raise ValueError(f"{what}: the file is the bound of the {owner}, not of {policy_path.name}: it is "
                         "kept; choose another --out")


def _report_starts(report: str | os.PathLike[str] | None, env: Any, model: Any, policy: Any
                   ) -> tuple[Any, str]:
    """The start filter of ``calibrate --report`` (S_safe of a report made for this policy, model and env)
    and where the starts come from; ``(None, "S0")`` without a report."""
    if not report:
        return None, "S0"
    from verifier.problem import fingerprints_of
    from verifier.report import SafetyReport

    safety = SafetyReport.load(report)
    geometry = env.unwrapped.geometry
    mine = fingerprints_of(env, model, policy, None)
    stored = safety.fingerprints or {}
    for key in ("env", "env_config", "policy", "model"):
        if stored.get(key) != mine.get(key):
            raise ValueError(f"calibrate --report {report}: the report was made for another {key} "
                             f"(fingerprint {stored.get(key)}, this {key} {mine.get(key)}): pass the report "
                             "of this policy and model, or calibrate from all of S0 (no --report)")

    def accept(states: np.ndarray) -> np.ndarray:
        return safety.is_safe_start(states, geometry=geometry)

    return accept, f"S_safe of {report}"


def write_report_folder(out: Path, report: SafetyReport, geometry: Any, truth: Any, plots: bool,
                        trajectories: dict[str, np.ndarray] | None = None) -> Path:
    """Write the report (and figures) into a fresh sibling folder, then swap it in for ``out``: a folder
    holds one report and its own figures, never a mix of two runs. ``trajectories``: the counterexample's
    rollouts to draw (``verifier.ground_truth.counterexample_trajectories``)."""
    with folder_swap(out) as tmp:
        report.save(tmp / "report.json")
        if plots:
            from verifier.plots import write_report_figures

            starts, unsafe = (truth.starts, truth.unsafe) if truth else (None, None)
            write_report_figures(report, geometry, tmp, starts, unsafe, trajectories=trajectories)
    return out / "report.json"


def run_pipeline(
    env_id: str,
    run: str | os.PathLike[str],
    samples: int = 1000,
    episodes: tuple[int, ...] = (100, 300, 600),
    seed: int = 0,
    threads: int | None = 1,
    progress: bool = True,
    ensemble: int = 1,
    env_config: dict[str, Any] | None = None,
) -> Any:
    """collect + train-model + train-policy into ``run`` (one Algorithm-1 iteration, ``training.run_mbrl``);
    logs a summary and returns the ``MBRLReport``.

    ``ensemble``: model members (1, the paper's single model, by default; ``train-model`` defaults to 5).
    ``env_config``: the env's configuration (``gym.make`` keywords; None: the defaults), recorded in
    ``run/env_config.json`` (a run folder of another configuration is refused with a ``ValueError``)."""
    import logging
    from dataclasses import replace

    from training.agent import PolicyConfig
    from training.mbrl import MBRLConfig, run_mbrl
    from training.model import ModelConfig
    from training.threads import set_torch_threads

    set_torch_threads(threads)
    config = MBRLConfig(
        env_id=env_id,
        env_config=None if env_config is None else dict(env_config),
        samples=samples,
        iterations=1,
        seed=seed,
        model=ModelConfig(ensemble=ensemble),
        policy=replace(PolicyConfig(), episodes=tuple(episodes), threads=threads),
    )
    report = run_mbrl(config, run, progress=progress)
    it = report.final
    logging.getLogger("safe_nav").info(
        f"training: {it.samples} samples, val MSE {it.val_mse:.3e}, val std {fmt_vector(it.val_std)}, "
        f"bound 3sigma {fmt_vector(it.bound_3sigma)} | {it.policy_episodes} episodes, checkpoints "
        f"{sorted(it.checkpoints)} | from S0, learnt model: return {it.model_eval['mean_return']:.1f}, "
        f"collisions/episode {it.model_eval['collision_rate']:.2f}; real env: return "
        f"{it.real_eval['mean_return']:.1f}, success {it.real_eval['success_rate']:.0%}, "
        f"collisions/episode {it.real_eval['collision_rate']:.2f} | "
        + ", ".join(f"{k} {v:.0f}s" for k, v in it.seconds.items())
    )
    return report


def fmt_vector(values: Any) -> str:
    return "[" + ", ".join(f"{float(v):.2e}" for v in values) + "]"


__all__ = ["Run", "check_ground_truth", "load_run", "run_pipeline", "verify_policy", "verify_run",
           "write_report_folder"]
