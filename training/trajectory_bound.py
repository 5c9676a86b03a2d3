"""The trajectory bound: how much closer to C the real closed loop comes than the learnt model's own one.

A per-step box lets an adversary pick its worst corner at every step and keep it; the model's real errors
are small, change sign, and are corrected by the controller. This bound scores whole episodes instead
(conformal prediction over trajectories: Cleaveland et al. 2023, Hashemi et al., CDC 2023).

For each calibration episode, a real-env episode ``x_0 .. x_K`` from a start ``x_0`` in S0, the learnt
model's *nominal* closed loop runs from the same start with the same controller, no disturbance, over the
whole horizon: ``x̂_{k+1} = settle(x̂_k + f̂(x̂_k, process(π(x̂_k))))`` (``settle``: the env's state clamp
and heading wrap), giving the model's path ``Γ̂(x_0)``, the polyline through ``x̂_0 .. x̂_T``. Three
scores (``safe_nav_core.trajectory_scores``), each path sampled along every step's segment as the ground
truth samples it for contact:

- **clearance** (the one the verdict uses): ``R_clear = min_{y in Γ̂(x_0)} l_C(y) - min_k l_C(x_k)``, how
  much closer to the unsafe set C the real path comes than the model's path (``l_C`` the signed distance
  to C). A collision with a set that does not move is a property of the path's closest approach to it:
  neither the path's timing nor how far it strays where C is far matters, nor what the robot does after
  it touched C (it slides along an obstacle the model drives through: a large path score that says
  nothing about the collision, which the clearance score already counts). Avoid and stay-in specs use it.
- **path**: ``R_path = max_k dist(P x_k, P Γ̂(x_0))``, each real state's distance to the nearest point of
  the model's path in the position coordinates ``P`` (the non-periodic state dimensions, in which ``l_C``
  is 1-Lipschitz). Since ``l_C`` is 1-Lipschitz, ``R_clear <= R_path`` for every episode: the path score
  is the spec-free form (any set that does not move), reported beside the clearance score (``q_path``).
- **time**: ``R_time = max_k |P (x_k - x̂_k)|``, the time-indexed deviation. Timed specs (a window, a goal
  at T) need it: a robot that crosses a low-grip patch slower than the model says falls out of step with
  it along the same path. It is measured and reported beside the others (``q_time``).

Each quantile is the split-conformal quantile of the calibration episodes' scores: the ``ceil((n + 1)(1 -
alpha))``-th smallest of ``n``. If the episodes are exchangeable (i.i.d. starts from S0, the controller and
the env fixed), a fresh episode scores at most it with probability at least ``1 - alpha``. Given the
calibration set, that coverage is itself random: it is distributed as ``Beta(k, n + 1 - k)`` with
``k = ceil((n + 1)(1 - alpha))`` (Vovk 2012; Angelopoulos and Bates 2021), whose 5 % quantile is the
coverage held with 95 % confidence (``coverage["pac_coverage_95"]``).

What it gives an avoid spec, with ``q`` the clearance quantile (floored at 0): if the model's path keeps
``min_y l_C(y) > q`` and the episode scores at most ``q``, then ``min_k l_C(x_k) >= min_y l_C(y) - q > 0``:
the real episode does not touch C. So the verifier checks the nominal loop (no disturbance) against C
grown by ``q`` (``verifier.trajectory_route``), and a "safe" verdict reads: for a fresh episode from S0,
``P(collision) <= alpha``. (With the path score the same holds through the Lipschitz bound: files of
before the clearance score carry ``score = "path"`` and stay sound.)

Everything is a function of arrays; nothing global.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav_core import trajectory_scores as ts
from training import error_bound as eb

KIND = eb.TRAJECTORY_KIND
SCORES = ("clearance", "path")  # what q may be the quantile of (the verdict's score)
nominal_paths = ts.nominal_paths  # the model's nominal closed loop, shared with the verifier's ground truth
episode_scores = ts.episode_scores


@dataclass(frozen=True)
class TrajectoryBound:
    """A conformal bound on how much closer to C a real closed-loop episode comes than the model's
    nominal one (its ``score``), with the path and time deviations beside it.

    Attributes:
        q: the quantile of ``score`` (metres), floored at 0: the verifier grows C by it.
        q_time: the time-indexed score's quantile (metres), for timed specs.
        alpha: the level: ``P(score of a fresh episode <= q) >= 1 - alpha``.
        n_episodes: calibration episodes (scores) the quantiles come from.
        dims: the state dimensions the distance is measured in (the positions).
        state_dim: the state's dimension.
        steps: the nominal rollouts' horizon in steps.
        source: always "closed-loop" (real-env episodes of the controller).
        model_hash: ``weights_hash()`` of the model whose nominal loop was scored.
        coverage: measured on held-out episodes (:func:`coverage`; its ``holdout`` entry: their count,
            collisions and where their starts came from), None when not measured.
        score: the score ``q`` is the quantile of: "clearance" (module docstring) or "path" (files of
            before the clearance score).
        q_path: the path score's quantile (metres in the position coordinates ``dims``), reported; None
            when not measured.
    """

    q: float
    q_time: float
    alpha: float
    n_episodes: int
    dims: tuple[int, ...]
    state_dim: int
    steps: int
    kind: str = KIND
    source: str = "closed-loop"
    model_hash: str | None = None
    coverage: dict[str, Any] | None = None
    score: str = "clearance"
    q_path: float | None = None

    def __post_init__(self) -> None:
        if self.kind != KIND:
            raise ValueError(f"a TrajectoryBound has kind {KIND!r}, got {self.kind!r}")
        if self.score not in SCORES:
            raise ValueError(f"trajectory bound: score must be one of {', '.join(SCORES)}, "
                             f"got {self.score!r}")
        if self.q_path is None and self.score == "path":
            object.__setattr__(self, "q_path", self.q)
        for name in ("q", "q_time") + (("q_path",) if self.q_path is not None else ()):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"trajectory bound: {name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(self.alpha, (int, float)) and 0.0 < self.alpha < 1.0):
            raise ValueError(f"trajectory bound: alpha must be in (0, 1), got {self.alpha!r}")
        if not (isinstance(self.n_episodes, int) and self.n_episodes >= 1):
            raise ValueError(f"trajectory bound: n_episodes must be an integer >= 1, got {self.n_episodes!r}")
        eb.conformal_rank(self.n_episodes, self.alpha)  # ValueError: too few episodes for alpha
        if not (isinstance(self.state_dim, int) and self.state_dim >= 1):
            raise ValueError(f"trajectory bound: state_dim must be an integer >= 1, got {self.state_dim!r}")
        if not self.dims or any(not isinstance(i, int) or not 0 <= i < self.state_dim for i in self.dims):
            raise ValueError(f"trajectory bound: dims {self.dims!r} must index the {self.state_dim} state "
                             "dimensions")
        if not (isinstance(self.steps, int) and self.steps >= 1):
            raise ValueError(f"trajectory bound: steps must be an integer >= 1, got {self.steps!r}")

    # what the verifier's per-step machinery reads: no per-step disturbance at all
    @property
    def is_local(self) -> bool:
        return False

    @property
    def is_trajectory(self) -> bool:
        return True

    @property
    def d(self) -> tuple[float, ...]:
        """No per-step box: the nominal loop is verified against C grown by ``q``."""
        return (0.0,) * self.state_dim

    @property
    def dim(self) -> int:
        return self.state_dim

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["dims"] = list(self.dims)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrajectoryBound:
        """The bound from its JSON entry; ``ValueError`` naming the field on anything malformed."""
        if not isinstance(data, dict):
            raise ValueError(f"a trajectory bound is a JSON object, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"trajectory bound: unknown field(s) {unknown}")
        for name in ("q", "q_time", "alpha", "n_episodes", "dims", "state_dim", "steps"):
            if name not in data:
                raise ValueError(f"trajectory bound: field {name!r} is missing")
        dims = data["dims"]
        if not isinstance(dims, list) or not all(type(i) is int for i in dims):
            raise ValueError(f"trajectory bound: dims must be a list of integers, got {dims!r}")
        for name in ("n_episodes", "state_dim", "steps"):
            if not isinstance(data[name], int) or isinstance(data[name], bool):
                raise ValueError(f"trajectory bound: {name} must be an integer, got {data[name]!r}")
        data = {"score": "path", **data}  # a file of before the clearance score: q is the path quantile
        for name in ("q", "q_time", "alpha") + (("q_path",) if data.get("q_path") is not None else ()):
            if not isinstance(data[name], (int, float)) or isinstance(data[name], bool):
                raise ValueError(f"trajectory bound: {name} must be a number, got {data[name]!r}")
        if data.get("coverage") is not None and not isinstance(data["coverage"], dict):
            raise ValueError(f"trajectory bound: coverage must be an object, got {data['coverage']!r}")
        floats = {k: float(data[k]) for k in ("q", "q_time", "alpha", "q_path") if data.get(k) is not None}
        bound = cls(**{**data, "dims": tuple(dims), **floats})
        bound.check_coverage()
        return bound

    def check_coverage(self) -> None:
        """The recorded coverage must be consistent with the quantile's own statistics (a hand-edited file
        is refused): shares in [0, 1], counts that add up, and the PAC numbers those counts give."""
        cov = self.coverage
        if cov is None:
            return
        n, k = cov.get("episodes"), cov.get("covered")
        if not (isinstance(n, int) and isinstance(k, int) and 0 <= k <= n and n >= 1):
            raise ValueError(f"trajectory bound: coverage episodes/covered {n!r}/{k!r} are inconsistent")
        share = cov.get("episode_coverage")
        if not isinstance(share, (int, float)) or abs(share - k / n) > 1e-9:
            raise ValueError(f"trajectory bound: episode_coverage {share!r} is not covered/episodes "
                             f"= {k}/{n}")
        expected = pac_coverage(self.n_episodes, self.alpha)
        if abs(float(cov.get("pac_coverage_95", -1.0)) - expected["pac_coverage_95"]) > 1e-9:
            raise ValueError("trajectory bound: pac_coverage_95 does not follow from n_episodes and alpha")
        hold = cov.get("holdout")
        if hold is not None and not (isinstance(hold, dict) and hold.get("episodes") == n
                                     and isinstance(hold.get("collisions"), int)
                                     and 0 <= hold["collisions"] <= n):
            raise ValueError(f"trajectory bound: coverage holdout {hold!r} is inconsistent with its {n} "
                             "episodes")


def pac_coverage(n: int, alpha: float, confidence: float = 0.95) -> dict[str, Any]:
    """The conformal quantile's coverage given the calibration set: ``Beta(k, n + 1 - k)`` with
    ``k = ceil((n + 1)(1 - alpha))``; its mean and its ``1 - confidence`` quantile (the coverage held with
    probability ``confidence`` over calibration sets)."""
    from scipy.stats import beta

    k = eb.conformal_rank(n, alpha)
    return {"beta_a": int(k), "beta_b": int(n + 1 - k), "expected_coverage": k / (n + 1),
            "pac_coverage_95": float(beta.ppf(1.0 - confidence, k, n + 1 - k))}


def coverage(bound: TrajectoryBound, scores: dict[str, np.ndarray]) -> dict[str, Any]:
    """How ``bound`` covers held-out episodes' ``scores`` (``safe_nav_core.trajectory_scores.coverage``:
    episodes, covered and their share for the verdict's score, the same per score, the largest score over
    q) and the PAC form of the quantile's coverage (:func:`pac_coverage`)."""
    return ts.coverage(ts.quantiles(bound), scores, bound.score) | pac_coverage(bound.n_episodes, bound.alpha)


def calibrate(
    cal_scores: dict[str, np.ndarray],
    hold_scores: dict[str, np.ndarray],
    alpha: float,
    dims: Sequence[int],
    state_dim: int,
    steps: int,
    model_hash: str | None = None,
    holdout: dict[str, Any] | None = None,
) -> TrajectoryBound:
    """The bound from the calibration episodes' scores; its coverage from the held-out ones' (``holdout``:
    their collisions, stored with it). ``q`` is the clearance score's quantile when the scores have it,
    else the path score's."""
    n = len(cal_scores["path"])
    score = "clearance" if "clearance" in cal_scores else "path"
    try:
        q_path = eb.conformal_quantile(cal_scores["path"], alpha)
        q_time = eb.conformal_quantile(cal_scores["time"], alpha)
        # floored at 0: a model path that enters C is never accepted, whatever the scores
        q = max(0.0, eb.conformal_quantile(cal_scores[score], alpha))
    except ValueError as err:
        raise ValueError(f"{err} (episodes); collect more calibration episodes or raise alpha") from err
    bound = TrajectoryBound(q=q, q_time=q_time, alpha=float(alpha), n_episodes=int(n),
                            dims=tuple(int(i) for i in dims), state_dim=int(state_dim), steps=int(steps),
                            model_hash=model_hash, score=score, q_path=q_path)
    cov = coverage(bound, hold_scores) | ({} if holdout is None else {"holdout": dict(holdout)})
    return replace(bound, coverage=cov)


def load(path: str | os.PathLike[str], env_id: str | None = None, model: Any = None, env_config: Any = None,
         policy_file: str | os.PathLike[str] | None = None, policy_fingerprint: str | None = None
         ) -> TrajectoryBound:
    """The trajectory bound of a closed-loop bound file (``training.error_bound.read_file``'s checks of
    format, digest, env and configuration), checked against ``model`` (its weights' hash) when given, and
    against the policy it is for (``policy_file``'s SHA-256 or a code controller's ``policy_fingerprint``:
    ``training.bound_checks.check_policy``); every error names the file."""
    from training import bound_checks

    payload = eb.read_file(path, env_id, env_config)
    if policy_file is not None or policy_fingerprint is not None:
        bound_checks.check_policy(payload, Path(path), policy_file, policy_fingerprint)
    bounds = payload.get("bounds")
    if not isinstance(bounds, dict) or KIND not in bounds:
        has = sorted(bounds) if isinstance(bounds, dict) else []
        raise ValueError(f"{path}: no {KIND!r} bound in the file (has {has}): it is calibrated on "
                         f"the policy's "
                         "closed-loop episodes (safe-nav calibrate, or verify --bound trajectory)")
    try:
        bound = TrajectoryBound.from_dict(bounds[KIND])
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: corrupt {KIND!r} bound ({err})") from err
    if model is not None:
        eb.check_model(bound.model_hash or payload.get("model_hash"), model, what=f"{KIND!r} bound in {path}")
    return bound
