"""The trajectory route: the model's nominal closed loop against C grown by the trajectory bound's q.

A trajectory bound (``training.trajectory_bound``) says how much closer to C a real closed-loop episode comes
than the learnt model's nominal closed loop (no disturbance) from the same start: with probability at
least ``1 - alpha`` over a fresh episode from S0, ``min_k l_C(x_k) >= min_y l_C(y) - q`` over the model's
path ``y`` (its clearance score; a bound of the path score, every real state within ``q`` of the model's
path, gives the same through the 1-Lipschitz ``l_C``). So the question becomes one about the nominal loop
and the grown set ``C_q = {x : l_C(x) <= q}``:

- the tubes are solved with no disturbance, against ``l_C - q`` (the obstacles inflated by the robot's
  radius plus ``q``: :func:`grown`), each route with its own band and self-checks as in
  ``verifier.verdict``; S_safe is the set of starts whose nominal path keeps ``q`` plus the band from C;
- "safe" by this route reads: for a fresh episode from S0, ``P(collision) <= alpha``, under the grid's band
  and the exchangeability of episodes (a probabilistic statement, not a robust one);
- a nominal rollout that enters ``C_q`` is evidence, not a counterexample: "unsafe" needs an episode that
  collides in the real env. :func:`real_replays` rolls the real closed loop out from the starts the search
  flagged and those nearest the BRT; a colliding one is the counterexample, its disturbance the real
  residuals ``e_k = x_{k+1} - (x_k + f(x_k, a_k))``, which replay the real path in the model exactly.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from safe_nav_envs.geometry import NavGeometry
from verifier.closed_loop import ClosedLoop, TrueStep
from verifier.counterexample import Counterexample
from verifier.ground_truth import true_rollouts

REAL_REPLAYS = 512  # at most this many flagged or near-BRT starts are replayed in the real env


def grown(geometry: NavGeometry, bound: Any) -> NavGeometry:
    """The geometry whose unsafe set is C grown by ``bound.q`` (the robot's radius plus q), after checking
    that the bound measures distance in this geometry's position coordinates."""
    dims = tuple(int(i) for i in bound.dims)
    if dims != tuple(geometry.position_dims) or int(bound.state_dim) != geometry.dim:
        raise ValueError(f"the trajectory bound measures distance in state dimensions {list(dims)} of "
                         f"{bound.state_dim}, but {geometry.name}'s positions are "
                         f"{list(geometry.position_dims)} "
                         f"of {geometry.dim}: calibrate it for this task")
    return replace(geometry, robot_radius=float(geometry.robot_radius) + float(bound.q))


SCORE_MEANING = {  # what a trajectory bound's q bounds, by its score
    "clearance": "how much closer to C a real episode comes than the model's path",
    "path": "how far a real episode strays from the model's path",
}


def statement(bound: Any, lattice: dict[str, Any] | None = None) -> dict[str, Any]:
    """What a verdict under ``bound`` rests on: the per-step box (robust) or the trajectory bound
    (probabilistic at level alpha); with the route's S0 lattice (``verifier.s0_lattice``), what a start
    in S_safe gets (``s_safe``)."""
    if getattr(bound, "is_trajectory", False):
        cov = bound.coverage or {}
        score = str(getattr(bound, "score", "path"))
        extra = {} if lattice is None else {"s_safe": s_safe_statement(float(bound.alpha), lattice)}
        return extra | {"rests_on": "trajectory bound", "kind": "probabilistic", "alpha": float(bound.alpha),
                "q": float(bound.q), "score": score,
                "text": f"for a fresh episode from S0, P(collision) <= {bound.alpha:g}, given the grid's "
                        f"band and exchangeable episodes: the model's nominal paths keep {bound.q:.4g} m "
                        f"(the trajectory bound's q: {SCORE_MEANING[score]}) plus the band from C"
                        + (f"; the bound covers {cov['episode_coverage']:.3f} of {cov['episodes']} held-out "
                           f"episodes, and at least {cov['pac_coverage_95']:.3f} of fresh ones with 95 % "
                           "confidence" if "pac_coverage_95" in cov else "")}
    return {"rests_on": "per-step box", "kind": "robust",
            "text": "for every disturbance sequence within the per-step bound, the augmented learnt model "
                    "does not enter C; it holds for the real robot as far as the bound covers its steps"}


def s_safe_statement(alpha: float, lattice: dict[str, Any]) -> dict[str, Any]:
    """What a start in S_safe gets when S_safe is not all of S0: a fresh episode from S0 collides AND
    starts in S_safe with probability at most ``alpha + epsilon`` (``epsilon`` the lattice check's
    bound, ``verifier.s0_lattice``); given that it starts in S_safe, at most that over S_safe's share of
    S0 (the bound is marginal over S0: a small S_safe gets a weak one)."""
    joint = min(1.0, alpha + float(lattice["epsilon_95"]))
    share = float(lattice["safe_fraction"])
    given = min(1.0, joint / share) if share > 0 else 1.0
    return {"joint": joint, "given_s_safe": given,
            "text": f"a fresh episode from S0 collides and starts in S_safe with probability at most "
                    f"{joint:.3g} (alpha {alpha:g} + {lattice['epsilon_95']:.3g}, the S0 lattice's check); "
                    f"from a start drawn in S_safe ({100 * share:.1f} % of S0), P(collision) <= {given:.3g}"}


def real_replays(loop: ClosedLoop, geometry: NavGeometry, true_step: TrueStep, starts: np.ndarray, steps: int
                 ) -> tuple[Counterexample | None, dict[str, Any]]:
    """Roll the real closed loop out from the first ``REAL_REPLAYS`` distinct ``starts`` (in the order
    given: the most suspect first); the earliest real collision becomes the counterexample (kind
    ``"real-env"``)."""
    starts = np.asarray(starts, dtype=np.float64).reshape(-1, geometry.dim)
    _, first = np.unique(starts, axis=0, return_index=True)
    starts = starts[np.sort(first)][:REAL_REPLAYS]
    stats: dict[str, Any] = {"real_replays": int(len(starts)), "real_colliding": 0}
    if not len(starts):
        return None, stats
    truth = true_rollouts(geometry, true_step, loop.policy, starts, steps=steps, process_actions=loop.process)
    stats["real_colliding"] = int(truth.unsafe.sum())
    if not truth.unsafe.any():
        return None, stats
    hits = np.flatnonzero(truth.unsafe)
    j = int(hits[np.argmin(truth.collision_step[hits])])
    return _real_counterexample(loop, geometry, true_step, starts[j], int(truth.collision_step[j])), stats


def _real_counterexample(loop: ClosedLoop, geometry: NavGeometry, true_step: TrueStep, start: np.ndarray,
                         collision_step: int) -> Counterexample:
    """The real episode from ``start`` up to its collision, as the residuals that replay it in the model."""
    s = np.asarray(start, dtype=np.float64)[None]
    residuals = []
    for _ in range(collision_step):
        a = loop.actions(s)
        nxt = np.asarray(true_step(s, a), dtype=np.float64)
        residuals.append((nxt - loop.nominal_next(s, a))[0])
        s = loop.settle(nxt)
    depth = float(geometry.sdf_unsafe(s)[0])
    obstacle = int(np.argmin([geometry.sdf_obstacle(s, i)[0] for i in range(len(geometry.obstacles))])) + 1
    return Counterexample(start=[float(x) for x in start], disturbance=[r.tolist() for r in residuals],
                          collision_step=int(collision_step), obstacle=obstacle, depth=min(0.0, depth),
                          kind="real-env", true_dynamics_collides=True)
