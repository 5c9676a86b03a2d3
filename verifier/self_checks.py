"""Self-checks of the numerical tubes against rollouts of the same augmented model (design.md, 7 and 8).

The level-set tubes are trusted only where they agree with what the closed loop actually does. Each check
compares a tube with finitely many rollouts (nominal, box corners, switching, the value-guided adversary):
it can show a tube wrong where a rollout goes, never prove it right where none goes.

- FRT containment: every state of a rollout from S0, up to the end of its episode (a collision, the goal,
  the arena left: what happens after it is no part of an episode), must lie in the FRT up to one grid
  cell: ``min over the 3^n nodes around it of W <= 0``, interpolated. A rollout that leaves the FRT
  shows the tube collapsed to thinner than the grid (or a defect); the FRT's "misses C" then proves
  nothing. It catches a collapse wherever a rollout passes; it cannot catch one along a path that no
  rollout takes, nor a tube that contains the rollouts but is too small between them.
- BRT completeness: every start from which some rollout reaches C must lie outside S_safe (the BRT
  eroded by one cell, the set that ``SafetyReport.is_safe_start`` and ``VerifiedPolicy`` use). It catches
  an unsafe start the BRT missed (a sliver thinner than a cell) when a rollout from it collides; it
  cannot catch slivers that no start of the search lies on.
- BRT value consistency: V(s0) is the closest approach to C that any disturbance can force from s0
  within the horizon, so every rollout's closest approach over the horizon (in the arena) must be at
  least ``V(s0) - band`` (``band`` the BRT's resolution band). Failing rollouts show V too optimistic
  there: the BRT under-resolved. With the value-guided adversary's rollouts from the S0 nodes nearest
  the BRT it checks the BRT where the BRT route's proof is tightest; it cannot see errors of V at starts
  no rollout leaves from, nor an optimism smaller than the band.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from verifier.levelset.grid import Grid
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


def brt_value_consistency(grid: Grid, v_union: np.ndarray, ro: Rollouts, kinds: list[str], band: float
                          ) -> CheckResult:
    """Every rollout from a start outside the BRT comes no closer to C, over the horizon, than
    ``V(start) - band`` (module docstring)."""
    v0 = grid.interpolate(v_union, ro.states[:, 0])
    checked = v0 > 0
    bad = np.flatnonzero(checked & (ro.horizon_distance < v0 - band))
    order = bad[np.argsort(ro.horizon_distance[bad] - v0[bad])]
    failures = [{"kind": kinds[j], "start": ro.states[j, 0].round(4).tolist(),
                 "value": round(float(v0[j]), 5),
                 "closest_approach": round(float(ro.horizon_distance[j]), 5)} for j in order[:MAX_LISTED]]
    return CheckResult("brt_value_consistent", not bad.size, int(checked.sum()), int(bad.size), failures)
