"""``VerifiedPolicy``: a Gymnasium wrapper whose ``reset()`` only starts episodes in S_safe.

S_safe (see ``verifier.verification``) is the part of S0 from which the verified closed loop stays out of the
unsafe set for the whole horizon, even under the worst model error within the bound. Deploying an unsafe
controller only from S_safe is the paper's practical answer to an "unsafe" verdict.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from safe_nav_core.interfaces import DynamicsModel, ErrorBound, StatePolicy
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.problem import bound_print_values, bound_values, env_parts, fingerprints_of, is_local
from verifier.report import SafetyReport
from verifier.safe_starts import REJECTION_TRIES, draw_start, first_mismatch, seed_env
from verifier.verification import verify

__all__ = ["EmptySafeSetError", "REJECTION_TRIES", "UnprovenReportError", "UnprovenReportWarning",
           "VerifiedPolicy"]


class EmptySafeSetError(RuntimeError):
    """Raised by ``VerifiedPolicy.reset`` when S_safe is empty: no start is verified safe."""


class UnprovenReportError(ValueError):
    """Raised by ``VerifiedPolicy`` for a report whose verdict is not "safe", unless ``allow_unproven``."""


class UnprovenReportWarning(UserWarning):
    """``VerifiedPolicy(..., allow_unproven=True)`` starts from the S_safe of an unproven report."""


class VerifiedPolicy(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Restrict an env's starts to the verified safe set S_safe of a controller.

    Args:
        env: a SafeNav env (its unwrapped env has ``geometry`` and honours ``options["initial_state"]``).
        policy: the controller that was (or is to be) verified, batched over states.
        report: an existing :class:`~verifier.report.SafetyReport` for this env and controller; None:
            verified here, from ``model`` and ``error_bound``.
        model: the learnt dynamics model; needed only when ``report`` is None. Given with a report, it
            must be the one the report verified (its recorded fingerprint), else ``ValueError``.
        error_bound: its per-step error bound; needed, and checked, as ``model`` is.
        grid: :func:`verifier.verification.verify`'s, when the report is computed here (as are the four
            below).
        horizon: the horizon of that verification.
        solver: its solver settings.
        with_true_dynamics: whether it also solves the FRT of the true dynamics.
        progress: whether it shows progress.
        allow_unproven: start from the S_safe of a report whose verdict is not "safe" ("unsafe" or
            "inconclusive"). Without it such a report is refused (``UnprovenReportError``): its S_safe is
            what the BRT leaves of S0, but the verification as a whole proved nothing. With it, a warning
            names the verdict and what S_safe still rests on.

    ``reset(seed=..., options=...)`` draws s0 from S_safe with the env's ``np_random``: rejection
    sampling from S0 against ``is_safe_start`` (at most ``REJECTION_TRIES`` samples), then a uniform pick
    among the grid nodes of S_safe; it hands s0 to the env as ``options["initial_state"]``. An explicit
    ``options["initial_state"]`` outside S_safe (or not finite) raises ``ValueError``; an empty S_safe
    raises :class:`EmptySafeSetError` (fail closed). Vector envs auto-reset without options, which works.

    The report must be the one made for this policy and this env: its fingerprints
    (``verifier.fingerprint``) are checked against ``policy`` and ``env`` and a mismatch raises
    ``ValueError``; so does a report whose BRT self-check failed (its S_safe cannot be trusted).
    """

    def __init__(
        self,
        env: gym.Env,
        policy: StatePolicy,
        report: SafetyReport | None = None,
        *,
        model: DynamicsModel | None = None,
        error_bound: ErrorBound | Sequence[float] | None = None,
        grid: Grid | int | Sequence[int] | str | None = None,
        horizon: float | None = None,
        solver: SolverSettings | None = None,
        with_true_dynamics: bool = True,
        progress: bool = False,
        allow_unproven: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, policy=policy, report=report, model=model, error_bound=error_bound, grid=grid,
            horizon=horizon, solver=solver, with_true_dynamics=with_true_dynamics, progress=progress,
            allow_unproven=allow_unproven,
        )
        gym.Wrapper.__init__(self, env)
        geometry = getattr(env.unwrapped, "geometry", None)
        if geometry is None:
            raise TypeError("VerifiedPolicy needs a SafeNav env: env.unwrapped has no .geometry")
        if policy is None or not callable(policy):
            raise TypeError("VerifiedPolicy needs the verified policy, a callable (M, n) -> (M, m); got "
                            f"{type(policy).__name__}")
        self.geometry = geometry
        if report is None:
            if model is None or error_bound is None:
                raise ValueError("VerifiedPolicy needs either a report or both a model and an error_bound")
            report = verify(env, model, policy, error_bound, grid=grid, horizon=horizon, solver=solver,
                            with_true_dynamics=with_true_dynamics, progress=progress)
        elif report.env_id != geometry.name:
            raise ValueError(f"the report is for {report.env_id}, the env is {geometry.name}")
        _check_report_matches(report, env, policy)
        _check_verdict(report, allow_unproven)
        _check_model_and_bound(report, env, model, error_bound)
        self.report = report
        self._policy = policy
        self._safe_nodes: np.ndarray | None = None

    # -- the controller and the safe set --------------------------------------------------------------
    def policy(self, obs: np.ndarray) -> np.ndarray:
        """The controller's action for one observation (or a batch of them)."""
        obs = np.asarray(obs, dtype=np.float64)
        actions = np.asarray(self._policy(np.atleast_2d(obs)))
        return actions[0] if obs.ndim == 1 else actions

    def is_safe_start(self, states: np.ndarray) -> np.ndarray | bool:
        """Whether states lie in S_safe (one state gives a bool, a batch an array)."""
        states = np.asarray(states, dtype=np.float64)
        safe = self.report.is_safe_start(np.atleast_2d(states), geometry=self.geometry)
        return bool(safe[0]) if states.ndim == 1 else safe

    def safe_nodes(self) -> np.ndarray:
        """The grid nodes of S_safe (``report.safe_mask()``), ``(K, n)``; may be empty."""
        if self._safe_nodes is None:
            grid = self.report.grid
            points = grid.points.reshape(-1, grid.ndim)
            self._safe_nodes = points[self.report.safe_mask().reshape(-1)]
        return self._safe_nodes

    # -- gymnasium ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        seed_env(self.env, seed)
        if options.get("initial_state") is not None:
            try:
                s0 = np.asarray(options["initial_state"], dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise ValueError(f"initial_state must be {self.geometry.dim} numbers: {err}") from err
            if s0.shape != (self.geometry.dim,) or not np.all(np.isfinite(s0)):
                raise ValueError(
                    f"initial_state must be {self.geometry.dim} finite numbers, got {s0.tolist()}")
            if not self.is_safe_start(s0):
                raise ValueError(f"initial_state {s0.tolist()} is not in the verified safe set S_safe")
        else:
            s0 = self._draw_safe_start(self.env.unwrapped.np_random)
        options["initial_state"] = s0
        return self.env.reset(options=options)

    def _draw_safe_start(self, rng: np.random.Generator) -> np.ndarray:
        nodes = self.safe_nodes()
        if len(nodes) == 0:
            raise EmptySafeSetError(
                f"S_safe is empty for this controller on {self.geometry.name}: every start in S0 can reach "
                "the unsafe set under the verified model error; refusing to start an episode"
            )
        return draw_start(rng, self.geometry, lambda s: self.report.is_safe_start(s, geometry=self.geometry),
                          lambda: nodes, lambda: EmptySafeSetError("S_safe is empty"))


def _check_report_matches(report: SafetyReport, env: gym.Env, policy: StatePolicy) -> None:
    """Refuse a report made for another policy or env, or one whose S_safe failed its self-check."""
    stored = report.fingerprints or {}
    if "policy" not in stored or "env" not in stored:
        raise ValueError("the report carries no policy/env fingerprints (made by an older SafeNav): "
                         "verify the policy again")
    mine = fingerprints_of(env, None, policy, None)
    key = first_mismatch(stored, mine, ("env", "env_config"), missing_differs=True)
    if key is not None:
        raise ValueError(f"the report was made for another env configuration ({key} fingerprint "
                         f"{stored[key]}, this env {mine.get(key)}): verify the policy on this env")
    if mine["policy"] != stored["policy"]:
        raise ValueError(f"the report verified another policy (fingerprint {stored['policy']}, this policy "
                         f"{mine['policy']}): verify this policy, or pass the report made for it")
    if not report.s_safe_trusted:
        raise ValueError("the report's BRT self-check failed (a colliding rollout starts inside S_safe): "
                         "S_safe cannot be trusted; verify again on a finer grid")


def _check_verdict(report: SafetyReport, allow_unproven: bool) -> None:
    """Refuse (or, with ``allow_unproven``, warn about) a report whose verdict is not "safe"."""
    if report.verdict == "safe":
        return
    what = (f"the report's verdict is {report.verdict!r} (S_safe {100 * report.safe_fraction:.1f} % of S0"
            + (f"; {report.reasons[0]}" if report.reasons else "") + ")")
    if not allow_unproven:
        raise UnprovenReportError(
            f"{what}: the verification proved nothing about this controller, so its S_safe is only the part "
            "of S0 the BRT leaves; pass allow_unproven=True to start episodes from that S_safe anyway")
    rests = (report.guarantee or {}).get("rests_on", "the per-step box")
    start = (report.guarantee or {}).get("s_safe")
    rests += " and the grid's band" + (" and the S0 lattice's check" if start else "")
    warnings.warn(f"{what}: episodes start from its S_safe, which rests on {rests} only"
                  + (f" ({start['text']})" if start else ""), UnprovenReportWarning, stacklevel=3)


def _check_model_and_bound(report: SafetyReport, env: gym.Env, model: DynamicsModel | None,
                           error_bound: ErrorBound | Sequence[float] | None) -> None:
    """Refuse a ``model`` or an ``error_bound`` given beside a report that verified another one (their
    fingerprints, ``verifier.fingerprint``, against those the report records)."""
    stored = report.fingerprints or {}
    given = {}
    if model is not None:
        given["model"] = fingerprints_of(env, model, None, None).get("model")
    if error_bound is not None:
        parts = env_parts(env)
        if getattr(error_bound, "is_trajectory", False):  # as verify fingerprints it: q, q_time
            values, kind = np.array([error_bound.q, error_bound.q_time]), str(error_bound.kind)
        else:
            d, kind = bound_values(error_bound, parts.geometry.dim)
            values = bound_print_values(error_bound, parts.geometry, parts, d, is_local(error_bound))
        given["bound"] = fingerprints_of(env, None, None, (values, kind))["bound"]
    for key, mine in given.items():
        if mine is None:
            continue
        if key not in stored:
            raise ValueError(f"the report records no {key} fingerprint, so the {key} passed cannot be shown "
                             f"to be the one it verified: verify again, or leave {key} out")
        if stored[key] != mine:
            raise ValueError(f"the report verified another {key} (fingerprint {stored[key]}, the {key} "
                             f"passed {mine}): pass the {key} the report was made with, or verify again")
