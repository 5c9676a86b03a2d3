"""Closed-loop calibration of the modeling-error bound on a controller's own transitions.

A bound calibrated on the model's validation split (random actions over the arena) says nothing about the
states and actions a trained controller visits: there the model may err more (distribution shift). This
module rolls the controller out in the real environment and calibrates the bound on those transitions:

1. ``safe_nav_envs.starts.sample_starts``: i.i.d. starts from S0 (optionally only those an ``accept``
   test keeps, e.g. S_safe of a previous verifier report).
2. ``rollout``: all episodes stepped together with the env's batched ``true_step`` (equal to the simulator
   in free space) and ``process_actions`` (the action clipping of ``step``); an episode stops after the step
   that ends in a collision, in the goal or outside the arena, or at the time limit. That last transition
   is kept: it is what the free-space model must predict to tell whether C is reached.
3. ``calibrate``: split the episodes into calibration and held-out ones (whole episodes, seeded); the
   residuals ``r = Δŝ - Δs`` and σ(s, a) of the calibration episodes give every per-step bound kind
   (``training.error_bound.BOUND_KINDS``: 3sigma, conformal, local, local_episode); each bound's coverage
   is measured on the held-out episodes only (share of steps covered, share of whole episodes covered, largest
   ``|r_i| / d_i``) and stored with it;
4. with the learnt model's nominal closed loop from the same starts (``calibrate_policy`` rolls it out),
   the trajectory bound too (``training.trajectory_bound``: how much closer to C each real episode comes
   than the model's own path), its coverage measured on the same held-out episodes.

Episodes are exchangeable when their starts are i.i.d. and the controller and the env are fixed: then
``local_episode`` has ``P(every step of a fresh episode covered) >= 1 - alpha``. These transitions are
never added to the model's training data (the rollouts are drawn here, with their own generator).
Everything is a function of arrays and a ``numpy.random.Generator``; nothing global.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav_core.io import file_sha256
from safe_nav_envs.starts import sample_starts
from training import error_bound as eb
from training import trajectory_bound as tb
from training.envs import wrap_deltas


@dataclass(frozen=True)
class CalibrationConfig:
    """``episodes`` rolled out (calibration + held-out); ``holdout_fraction`` of them (at least one) are
    kept for the coverage check only; ``max_steps`` None: the env's time limit."""

    episodes: int = 200
    holdout_fraction: float = 0.3
    alpha: float = 0.05
    max_steps: int | None = None


@dataclass
class Rollouts:
    """Transitions of closed-loop episodes, flat: ``states``/``deltas`` (N, n), ``actions`` (N, m) as the env
    executed them, ``episode`` (N,) the episode id (0 .. K-1), ``step`` (N,) the step in the episode.
    ``starts`` (K, n); ``outcomes``: episodes ending in collision, goal, out_of_arena, time_limit."""

    states: np.ndarray
    actions: np.ndarray
    deltas: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    starts: np.ndarray
    outcomes: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.states)

    @property
    def n_episodes(self) -> int:
        return len(self.starts)

    def paths(self) -> list[np.ndarray]:
        """Each episode's real states in order, its last step's next state included: ``(K_e + 1, n)``."""
        out = []
        for e in range(self.n_episodes):
            rows = np.flatnonzero(self.episode == e)
            rows = rows[np.argsort(self.step[rows], kind="stable")]
            last = self.states[rows[-1]] + self.deltas[rows[-1]]
            out.append(np.concatenate([self.states[rows], last[None]], axis=0))
        return out

    def select(self, episodes: np.ndarray) -> Rollouts:
        """The transitions of the given episode ids, renumbered 0 .. len(episodes)-1 in the given order."""
        ids = np.asarray(episodes, dtype=np.int64).reshape(-1)
        new_id = np.full(self.n_episodes, -1, dtype=np.int64)
        new_id[ids] = np.arange(len(ids))
        keep = new_id[self.episode] >= 0
        return Rollouts(
            self.states[keep],
            self.actions[keep],
            self.deltas[keep],
            new_id[self.episode[keep]],
            self.step[keep],
            self.starts[ids],
        )


def rollout(
    policy: Callable[[np.ndarray], np.ndarray],
    true_step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    geometry: Any,
    starts: np.ndarray,
    max_steps: int,
    process_actions: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Rollouts:
    """Run ``policy`` (batched ``StatePolicy``) from every start at once in the dynamics ``true_step``.

    Per step and episode: ``a = process_actions(policy(s))``, ``s' = true_step(s, a)``; the episode ends
    after the step where ``s'`` is in collision, in the goal or outside the arena, or after ``max_steps``.
    The recorded delta of a periodic state dimension is wrapped (``training.envs.wrap_deltas``).
    """
    s = np.array(starts, dtype=np.float64, ndmin=2)
    if s.ndim != 2 or s.shape[1] != geometry.dim:
        raise ValueError(f"starts must have shape (K, {geometry.dim}), got {s.shape}")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    active = np.arange(len(s))
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("states", "actions", "deltas", "episode", "step")}
    outcomes = dict.fromkeys(("collision", "goal", "out_of_arena", "time_limit"), 0)
    for t in range(max_steps):
        states = s[active]
        actions = np.asarray(policy(states), dtype=np.float64)
        if process_actions is not None:
            actions = np.asarray(process_actions(actions), dtype=np.float64)
        nxt = np.asarray(true_step(states, actions), dtype=np.float64)
        delta = nxt - states
        if getattr(geometry, "periodic_dims", ()):  # a heading's change wrapped, as training.data records it
            delta = wrap_deltas(geometry, delta)
        for key, value in (
            ("states", states),
            ("actions", actions),
            ("deltas", delta),
            ("episode", active),
            ("step", np.full(len(active), t)),
        ):
            cols[key].append(value)
        collision = np.asarray(geometry.in_collision(nxt), dtype=bool)
        out = ~np.asarray(geometry.in_arena(nxt), dtype=bool) & ~collision
        goal = np.asarray(geometry.in_goal(nxt), dtype=bool) & ~collision & ~out
        outcomes["collision"] += int(collision.sum())
        outcomes["out_of_arena"] += int(out.sum())
        outcomes["goal"] += int(goal.sum())
        s[active] = nxt
        active = active[~(collision | out | goal)]
        if len(active) == 0:
            break
    outcomes["time_limit"] = int(len(active))
    flat = {k: np.concatenate(v) for k, v in cols.items()}
    order = np.lexsort((flat["step"], flat["episode"]))  # episode by episode, steps in order
    return Rollouts(
        flat["states"][order],
        flat["actions"][order],
        flat["deltas"][order],
        flat["episode"][order].astype(np.int64),
        flat["step"][order].astype(np.int64),
        np.array(starts, dtype=np.float64, ndmin=2),
        outcomes,
    )


def split_episodes(
    n_episodes: int, holdout_fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A seeded split of ``range(n_episodes)`` into (calibration, held-out) ids; at least one held out."""
    if not 0.0 < holdout_fraction < 1.0:
        raise ValueError(f"holdout_fraction must be in (0, 1), got {holdout_fraction}")
    if n_episodes < 2:
        raise ValueError(f"need at least 2 episodes to keep some held out, got {n_episodes}")
    perm = rng.permutation(n_episodes)
    n_hold = min(max(1, int(round(holdout_fraction * n_episodes))), n_episodes - 1)
    return np.sort(perm[n_hold:]), np.sort(perm[:n_hold])


def _predict_sigma(model: Any, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(model, "predict_with_sigma"):
        return model.predict_with_sigma(states, actions)
    return model.predict(states, actions), model.sigma(states, actions)


def measure(bound: eb.ErrorBound, model: Any, rollouts: Rollouts) -> dict[str, Any]:
    """``eb.coverage`` of ``bound`` on ``rollouts`` (residuals of ``model``; σ from ``model`` if local)."""
    pred = model.predict(rollouts.states, rollouts.actions)
    values = (bound.with_model(model) if bound.is_local else bound).at(rollouts.states, rollouts.actions)
    return eb.coverage(values, pred - rollouts.deltas, rollouts.episode)


@dataclass
class CalibrationResult:
    """The bounds (kind -> ``ErrorBound`` with ``source="closed-loop"`` and its held-out ``coverage``; with
    the nominal paths, also ``"trajectory"`` -> ``training.trajectory_bound.TrajectoryBound``), and the
    calibration and held-out episodes."""

    bounds: dict[str, eb.ErrorBound]
    calibration: Rollouts = field(repr=False)
    holdout: Rollouts = field(repr=False)
    outcomes: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        return {
            "calibration_episodes": self.calibration.n_episodes,
            "calibration_steps": len(self.calibration),
            "holdout_episodes": self.holdout.n_episodes,
            "holdout_steps": len(self.holdout),
            "outcomes": dict(self.outcomes),
            "coverage": {k: b.coverage for k, b in self.bounds.items()},
        }


def calibrate(
    model: Any,
    rollouts: Rollouts,
    rng: np.random.Generator,
    alpha: float = 0.05,
    holdout_fraction: float = 0.3,
    nominal: np.ndarray | None = None,
    geometry: Any = None,
    starts_from: str = "S0",
) -> CalibrationResult:
    """Bounds of every kind from the calibration episodes, coverage measured on the held-out ones.

    ``model``: a ``DynamicsModel`` with ``sigma`` (and ``weights_hash``, recorded in the bounds).
    ``nominal``: the model's nominal closed loop from each episode's start, ``(K, T + 1, n)``
    (``training.trajectory_bound.nominal_paths``), with the task's ``geometry``: the trajectory bound is
    calibrated too (``result.bounds["trajectory"]``). With ``geometry``, every bound's coverage records
    the held-out episodes' collisions (``coverage["holdout"]``, with ``starts_from``: "S0" when the starts
    were i.i.d. from all of S0), the first source of the real-system statement (``verifier.real_system``).
    Raises
    ValueError when there are too few calibration transitions or episodes for alpha for one of the kinds of
    ``training.error_bound.BOUND_KINDS`` (3sigma needs 2, conformal ``ceil(n_dims / alpha) - 1``, local
    ``ceil(1 / alpha) - 1`` steps, local_episode as many episodes).
    """
    cal_ids, hold_ids = split_episodes(rollouts.n_episodes, holdout_fraction, rng)
    cal, hold = rollouts.select(cal_ids), rollouts.select(hold_ids)
    pred, sigma = _predict_sigma(model, cal.states, cal.actions)
    residuals = pred - cal.deltas
    h = model.weights_hash() if hasattr(model, "weights_hash") else None
    bounds = eb.compute_bounds(residuals, alpha, sigma, cal.episode, "closed-loop", h, every_kind=True)
    bounds = {k: replace(b, n_episodes=cal.n_episodes) for k, b in bounds.items()}
    holdout = None
    paths = None if geometry is None else rollouts.paths()  # each episode's real states, built once
    if paths is not None:
        collided = np.array([bool(geometry.in_collision(p[-1:])[0]) for p in paths])
        holdout = {"episodes": int(len(hold_ids)), "collisions": int(collided[hold_ids].sum()),
                   "starts": starts_from}
    held = {} if holdout is None else {"holdout": holdout}
    bounds = {k: replace(b, coverage=measure(b, model, hold) | held) for k, b in bounds.items()}
    all_bounds: dict[str, Any] = dict(bounds)
    if nominal is not None:
        all_bounds[tb.KIND] = _trajectory_bound(rollouts, paths, nominal, geometry, cal_ids, hold_ids, alpha,
                                                h, holdout)
    return CalibrationResult(all_bounds, cal, hold, dict(rollouts.outcomes))


def _trajectory_bound(rollouts: Rollouts, paths: list[np.ndarray] | None, nominal: np.ndarray, geometry: Any,
                      cal_ids: np.ndarray, hold_ids: np.ndarray, alpha: float, model_hash: str | None,
                      holdout: dict[str, Any] | None) -> tb.TrajectoryBound:
    """The trajectory bound of the calibration episodes (same split as the per-step kinds); ``paths``:
    ``rollouts.paths()``."""
    if geometry is None:
        raise ValueError("the trajectory bound needs the task's geometry (its position dimensions)")
    nominal = np.asarray(nominal, dtype=np.float64)
    if nominal.ndim != 3 or len(nominal) != rollouts.n_episodes:
        raise ValueError(f"nominal paths must be (episodes={rollouts.n_episodes}, T + 1, n), got "
                         f"{nominal.shape}")
    scores = tb.episode_scores(paths, nominal, geometry.position_dims, geometry.sdf_unsafe)
    cal_scores = {k: v[cal_ids] for k, v in scores.items()}
    hold_scores = {k: v[hold_ids] for k, v in scores.items()}
    return tb.calibrate(cal_scores, hold_scores, alpha, geometry.position_dims, geometry.dim,
                        nominal.shape[1] - 1, model_hash, holdout)


ROLLOUT_COPIES = 3  # the per-step columns, their concatenation and the episode-ordered copy


def check_rollout_memory(episodes: int, steps: int, state_dim: int, action_dim: int,
                         max_memory: float | None = None) -> None:
    """Refuse, before any rollout, ``episodes`` of up to ``steps`` steps whose transitions would not fit
    in memory (``safe_nav_core.system.memory_cap``), with the estimate and what to do."""
    from safe_nav_core.system import format_bytes, memory_cap

    need = float(episodes) * steps * (2 * state_dim + action_dim + 2) * 8 * ROLLOUT_COPIES
    cap = memory_cap(max_memory)
    if need > cap:
        raise ValueError(f"calibrating on {episodes} episodes of up to {steps} steps would need about "
                         f"{format_bytes(need)} for their transitions, but {format_bytes(cap)} is allowed: "
                         f"use fewer episodes (--episodes; {CalibrationConfig.episodes} give a conformal "
                         "bound)")


def calibrate_policy(
    model: Any,
    policy: Callable[[np.ndarray], np.ndarray],
    env: Any,
    rng: np.random.Generator,
    config: CalibrationConfig | None = None,
    accept_start: Callable[[np.ndarray], np.ndarray] | None = None,
) -> CalibrationResult:
    """``sample_starts`` + ``rollout`` in ``env`` (a SafeNav env: its unwrapped ``geometry``, ``true_step``
    and ``process_actions``) + ``calibrate``."""
    config = config or CalibrationConfig()
    unwrapped = getattr(env, "unwrapped", env)
    geometry = unwrapped.geometry
    steps = config.max_steps or int(geometry.max_episode_steps)
    check_rollout_memory(config.episodes, steps, geometry.dim, int(np.prod(unwrapped.action_space.shape)))
    starts = sample_starts(geometry, config.episodes, rng, accept=accept_start)
    process = getattr(unwrapped, "process_actions", None)
    rolls = rollout(policy, unwrapped.true_step, geometry, starts, steps, process)
    # the nominal paths over the verifier's horizon (the env's time limit), not only max_steps
    nominal = tb.nominal_paths(model, policy, geometry, starts, max(steps, int(geometry.max_episode_steps)),
                               process)
    return calibrate(model, rolls, rng, config.alpha, config.holdout_fraction, nominal, geometry,
                     "S0" if accept_start is None else "the accepted part of S0")


# -------------------------------------------------------------------- files
bound_file_for = eb.policy_bound_name  # error_bound_<policy key>.json
closed_loop_path = eb.closed_loop_path  # the one naming rule of calibrate and verify


def is_calibrated_for(bound_path: str | os.PathLike[str], policy_path: str | os.PathLike[str]) -> bool:
    """Whether ``bound_path`` is a closed-loop bound file made for this very policy file: it exists, records
    the policy file's SHA-256 and holds the trajectory bound of the clearance score (a file from before
    that bound or that score is calibrated again). A file that records no hash (of before the hash was
    recorded) cannot be shown to be this policy's bound: ValueError, naming it (it is neither used nor
    replaced)."""
    path = Path(bound_path)
    if not path.is_file():
        return False
    payload = eb.read_file(path)
    recorded = payload.get("policy_sha256")
    if recorded is None:
        raise ValueError(f"{path}: a closed-loop bound file that records no policy_sha256, so it cannot be "
                         f"shown to be the bound of {policy_path}: move it away (it is kept) and calibrate "
                         "again")
    entry = (payload.get("bounds") or {}).get(tb.KIND)
    # a trajectory bound of before the clearance score is sound but looser: calibrated again
    current = isinstance(entry, dict) and entry.get("score") == "clearance"
    return recorded == file_sha256(policy_path) and current


def save_result(
    path: str | os.PathLike[str],
    result: CalibrationResult,
    model: Any,
    model_path: str | os.PathLike[str],
    policy_path: str | os.PathLike[str],
    extra: dict[str, Any] | None = None,
    reference: str | os.PathLike[str] | None = None,
    policy_fingerprint: str | None = None,
) -> Path:
    """Write ``result`` as a bound file (``training.error_bound.save``) naming the model (relative path) and
    its hash and the policy (with the policy file's SHA-256 when it is a file: ``is_calibrated_for``);
    ``extra`` goes into its "calibration" entry. With ``reference`` (a bound file
    such as error_bound.json) the coverage of that file's bounds on the same held-out episodes is stored
    too, under "reference_coverage" (kinds calibrated for another model are skipped). ``policy_fingerprint``
    (``verifier.fingerprint.policy_fingerprint`` of the controller) identifies a controller without a file."""
    from training.envs import config_fingerprint, env_spec

    path = Path(path)
    summary = result.summary()
    summary.pop("coverage")  # stored with each bound
    info: dict[str, Any] = {"policy_file": Path(policy_path).name, "calibration": summary | dict(extra or {})}
    if Path(policy_path).is_file():  # a controller in code (reproduce's "goal") has no file to hash
        info["policy_sha256"] = file_sha256(policy_path)
    if policy_fingerprint is not None:
        info["policy_fingerprint"] = policy_fingerprint
    if reference is not None and Path(reference).is_file():
        ref: dict[str, Any] = {}
        for kind in eb.KINDS:
            try:
                bound = eb.load(reference, kind, env_id=model.env_id, model=model)
            except ValueError:
                continue
            ref[kind] = measure(bound, model, result.holdout)
        info["reference_coverage"] = {"file": Path(reference).name, "coverage": ref}
    known = config_fingerprint(model.env_id) is not None
    geometry = env_spec(model.env_id, getattr(model, "env_config", None)).geometry if known else None
    return eb.save(
        path,
        result.bounds,
        env_id=model.env_id,
        state_names=geometry.state_names if geometry is not None else None,
        model_file=os.path.relpath(Path(model_path).resolve(), path.parent.resolve()),
        model_hash=model.weights_hash(),
        extra=info,
        env_config_hash=getattr(model, "env_config_hash", None),
    )
