"""The ground truth's cost, estimated before anything runs (as ``verify`` estimates its solves).

``verifier.ground_truth.evaluate`` rolls the policy out in the real env from ``starts`` S0 samples and
drives the augmented learnt model from each claimed-safe start with ``k = max(2^n, sequences)``
disturbance sequences, keeping every state of those rollouts: ``(starts k, steps + 1, n)`` states, the
disturbances and the signed distances to every obstacle. Its memory therefore grows as
``starts x k x steps``; a large ``--gt-starts`` is refused up front, with the estimate, instead of after
the whole verification.
"""

from __future__ import annotations

from typing import Any

from safe_nav_core.system import format_bytes, memory_cap
from verifier.levelset.solver import GridTooLargeError

# seconds per rollout step of one start (true and adversarial rollouts, policy and model evaluated in
# batches), measured on the 2-core project machine: 3.4e-6 s for the land task
GT_STEP_COST = 4e-6


def estimate_ground_truth(geometry: Any, starts: int, steps: int, sequences: int = 12) -> tuple[int, float]:
    """``(bytes, seconds)`` of the ground truth from ``starts`` starts over ``steps`` steps (an upper
    estimate of the memory: every start taken as claimed safe; the time is indicative)."""
    n, obstacles = int(geometry.dim), len(geometry.obstacles)
    k = max(2**n, int(sequences))
    per_start = (steps + 1) * k * 8 * (4 * n + obstacles + 4)
    return int(starts) * per_start, float(starts) * steps * (k + 1) * GT_STEP_COST


def check_ground_truth_cost(geometry: Any, starts: Any, steps: int, sequences: int = 12,
                            max_seconds: float | None = 900.0, max_memory: float | None = None) -> None:
    """Refuse (``GridTooLargeError``, a ``ValueError``) a ground truth whose estimate exceeds the memory
    (default: 90 % of the available memory) or ``max_seconds``; a count that is not an integer >= 0 is a
    ``ValueError`` too. Both name ``gt_starts`` and the fix."""
    if isinstance(starts, bool) or not isinstance(starts, int) or starts < 0:
        raise ValueError(f"gt_starts must be an integer >= 0 (0: no ground truth), got {starts!r}")
    memory, seconds = estimate_ground_truth(geometry, starts, steps, sequences)
    cap = memory_cap(max_memory)
    if memory > cap:
        raise GridTooLargeError(f"the ground truth from gt_starts={starts} starts would need about "
                                f"{format_bytes(memory)} but {format_bytes(cap)} is allowed: lower "
                                "--gt-starts")
    if max_seconds is not None and seconds > max_seconds:
        raise GridTooLargeError(f"the ground truth from gt_starts={starts} starts would take about "
                                f"{seconds:.0f} s (> {max_seconds:.0f} s): lower --gt-starts")


__all__ = ["GT_STEP_COST", "check_ground_truth_cost", "estimate_ground_truth"]
