"""Ground truth for a verdict and for S_safe (design.md section 5).

Two checks, both on batches of starts in S0:

- ``true_rollouts``: deterministic rollouts of the policy under the TRUE dynamics (the env's batched
  ``true_step``, which equals its simulator in free space), each labelled unsafe iff it touches C within
  the horizon before its episode ends (goal reached or arena left). Compared with the verifier's claimed
  S_safe by :func:`compare_with_claim`. Along the way the one-step residuals of the learnt model are
  recorded, so a report can say whether the error bound covered the true errors where it mattered.
- ``adversarial_rollouts``: rollouts of the AUGMENTED learnt model, ``s <- s + f_theta(s, pi(s)) + e``
  with ``e`` at corners of the error box (random per step, constant, and bang-bang switching). A start
  claimed safe that such a rollout drives into C is a verifier defect.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from safe_nav_core import trajectory_scores as ts
from safe_nav_core.interfaces import DynamicsModel, ErrorBound, StatePolicy
from safe_nav_core.progress import progress_bar
from safe_nav_envs.geometry import NavGeometry
from safe_nav_envs.starts import lattice_points, sample_starts
from verifier import real_system
from verifier.closed_loop import ActionMap, BoundMap, ClosedLoop, TrueStep, policy_actions
from verifier.rollouts import corner_signs, rollout

SEGMENT_CHECKS = 4  # points checked along each step's straight segment for contact with C
RESIDUAL_TOLERANCE = 1e-9  # rounding allowed when asking whether the bound covers the true residuals


@dataclass
class TrueRollouts:
    """Labels of the true-dynamics rollouts: ``unsafe[j]`` iff start ``j`` touched C within the horizon."""

    starts: np.ndarray
    unsafe: np.ndarray
    collision_step: np.ndarray  # first step touching C, -1 if none
    reached_goal: np.ndarray
    max_residual: np.ndarray | None  # per dimension, max |true - model| one-step error along the rollouts
    residual_steps: int  # steps whose residual was measured (those without contact)
    exceeding_steps: int  # of those, the steps with some |residual_i| above the bound d_i (if given)
    seconds: float
    max_ratio: float = float("nan")  # largest max_i |residual_i| / d_i(s, a) over the measured steps
    episode_covered: np.ndarray | None = None  # per start: every measured step within the bound
    paths: list[np.ndarray] | None = None  # with record=True: each start's states up to its episode's end


def _min_distance(geometry: NavGeometry, s: np.ndarray, s_next: np.ndarray) -> np.ndarray:
    """The smallest signed distance to C at the checked points of each step's segment."""
    return np.min([geometry.sdf_unsafe(s + (s_next - s) * (k / SEGMENT_CHECKS))
                   for k in range(1, SEGMENT_CHECKS + 1)], axis=0)


def _touches(geometry: NavGeometry, s: np.ndarray, s_next: np.ndarray) -> np.ndarray:
    """Whether the straight segment ``s -> s_next`` touches C (checked at a few points, ends included)."""
    return _min_distance(geometry, s, s_next) <= 0.0


def true_rollouts(
    geometry: NavGeometry,
    true_step: TrueStep,
    policy: StatePolicy,
    starts: np.ndarray,
    steps: int | None = None,
    model: DynamicsModel | None = None,
    bound: np.ndarray | BoundMap | None = None,
    process_actions: ActionMap | None = None,
    progress: bool = False,
    record: bool = False,
) -> TrueRollouts:
    """Roll ``policy`` out under ``true_step`` from every start at once (see the module docstring).
    ``record``: keep each episode's states (``paths``), for the trajectory bound's coverage.

    With ``model``, the one-step residuals ``true - model`` are measured along the way; with ``bound``
    too (a per-dimension ``d`` or a callable ``d(s, a) -> (M, n)``), the coverage is measured: the steps
    where some residual exceeds it, the largest residual / bound, and per start whether every step of
    its episode was covered.
    """
    t0 = time.perf_counter()
    starts = np.asarray(starts, dtype=np.float64)
    steps = geometry.max_episode_steps if steps is None else int(steps)
    m = len(starts)
    state = starts.copy()
    active = ~geometry.in_collision(state)
    unsafe = ~active
    collision_step = np.where(unsafe, 0, -1)
    reached = np.zeros(m, dtype=bool)
    max_res = np.zeros(geometry.dim) if model is not None else None
    res_steps = exceeding = 0
    max_ratio = 0.0
    covered = np.ones(m, dtype=bool)
    history = np.full((steps + 1, m, geometry.dim), np.nan) if record else None
    if history is not None:
        history[0] = state
    bar = progress_bar(steps, f"ground truth ({m} starts, true dynamics)", "step", enabled=progress,
                       leave=False)
    for t in range(steps):
        bar.update(1)
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        s = state[idx]
        a = policy_actions(policy, s)
        a = a if process_actions is None else np.asarray(process_actions(a), dtype=np.float64)
        s_next = np.asarray(true_step(s, a), dtype=np.float64)
        hit = _touches(geometry, s, s_next)
        if model is not None:
            free = ~hit
            if free.any():
                r = (s_next[free] - s[free]) - np.asarray(model.predict(s[free], a[free]), dtype=np.float64)
                max_res = np.maximum(max_res, np.abs(r).max(axis=0))
                res_steps += int(free.sum())
                if bound is not None:
                    d = bound(s[free], a[free]) if callable(bound) else np.asarray(bound, dtype=np.float64)
                    miss = (np.abs(r) > d + RESIDUAL_TOLERANCE).any(axis=1)
                    exceeding += int(miss.sum())
                    covered[idx[free][miss]] = False
                    with np.errstate(divide="ignore", invalid="ignore"):
                        ratio = np.where(np.abs(r) > 0, np.abs(r) / d, 0.0)
                    max_ratio = max(max_ratio, float(ratio.max()))
        goal = geometry.in_goal(s_next) & ~hit
        out = ~geometry.in_arena(s_next) & ~hit
        state[idx] = s_next
        if history is not None:
            history[t + 1, idx] = s_next
        unsafe[idx[hit]] = True
        collision_step[idx[hit]] = t + 1
        reached[idx[goal]] = True
        active[idx[hit | goal | out]] = False
    bar.close()
    paths = None
    if history is not None:
        lengths = (~np.isnan(history[..., 0])).sum(axis=0)
        paths = [history[:lengths[j], j] for j in range(m)]
    return TrueRollouts(starts, unsafe, collision_step, reached, max_res, res_steps, exceeding,
                        time.perf_counter() - t0, max_ratio if bound is not None else float("nan"),
                        covered if bound is not None else None, paths)


def compare_with_claim(claimed_safe: np.ndarray, truly_unsafe: np.ndarray) -> dict[str, float | int]:
    """Confusion counts of a claimed S_safe against ground truth, and the rates derived from them.

    ``false_safe_rate`` = claimed safe but truly unsafe / claimed safe (what a user of S_safe risks);
    ``conservatism`` = claimed unsafe but truly safe / truly safe; ``iou`` of claimed and true S_safe.
    """
    claimed = np.asarray(claimed_safe, dtype=bool)
    truly_safe = ~np.asarray(truly_unsafe, dtype=bool)
    tp = int((claimed & truly_safe).sum())  # safe, claimed safe
    fs = int((claimed & ~truly_safe).sum())  # false safe
    fu = int((~claimed & truly_safe).sum())  # false unsafe
    tn = int((~claimed & ~truly_safe).sum())
    union = tp + fs + fu
    return {
        "starts": int(claimed.size),
        "true_safe_claimed_safe": tp,
        "false_safe": fs,
        "false_unsafe": fu,
        "true_unsafe_claimed_unsafe": tn,
        "false_safe_rate": fs / max(1, tp + fs),
        "conservatism": fu / max(1, tp + fu),
        "iou": tp / union if union else 1.0,
        "true_safe_fraction": float(truly_safe.mean()),
        "claimed_safe_fraction": float(claimed.mean()),
    }


def adversarial_rollouts(
    geometry: NavGeometry,
    model: DynamicsModel,
    policy: StatePolicy,
    bound: np.ndarray | BoundMap,
    starts: np.ndarray,
    rng: np.random.Generator,
    sequences: int = 12,
    steps: int | None = None,
    resolution: float = 0.0,
    process_actions: ActionMap | None = None,
) -> dict[str, float | int]:
    """Drive the augmented learnt model from each start with corner disturbances (``verifier.rollouts``):
    every constant corner, and ``sequences`` minus those split between random and switching ones.

    The rollouts are discrete-time (one env step each) while the tubes are computed in continuous time
    on a grid, so a rollout from a start near the edge of S_safe may graze C by a fraction of a grid
    cell. A *defect* is a start from which some rollout gets deeper into C than ``resolution`` (the
    grid spacing): beyond grid resolution. Returns the counts: starts checked, rollouts run,
    ``touching`` (starts with a rollout touching C at all), ``defects``, and the smallest signed
    distance to C reached (negative: inside). Actions go through ``process_actions`` (the env's) and
    states through the geometry's hard-bound clamp, as the verified closed loop does.
    """
    return _adversarial(geometry, model, policy, bound, starts, rng, sequences, steps, resolution,
                        process_actions)[0]


def _adversarial(
    geometry: NavGeometry,
    model: DynamicsModel,
    policy: StatePolicy,
    bound: np.ndarray | BoundMap,
    starts: np.ndarray,
    rng: np.random.Generator,
    sequences: int,
    steps: int | None,
    resolution: float,
    process_actions: ActionMap | None,
) -> tuple[dict[str, float | int], np.ndarray]:
    """:func:`adversarial_rollouts` and, per start, the smallest signed distance to C its rollouts reach."""
    t0 = time.perf_counter()
    starts = np.asarray(starts, dtype=np.float64)
    steps = geometry.max_episode_steps if steps is None else int(steps)
    if callable(bound):
        bound_at = bound
    else:
        d = np.asarray(bound, dtype=np.float64).reshape(1, -1)

        def bound_at(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
            return d
    result = {"starts": int(len(starts)), "rollouts": 0, "touching": 0, "defects": 0,
              "resolution": float(resolution), "min_distance_to_unsafe": float("inf"), "seconds": 0.0}
    if len(starts) == 0:
        return result, np.zeros(0)
    n_corners = 2**geometry.dim
    rest = max(0, sequences - n_corners)
    seqs = corner_signs(geometry.dim, steps, rng, random=rest // 2, switching=rest - rest // 2)[1:]
    signs = np.stack([seq for _, seq in seqs])
    k = len(signs)
    loop = ClosedLoop(model, policy, bound=bound_at, process=process_actions, clamp=geometry.clamp_states)
    ro = rollout(loop, geometry, np.repeat(starts, k, axis=0), np.tile(signs, (len(starts), 1, 1)), steps)
    # closest approach while the rollout stays in the arena (leaving it ends its episode)
    b, k1, n = ro.states.shape
    sd = geometry.sdf_unsafe(ro.states.reshape(-1, n)).reshape(b, k1)
    sd = np.where(np.arange(k1)[None] <= np.minimum(ro.in_arena_until, k1 - 1)[:, None], sd, np.inf)
    per_start = sd.min(axis=1).reshape(len(starts), k).min(axis=1)
    result.update(
        rollouts=int(b),
        touching=int((per_start <= 0.0).sum()),
        defects=int((per_start < -resolution).sum()),
        min_distance_to_unsafe=float(per_start.min()),
        seconds=time.perf_counter() - t0,
    )
    return result, per_start


def counterexample_trajectories(report, geometry: NavGeometry, policy: StatePolicy, model: DynamicsModel,
                                true_step: TrueStep | None = None, process_actions: ActionMap | None = None,
                                ) -> dict[str, np.ndarray]:
    """The report's counterexample as states to draw (``verifier.write_report_figures``' ``trajectories``).

    Args:
        report: a ``SafetyReport`` (its ``counterexample``, when it has one, and its horizon).
        geometry: the env's ``NavGeometry`` (``env.unwrapped.geometry``): state clamping and wrapping, C.
        policy: the controller the report verified, ``(M, n) -> (M, m)``.
        model: the learnt model the report verified (``predict(states, actions)``).
        true_step: the true dynamics, ``(states, actions) -> next states`` (``env.unwrapped.true_step``);
            None: no ``"true"`` path.
        process_actions: the env's action processing (``env.unwrapped.process_actions``), as verified.

    Returns:
        ``{"model": (k + 1, n), "true": (j + 1, n)}``: ``"model"``, the counterexample's disturbed rollout
        in the augmented learnt model (``clamp(s + f(s, a) + e_k)``, its recorded disturbances, up to the
        collision), and ``"true"``, the policy's episode from the same start in the true dynamics (until it
        touches C, reaches the goal or leaves the arena, or the horizon). Empty without a counterexample.
    """
    cex = report.counterexample
    if not cex:
        return {}
    wrap = geometry.wrap_states if geometry.periodic_dims else None
    loop = ClosedLoop(model, policy, bound=lambda s, a: np.zeros_like(s), process=process_actions,
                      clamp=geometry.clamp_states, wrap=wrap)
    s = np.asarray(cex["start"], dtype=np.float64).reshape(1, geometry.dim)
    states = [s[0]]
    for e in np.asarray(cex.get("disturbance") or np.zeros((0, geometry.dim)), dtype=np.float64):
        s = loop.step(s, e.reshape(1, -1))
        states.append(s[0])
    out = {"model": np.array(states)}
    if true_step is not None:
        s = np.asarray(cex["start"], dtype=np.float64).reshape(1, geometry.dim)
        states = [s[0]]
        for _ in range(int(round(report.horizon / geometry.dt))):
            s_next = np.asarray(true_step(s, loop.actions(s)), dtype=np.float64)
            states.append(s_next[0])
            hit = _touches(geometry, s, s_next)[0]
            s = s_next
            if hit or geometry.in_goal(s)[0] or not geometry.in_arena(s)[0]:
                break
        out["true"] = np.array(states)
    return out


def known_colliding_starts(report, geometry: NavGeometry) -> np.ndarray:
    """The starts in S0 the report already has evidence against: its counterexample's start (``(k, n)``;
    empty without one). The ground truth rolls them out in the true dynamics with its own starts."""
    cex = report.counterexample
    if not cex or cex.get("start") is None:
        return np.zeros((0, geometry.dim))
    return np.asarray([cex["start"]], dtype=np.float64).reshape(1, geometry.dim)


def evaluate(
    report,
    geometry: NavGeometry,
    policy: StatePolicy,
    model: DynamicsModel,
    true_step: TrueStep | None,
    starts: int = 2000,
    rng: np.random.Generator | None = None,
    adversarial_sequences: int = 12,
    process_actions: ActionMap | None = None,
    error_bound=None,
    progress: bool = False,
) -> TrueRollouts | None:
    """Fill ``report.ground_truth`` and ``report.adversarial`` (a
    :class:`~verifier.report.SafetyReport`).

    The claimed S_safe is ``report.is_safe_start`` (with its default margin). The true-dynamics part is
    skipped when ``true_step`` is None. Its starts are ``starts`` samples of S0 and every start the
    report already has evidence against: the counterexample's and those whose adversarial rollouts touch
    C (``known_starts``, of which ``known_colliding`` collide in the true dynamics), so a counterexample
    that collides in the true dynamics always makes the ground-truth verdict "unsafe".
    The ground-truth verdict is "unsafe" iff some start collides;
    ``verdict_agrees`` iff the report's verdict is that same word (an "inconclusive" never agrees), and
    ``false_safe_verdict`` iff the report says "safe" while some start collides (must never happen).
    ``coverage`` is the bound measured on these held-out closed-loop episodes of the verified policy in
    the real env (never used for calibration): the share of steps covered, of whole episodes covered,
    and the largest residual / bound. Pass ``error_bound`` (the object given to ``verify``) for a
    state-dependent bound; else the report's constant ``d`` is measured.
    Returns the true-dynamics rollouts (their starts and labels, for plots), or None.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    points = sample_starts(geometry, starts, rng, lattice=True)
    n_lattice = len(lattice_points(geometry, starts))
    claimed = report.is_safe_start(points, geometry=geometry)
    steps = int(round(report.horizon / geometry.dt))
    truth = None
    trajectory = bool(getattr(error_bound, "is_trajectory", False))
    bound = np.asarray(report.error_bound)
    local = isinstance(error_bound, ErrorBound) and bool(error_bound.is_local)
    bound_map = error_bound.at if local else None
    adv, closest = _adversarial(
        geometry, model, policy, bound_map or bound, points[claimed], rng,
        sequences=adversarial_sequences, steps=steps, resolution=float(np.max(report.grid.spacing)),
        process_actions=process_actions,
    )
    report.adversarial = adv
    report.timings["adversarial"] = adv["seconds"]
    if true_step is not None:
        # the starts the report already knows to be dangerous join the sampled ones, so the ground truth
        # cannot call "safe" what the report's own counterexample or adversarial rollouts hit
        known = np.concatenate([known_colliding_starts(report, geometry), points[claimed][closest <= 0.0]])
        points = np.concatenate([points, known])
        claimed = np.concatenate([claimed, report.is_safe_start(known, geometry=geometry)
                                  if len(known) else np.zeros(0, bool)])
        truth = true_rollouts(geometry, true_step, policy, points, steps=steps, model=model,
                              bound=bound_map or bound, process_actions=process_actions, progress=progress,
                              record=trajectory)
        gt = compare_with_claim(claimed, truth.unsafe)
        gt.update(
            sampled_starts=int(len(points) - len(known)),
            known_starts=int(len(known)),
            known_colliding=int(truth.unsafe[len(points) - len(known):].sum()),
            verdict="unsafe" if truth.unsafe.any() else "safe",
            verdict_agrees=report.verdict == ("unsafe" if truth.unsafe.any() else "safe"),
            false_safe_verdict=bool(report.verdict == "safe" and truth.unsafe.any()),
            reached_goal_fraction=float(truth.reached_goal.mean()),
            max_true_residual=truth.max_residual.tolist(),
            bound_covers_residuals=bool(truth.exceeding_steps == 0),
            residual_steps_exceeding_bound=truth.exceeding_steps,
            residual_steps=truth.residual_steps,
            coverage=_trajectory_coverage(error_bound, truth, model, policy, geometry, process_actions,
                                          slice(n_lattice, len(points) - len(known)))
            if trajectory else {
                "steps": truth.residual_steps,
                "step_coverage": 1.0 - truth.exceeding_steps / max(1, truth.residual_steps),
                "episodes": int(len(points)),
                "episode_coverage": float(truth.episode_covered.mean()),
                "max_ratio": truth.max_ratio,
                "bound_kind": report.bound_kind,
                "data": "held-out: the ground-truth episodes of the verified policy in the real env",
            },
            seconds=truth.seconds,
        )
        if trajectory:  # a per-step box of zeros says nothing: the trajectory bound's own coverage does
            gt["bound_covers_residuals"] = bool(gt["coverage"]["covered"] == gt["coverage"]["episodes"])
        report.ground_truth = gt
        report.timings["ground_truth"] = truth.seconds
        # the i.i.d. starts (after the lattice, before the report's own known ones) speak for the real robot
        iid = slice(n_lattice, len(points) - len(known))
        parts = real_system.from_bound(getattr(report, "bound", None) or {})
        if iid.stop > iid.start:
            parts.append(real_system.part("ground truth, i.i.d. starts", iid.stop - iid.start,
                                          int(truth.unsafe[iid].sum())))
        report.real_system = real_system.statement(parts)
    return truth


def _trajectory_coverage(bound, truth: TrueRollouts, model: DynamicsModel, policy: StatePolicy,
                         geometry: NavGeometry, process_actions: ActionMap | None, iid: slice) -> dict:
    """The trajectory bound's coverage of the ground-truth episodes: each real episode's scores (the
    verdict's, clearance or path, and the others beside it) against the model's nominal path from the
    same start (``safe_nav_core.trajectory_scores``), over the
    i.i.d. starts ``iid`` (what the guarantee is about: a lattice puts many starts on S0's faces), with
    the coverage of every start beside it (``all_starts``)."""
    nominal = ts.nominal_paths(model, policy, geometry, truth.starts, int(bound.steps), process_actions)
    scores = ts.episode_scores(truth.paths, nominal, bound.dims, geometry.sdf_unsafe)
    quantiles, score = ts.quantiles(bound), str(getattr(bound, "score", "path"))
    every = ts.coverage(quantiles, scores, score)
    fresh = every if iid.stop <= iid.start else \
        ts.coverage(quantiles, {k: v[iid] for k, v in scores.items()}, score)
    return fresh | {"all_starts": every, "bound_kind": str(bound.kind),
                    "data": "held-out: the ground-truth episodes of the verified policy from i.i.d. starts "
                            "in S0, in the real env"}
