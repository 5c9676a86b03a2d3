"""The scores of the trajectory bound: how far real closed-loop episodes stray from the model's own paths.

Pure numpy over arrays, shared by the calibration (``training.trajectory_bound``, which defines the bound,
its quantile and its guarantee) and the ground truth (``verifier.ground_truth``, which measures its coverage
on held-out episodes). The model's *nominal* closed loop runs from each real episode's start with the same
controller and no disturbance; each real episode gets two scores in the position coordinates ``P``:

- path: ``R_path = max_k dist(P x_k, P Γ̂(x_0))``, the distance of each real point (each step's segment
  sampled as the ground truth samples it for contact) to the polyline of the model's path;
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


def episode_scores(real: Sequence[np.ndarray], nominal: np.ndarray, dims: Sequence[int]
                   ) -> dict[str, np.ndarray]:
    """The path and time scores (module docstring) of each real episode ``real[e] (K_e + 1, n)`` against
    the nominal path ``nominal[e] (T + 1, n)`` of the same start, in the coordinates ``dims``."""
    if len(real) != len(nominal):
        raise ValueError(f"{len(real)} real episodes but {len(nominal)} nominal paths")
    keep = list(dims)
    path = np.empty(len(real))
    timed = np.empty(len(real))
    for e, (x, y) in enumerate(zip(real, nominal, strict=True)):
        px, py = np.asarray(x)[:, keep], np.asarray(y)[:, keep]
        if len(px) > len(py):
            raise ValueError(f"episode {e} has {len(px)} states, longer than its nominal path ({len(py)})")
        path[e] = segment_distances(_densified(px), py).max()
        timed[e] = np.linalg.norm(px - py[:len(px)], axis=-1).max()
    return {"path": path, "time": timed}


def _densified(points: np.ndarray) -> np.ndarray:
    """The states and ``SEGMENT_POINTS - 1`` points between each two: the real path as the ground truth
    checks it for contact (each step's straight segment)."""
    if len(points) < 2:
        return points
    t = np.arange(SEGMENT_POINTS)[None, :, None] / SEGMENT_POINTS
    inner = points[:-1, None] + t * (points[1:] - points[:-1])[:, None]
    return np.concatenate([inner.reshape(-1, points.shape[1]), points[-1:]], axis=0)


def coverage(q: float, q_time: float, scores: dict[str, np.ndarray]) -> dict[str, Any]:
    """How the quantiles ``q`` (path) and ``q_time`` cover held-out episodes' ``scores``: ``episodes``,
    ``covered`` (path score <= q) and ``episode_coverage`` (their share), the same for the time score,
    ``max_score_over_q`` and ``mean_path_score``."""
    path, timed = np.asarray(scores["path"], dtype=np.float64), np.asarray(scores["time"], dtype=np.float64)
    if path.size == 0:
        raise ValueError("coverage needs at least one held-out episode")
    covered = int(np.sum(path <= q))
    top = float(np.max(path))
    ratio = top / q if q > 0 else (0.0 if top == 0 else float("inf"))
    return {"episodes": int(path.size), "covered": covered, "episode_coverage": covered / path.size,
            "time_covered": int(np.sum(timed <= q_time)),
            "time_episode_coverage": float(np.mean(timed <= q_time)),
            "max_score_over_q": ratio, "mean_path_score": float(np.mean(path))}

