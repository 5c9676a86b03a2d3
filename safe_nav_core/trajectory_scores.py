"""The scores of the trajectory bound: how real closed-loop episodes differ from the model's own paths.

Pure numpy over arrays, shared by the calibration (``training.trajectory_bound``, which defines the bound,
its quantile and its guarantee) and the ground truth (``verifier.ground_truth``, which measures its coverage
on held-out episodes). The model's *nominal* closed loop runs from each real episode's start with the same
controller and no disturbance; each real episode gets up to three scores:

- clearance: ``R_clear = min_y l_C(y) - min_k l_C(x_k)``, how much closer to C the real path comes than
  the model's path (``l_C`` the signed distance to C, both paths sampled along each step's segment as the
  ground truth samples it for contact). Only the approach to C counts: how far the real path strays where
  C is far, or after it touched C, does not;
- path: ``R_path = max_k dist(P x_k, P Γ̂(x_0))``, the distance of each real point (each step's segment
  sampled the same way) to the polyline of the model's path, in the position coordinates ``P``;
- time: ``R_time = max_k |P (x_k - x̂_k)|``, the time-indexed deviation.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

NOMINAL_CHUNK = 4096  # starts per batched nominal rollout
SEGMENT_POINTS = 4  # points scored along each real step's segment (the ground truth checks as many)


def nominal_paths(
    model: Any,
    policy: Callable[[np.ndarray], np.ndarray],
    geometry: Any,
    starts: np.ndarray,
    steps: int,
    process_actions: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """The learnt model's nominal closed loop from every start, ``(K, steps + 1, n)``:
    ``x̂_{k+1} = settle(x̂_k + f̂(x̂_k, process(π(x̂_k))))``, ``settle`` the env's hard-bound clamp and
    heading wrap. It runs the whole horizon (no episode end): the path a start's real episode is
    compared with."""
    s = np.array(starts, dtype=np.float64, ndmin=2)
    if s.ndim != 2 or s.shape[1] != geometry.dim:
        raise ValueError(f"starts must have shape (K, {geometry.dim}), got {s.shape}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    hard = bool(np.isfinite(geometry.hard_lo).any() or np.isfinite(geometry.hard_hi).any())
    out = np.empty((len(s), steps + 1, geometry.dim))
    for lo in range(0, len(s), NOMINAL_CHUNK):
        x = s[lo:lo + NOMINAL_CHUNK]
        out[lo:lo + len(x), 0] = x
        for k in range(steps):
            a = np.asarray(policy(x), dtype=np.float64)
            if process_actions is not None:
                a = np.asarray(process_actions(a), dtype=np.float64)
            nxt = x + np.asarray(model.predict(x, a), dtype=np.float64)
            if not np.all(np.isfinite(nxt)):
                row = int(np.flatnonzero(~np.isfinite(nxt).all(axis=1))[0])
                raise ValueError(f"the model's nominal closed loop became non-finite at step {k + 1} from "
                                 f"start {np.round(s[lo + row], 6).tolist()}")
            if hard:
                nxt = geometry.clamp_states(nxt)
            if geometry.periodic_dims:
                nxt = geometry.wrap_states(nxt)
            out[lo:lo + len(x), k + 1] = x = nxt
    return out


def nominal_clearance(
    model: Any,
    policy: Callable[[np.ndarray], np.ndarray],
    geometry: Any,
    starts: np.ndarray,
    steps: int,
    process_actions: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """``min_y l_C(y)`` over the model's nominal path from each start (:func:`nominal_paths`, each step's
    segment sampled as the clearance score samples it), ``(K,)``: the quantity the clearance score
    compares with the real path's."""
    s = np.array(starts, dtype=np.float64, ndmin=2)
    out = np.empty(len(s))
    for lo in range(0, len(s), NOMINAL_CHUNK):
        paths = nominal_paths(model, policy, geometry, s[lo:lo + NOMINAL_CHUNK], steps, process_actions)
        out[lo:lo + len(paths)] = path_clearance(paths, geometry.sdf_unsafe)
    return out


def path_clearance(paths: np.ndarray, sdf: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """``min l_C`` along each path of ``paths (K, T + 1, n)``, each step's segment sampled as the ground
    truth samples it for contact (``sdf``: ``l_C`` of full states ``(M, n) -> (M,)``), ``(K,)``."""
    dense = _densified_batch(np.asarray(paths, dtype=np.float64))
    return np.asarray(sdf(dense.reshape(-1, dense.shape[-1]))).reshape(dense.shape[:2]).min(axis=1)


def segment_distances(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Per point of ``points (M, p)`` its distance to the polyline through ``path (T, p)`` (T >= 1):
    ``min_j |x - proj_[y_j, y_j+1](x)|``."""
    x = np.asarray(points, dtype=np.float64)[:, None, :]
    p = np.asarray(path, dtype=np.float64)
    if len(p) == 1:
        return np.linalg.norm(x[:, 0] - p[0], axis=-1)
    a, b = p[:-1][None], p[1:][None]
    ab = b - a
    length2 = np.sum(ab * ab, axis=-1)
    t = np.clip(np.sum((x - a) * ab, axis=-1) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)
    nearest = a + t[..., None] * ab
    return np.linalg.norm(x - nearest, axis=-1).min(axis=1)


def episode_scores(real: Sequence[np.ndarray], nominal: np.ndarray, dims: Sequence[int],
                   sdf: Callable[[np.ndarray], np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """The path and time scores (module docstring) of each real episode ``real[e] (K_e + 1, n)`` against
    the nominal path ``nominal[e] (T + 1, n)`` of the same start, in the coordinates ``dims``; with
    ``sdf`` (``l_C`` of full states ``(M, n) -> (M,)``), the clearance score too."""
    if len(real) != len(nominal):
        raise ValueError(f"{len(real)} real episodes but {len(nominal)} nominal paths")
    keep = list(dims)
    names = ("path", "time") + (("clearance",) if sdf is not None else ())
    out = {name: np.empty(len(real)) for name in names}
    for e, (x, y) in enumerate(zip(real, nominal, strict=True)):
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        px, py = x[:, keep], y[:, keep]
        if len(px) > len(py):
            raise ValueError(f"episode {e} has {len(px)} states, longer than its nominal path ({len(py)})")
        out["path"][e] = segment_distances(_densified(px), py).max()
        out["time"][e] = np.linalg.norm(px - py[:len(px)], axis=-1).max()
        if sdf is not None:
            # R_clear = min over the model's path of l_C - min over the real path of l_C
            out["clearance"][e] = float(path_clearance(y[None], sdf)[0] - path_clearance(x[None], sdf)[0])
    return out


def _densified(points: np.ndarray) -> np.ndarray:
    """The states and ``SEGMENT_POINTS - 1`` points between each two: the real path as the ground truth
    checks it for contact (each step's straight segment)."""
    return _densified_batch(np.asarray(points)[None])[0]


def _densified_batch(paths: np.ndarray) -> np.ndarray:
    """:func:`_densified` of each path of ``paths (K, T + 1, n)``: ``(K, SEGMENT_POINTS * T + 1, n)``."""
    if paths.shape[1] < 2:
        return paths
    t = np.arange(SEGMENT_POINTS)[None, None, :, None] / SEGMENT_POINTS
    inner = paths[:, :-1, None] + t * (paths[:, 1:] - paths[:, :-1])[:, :, None]
    k, steps, _, n = inner.shape
    return np.concatenate([inner.reshape(k, steps * SEGMENT_POINTS, n), paths[:, -1:]], axis=1)


def quantiles(bound: Any) -> dict[str, float]:
    """``{score name: quantile}`` of a trajectory bound: the verdict's score (``bound.score``, "path" for
    a bound that names none), the path and the time scores."""
    score = str(getattr(bound, "score", "path"))
    q_path = bound.q if score == "path" else getattr(bound, "q_path", None)
    return {score: float(bound.q), "time": float(bound.q_time)} | \
        ({} if q_path is None else {"path": float(q_path)})


def coverage(quantiles: dict[str, float], scores: dict[str, np.ndarray], score: str) -> dict[str, Any]:
    """How the quantiles (``{score name: q}``) cover held-out episodes' ``scores``: ``episodes``;
    for ``score`` (the one the verdict uses) ``covered`` (score <= its q), ``episode_coverage`` (their
    share) and ``max_score_over_q``; for every score ``<name>_covered`` and ``<name>_episode_coverage``;
    ``mean_path_score``."""
    if score not in quantiles or score not in scores:
        raise ValueError(f"coverage of the {score!r} score needs its quantile and its scores")
    main = np.asarray(scores[score], dtype=np.float64)
    if main.size == 0:
        raise ValueError("coverage needs at least one held-out episode")
    q = float(quantiles[score])
    covered = int(np.sum(main <= q))
    top = float(np.max(main))
    ratio = top / q if q > 0 else (0.0 if top <= 0 else float("inf"))
    out: dict[str, Any] = {"episodes": int(main.size), "score": score, "covered": covered,
                           "episode_coverage": covered / main.size, "max_score_over_q": ratio}
    for name, value in quantiles.items():
        if name in scores:
            hits = np.asarray(scores[name], dtype=np.float64) <= float(value)
            out[f"{name}_covered"] = int(hits.sum())
            out[f"{name}_episode_coverage"] = float(hits.mean())
    out["mean_path_score"] = float(np.mean(scores["path"]))
    return out

