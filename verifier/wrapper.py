"""``VerifiedPolicy``: a Gymnasium wrapper whose ``reset()`` only starts episodes in S_safe.

S_safe (see ``verifier.verify``) is the part of S0 from which the verified closed loop stays out of the
unsafe set for the whole horizon, even under the worst model error within the bound. Deploying an unsafe
controller only from S_safe is the paper's practical answer to an "unsafe" verdict.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from training.interfaces import DynamicsModel, StatePolicy
from verifier.verify import SafetyReport, verify

REJECTION_TRIES = 256  # S0 samples tried per reset before falling back to the safe grid nodes


class EmptySafeSetError(RuntimeError):
    """Raised by ``VerifiedPolicy.reset`` when S_safe is empty: no start is verified safe."""


class VerifiedPolicy(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Restrict an env's starts to the verified safe set S_safe of a controller.

    Args:
        env: a SafeNav env (its unwrapped env has ``geometry`` and honours ``options["initial_state"]``).
        policy: the controller that was (or is to be) verified, batched over states.
        model: the learnt dynamics model; needed only when ``report`` is not given.
        error_bound: the model's per-step error bound; needed only when ``report`` is not given.
        report: an existing :class:`~verifier.verify.SafetyReport` for this env and controller.
        **verify_kwargs: passed to :func:`verifier.verify.verify` when the report is computed here.

    ``reset(seed=..., options=...)`` draws s0 from S_safe with the env's ``np_random``: rejection
    sampling from S0 against ``is_safe_start`` (at most ``REJECTION_TRIES`` samples), then a uniform pick
    among the grid nodes of S_safe; it hands s0 to the env as ``options["initial_state"]``. An explicit
    ``options["initial_state"]`` outside S_safe raises ``ValueError``; an empty S_safe raises
    :class:`EmptySafeSetError` (fail closed). Vector envs auto-reset without options, which works.
    """

    def __init__(
        self,
        env: gym.Env,
        policy: StatePolicy,
        model: DynamicsModel | None = None,
        error_bound: Any = None,
        report: SafetyReport | None = None,
        **verify_kwargs: Any,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, policy=policy, model=model, error_bound=error_bound, report=report, **verify_kwargs
        )
        gym.Wrapper.__init__(self, env)
        geometry = getattr(env.unwrapped, "geometry", None)
        if geometry is None:
            raise TypeError("VerifiedPolicy needs a SafeNav env: env.unwrapped has no .geometry")
        self.geometry = geometry
        if report is None:
            if model is None or error_bound is None:
                raise ValueError("VerifiedPolicy needs either a report or both a model and an error_bound")
            report = verify(env, model, policy, error_bound, **verify_kwargs)
        elif report.env_id != geometry.name:
            raise ValueError(f"the report is for {report.env_id}, the env is {geometry.name}")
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
        """The grid nodes of S_safe (with the report's margin), ``(K, n)``; may be empty."""
        if self._safe_nodes is None:
            grid = self.report.grid
            points = grid.points.reshape(-1, grid.ndim)
            keep = (self.geometry.sdf_initial(points) <= 0) & (self.report.eroded_brt().reshape(-1) > 0)
            self._safe_nodes = points[keep]
        return self._safe_nodes

    # -- gymnasium ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        unwrapped = self.env.unwrapped
        if seed is not None:  # seed the env's generator the env's own way before drawing from it
            self.env.reset(seed=seed)
        if options.get("initial_state") is not None:
            s0 = np.asarray(options["initial_state"], dtype=np.float64)
            if s0.shape != (self.geometry.dim,) or not self.is_safe_start(s0):
                raise ValueError(f"initial_state {s0.tolist()} is not in the verified safe set S_safe")
        else:
            s0 = self._draw_safe_start(unwrapped.np_random)
        options["initial_state"] = s0
        return self.env.reset(options=options)

    def _draw_safe_start(self, rng: np.random.Generator) -> np.ndarray:
        nodes = self.safe_nodes()
        if len(nodes) == 0:
            raise EmptySafeSetError(
                f"S_safe is empty for this controller on {self.geometry.name}: every start in S0 can reach "
                "the unsafe set under the verified model error; refusing to start an episode"
            )
        candidates = self.geometry.initial_set.sample(rng, REJECTION_TRIES)
        ok = np.flatnonzero(self.report.is_safe_start(candidates, geometry=self.geometry))
        if ok.size:
            return candidates[ok[0]]
        return nodes[rng.integers(len(nodes))].copy()
