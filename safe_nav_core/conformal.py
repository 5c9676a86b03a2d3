"""The split-conformal rank, shared by the bounds (``training.error_bound``, ``training.trajectory_bound``)
and the checks of their files (``training.bound_checks``): n exchangeable scores and a fresh one, the
fresh one is at most the ``ceil((n + 1)(1 - alpha))``-th smallest with probability at least 1 - alpha.
"""

from __future__ import annotations

import math

__all__ = ["TooFewScores", "conformal_rank"]


class TooFewScores(ValueError):
    """Too few calibration scores for the conformal level: the rank ``ceil((n + 1)(1 - alpha))`` exceeds n."""


def conformal_rank(n: int, alpha: float) -> int:
    """``ceil((n + 1)(1 - alpha))`` (1-based rank), robust to float round-off; ``TooFewScores`` (a
    ValueError) if > n."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    k = math.ceil((n + 1) * (1.0 - alpha) - 1e-9)
    if k > n:
        need = math.ceil(1.0 / alpha - 1.0 - 1e-9)
        raise TooFewScores(
            f"split conformal at level alpha={alpha:g} needs at least {need} calibration residuals, got {n}"
        )
    return max(k, 1)
