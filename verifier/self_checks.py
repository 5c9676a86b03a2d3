"""Self-checks of the numerical tubes against rollouts of the same augmented model (design.md sec. 7).

The level-set tubes are trusted only where they agree with what the closed loop actually does:

- FRT containment: every state of a nominal or corner-disturbed rollout from S0, up to the end of its
  episode (a collision, the goal, the arena left: what happens after it is no part of an episode),
  must lie in the FRT up to one grid cell: ``min over the 3^n nodes around it of W <= 0``,
  interpolated. A rollout that leaves the FRT shows the tube collapsed to thinner than the grid (or a
  defect); the FRT's "misses C" then proves nothing.
- BRT completeness: every start from which some rollout reaches C must lie outside S_safe (the BRT
  eroded by one cell, the set that ``SafetyReport.is_safe_start`` and ``VerifiedPolicy`` use).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from verifier.grid import Grid
from verifier.rollouts import Rollouts

MAX_LISTED = 5  # failures listed in the report per check


@dataclass
class CheckResult:
    """``passed``; ``checked`` items; ``failures`` (the first few, each with where and when)."""

    name: str
    passed: bool
    checked: int
    failed: int
    failures: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "passed": self.passed, "checked": self.checked, "failed": self.failed,
                "failures": self.failures}


def frt_containment(
    grid: Grid, frt_eroded: np.ndarray, ro: Rollouts, kinds: list[str], dt: float
) -> CheckResult:
    """FRT containment of the rollouts ``ro`` (``frt_eroded``: W lowered to its 1-cell minimum)."""
    b, k1, n = ro.states.shape
    in_episode = np.arange(k1)[None] <= ro.episode_end[:, None]
    in_episode &= np.arange(k1)[None] < ro.in_arena_until[:, None]
    w = grid.interpolate(frt_eroded, ro.states.reshape(-1, n)).reshape(b, k1)
    bad = (w > 0) & in_episode
    failed_rows = np.flatnonzero(bad.any(axis=1))
    first_step = bad.argmax(axis=1)
    order = failed_rows[np.argsort(first_step[failed_rows], kind="stable")]
    failures = [
        {"kind": kinds[j], "start": ro.states[j, 0].round(4).tolist(), "step": int(first_step[j]),
         "time": round(float(first_step[j] * dt), 4), "state": ro.states[j, first_step[j]].round(4).tolist(),
         "value": float(w[j, first_step[j]])}
        for j in order[:MAX_LISTED]
    ]
    return CheckResult("frt_contains_rollouts", not failed_rows.size, int(b), int(failed_rows.size), failures)


def brt_completeness(colliding_starts: np.ndarray, claimed_safe: np.ndarray) -> CheckResult:
    """Every colliding start must be claimed unsafe (``claimed_safe[j]`` False)."""
    bad = np.flatnonzero(claimed_safe)
    failures = [{"start": np.round(colliding_starts[j], 4).tolist()} for j in bad[:MAX_LISTED]]
    return CheckResult("brt_contains_colliding_starts", not bad.size, int(len(colliding_starts)),
                       int(bad.size), failures)
