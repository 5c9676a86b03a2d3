"""``SafetyShield``: the least-restrictive safety filter of HJ reachability, as a Gymnasium wrapper.

With V* the value of the maximal safe set (``verifier.maximal_safe_set``, S* = {V* > 0}) and the learnt model
``f_theta``, at the state s the policy's action a (processed as the env processes it) is checked by the
predicted next state:

    s' = clamp(s + f_theta(s, a)),     V_(s') = interp(min over the 3^n nodes around, of V*)(s'),

    a passes unchanged             if V_(s') > threshold,
    a <- argmax_k V_(s'_k)         otherwise, s'_k = clamp(s + f_theta(s, a_k)) over the lattice a_1..a_K
                                   (``fallback="nearest"``: the passing a_k closest to a, if any).

V_ is V* eroded by one cell (``scipy.ndimage.minimum_filter``), so that interpolating it never
overestimates V* between nodes. V* is distance-like (it starts as the signed distance l_C and only
decreases), so the threshold is a length. The default,

    threshold = |h|_2 + |d|_2,

is one cell diagonal (the grid's resolution) plus the per-step model error bound d (the true next state
lies within the box of half-widths d around s', and V* changes by at most about |d|_2 over it).
Measured (``benchmarks/shield.py``, land, 201^2, d = 0.035 m: threshold 0.112 m; 200 starts): no
collision with it nor with 0, for a go-to-goal and a straight-into-the-obstacle controller; the default
costs goal rate with the "max" fallback (75.5 % against 95 % at 0), none with "nearest" (100 % both).

Fail closed: a reset at an explicit ``options["initial_state"]`` outside S* (V_ <= 0 there) raises
``ValueError``; a reset without one draws the start from ``S0 n S*`` (rejection sampling with the env's
``np_random``, then a uniform pick among the grid nodes), so vector envs, which reset without options,
only start where the shield can keep the robot safe. ``fail_closed=False`` resets as the env does and
only reports ``info["shield"]["in_safe_set"]``.

``info["shield"] = {"active", "value", "intervention"}`` on every step (``intervention`` = |a_filtered -
a_policy|_2 with angle differences wrapped into [-pi, pi]); at an episode's end
``info["shield_episode"] = {"steps", "interventions", "intervention_total", "cost"}``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from safe_nav_core.interfaces import DynamicsModel, ErrorBound, StatePolicy
from safe_nav_envs.base import check_initial_state
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.maximal_safe_set import SafeSetReport
from verifier.maximal_safe_set import safe_set as compute_safe_set
from verifier.problem import fingerprints_of
from verifier.safe_starts import REJECTION_TRIES, draw_start, first_mismatch, seed_env

__all__ = ["EROSION_CELLS", "FALLBACKS", "REJECTION_TRIES", "SafetyShield", "default_threshold",
           "state_from_observation"]

EROSION_CELLS = 1
FALLBACKS = ("max", "nearest")


def default_threshold(report: SafeSetReport) -> float:
    """``|h|_2 + |d|_2``: one grid cell diagonal plus the per-step error bound (module docstring)."""
    h = np.asarray(report.grid.spacing, dtype=np.float64)
    return float(np.linalg.norm(h) + np.linalg.norm(np.asarray(report.error_bound, dtype=np.float64)))


def state_from_observation(geometry: Any, obs: np.ndarray) -> np.ndarray:
    """Invert ``observation_from_state``: the positions, then ``atan2(sin, cos)`` for each periodic
    dimension; ``(..., n_obs) -> (..., n)`` float64."""
    obs = np.asarray(obs, dtype=np.float64)
    if not geometry.periodic_dims:
        return obs.copy()
    out = np.empty((*obs.shape[:-1], geometry.dim), dtype=np.float64)
    pos = list(geometry.position_dims)
    out[..., pos] = obs[..., : len(pos)]
    for j, i in enumerate(geometry.periodic_dims):
        c, s = obs[..., len(pos) + 2 * j], obs[..., len(pos) + 2 * j + 1]
        out[..., i] = np.arctan2(s, c)
    return out


class SafetyShield(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Filter a controller's actions through the maximal safe set of the learnt model.

    Args:
        env: a SafeNav env (``env.unwrapped`` has ``geometry``, ``process_actions``, ``action_space``).
        policy: the controller, batched over states (``(M, n) -> (M, m)``); ``act(obs)`` filters its
            action. ``step(action)`` filters whatever action it is given (an agent's).
        safe_set: a :class:`~verifier.maximal_safe_set.SafeSetReport` of this env and model; computed
            here from ``model`` and ``error_bound`` when None.
        model: the learnt model (``predict``, ``dt``) that predicts the next states (required).
        threshold: the least V_ at the predicted next state that lets an action pass; default
            :func:`default_threshold`.
        fail_closed: refuse (``ValueError``) starts outside S*; draw starts from ``S0 n S*``.
        error_bound: only to compute the safe set here (:func:`verifier.maximal_safe_set.safe_set`'s,
            as are the five below).
        actions: the candidate action lattice.
        grid: the grid of the safe set.
        horizon: its horizon.
        solver: its solver settings.
        progress: whether its solve shows progress.
        fallback: the replacement of a blocked action: ``"max"`` (default, design.md sec. 7) the lattice
            action of largest V_ at its predicted next state; ``"nearest"`` the lattice action closest to
            the proposed one (``intervention``) among those whose V_ exceeds the threshold, else ``"max"``'s
            (less restrictive: the robot slides along the boundary of S* instead of backing off).

    The report's fingerprints must match the env and the model (``ValueError`` otherwise).
    """

    def __init__(
        self,
        env: gym.Env,
        policy: StatePolicy | None,
        safe_set: SafeSetReport | None = None,
        *,
        model: DynamicsModel,
        threshold: float | None = None,
        fail_closed: bool = True,
        fallback: str = "max",
        error_bound: ErrorBound | Sequence[float] | None = None,
        actions: np.ndarray | None = None,
        grid: Grid | int | Sequence[int] | None = None,
        horizon: float | None = None,
        solver: SolverSettings | None = None,
        progress: bool = False,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, policy=policy, safe_set=safe_set, model=model, threshold=threshold, fail_closed=fail_closed,
            fallback=fallback, error_bound=error_bound, actions=actions, grid=grid, horizon=horizon,
            solver=solver, progress=progress,
        )
        gym.Wrapper.__init__(self, env)
        unwrapped = env.unwrapped
        geometry = getattr(unwrapped, "geometry", None)
        if geometry is None:
            raise TypeError("SafetyShield needs a SafeNav env: env.unwrapped has no .geometry")
        if model is None or not hasattr(model, "predict"):
            raise ValueError("SafetyShield needs the learnt model (predict(states, actions), dt)")
        if policy is not None and not callable(policy):
            raise TypeError(f"policy must be a callable (M, n) -> (M, m), got {type(policy).__name__}")
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {FALLBACKS}, got {fallback!r}")
        if safe_set is None:
            if error_bound is None:
                raise ValueError("SafetyShield needs a safe_set report or an error_bound to compute it")
            safe_set = compute_safe_set(env, model, error_bound, actions=actions, grid=grid, horizon=horizon,
                                        solver=solver, progress=progress)
        _check_report(safe_set, env, model)
        self.geometry = geometry
        self.model = model
        self.report = safe_set
        self.fail_closed = bool(fail_closed)
        self.fallback = fallback
        self.threshold = default_threshold(safe_set) if threshold is None else float(threshold)
        if not np.isfinite(self.threshold):
            raise ValueError(f"threshold must be finite, got {threshold}")
        self._policy = policy
        self._grid = safe_set.grid
        self._values = safe_set.eroded_values(EROSION_CELLS)
        self._lattice = safe_set.action_array
        self._process = getattr(unwrapped, "process_actions", None)
        self._angle_dims = [int(i) for i in getattr(unwrapped, "angle_action_dims", ())]
        self._start_nodes: np.ndarray | None = None
        self._episode = {"steps": 0, "interventions": 0, "intervention_total": 0.0, "cost": 0.0}

    # -- the filter -----------------------------------------------------------------------------------
    def value(self, states: np.ndarray) -> np.ndarray:
        """V_ (V* eroded by one cell) interpolated at ``(M, n)`` states, ``(M,)``."""
        return self._grid.interpolate(self._values, np.atleast_2d(np.asarray(states, dtype=np.float64)))

    def in_safe_set(self, states: np.ndarray) -> np.ndarray | bool:
        """Whether states lie in S* (V_ > 0); one state gives a bool, a batch an array."""
        states = np.asarray(states, dtype=np.float64)
        inside = self.value(states) > 0
        return bool(inside[0]) if states.ndim == 1 else inside

    def _next_states(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        delta = np.asarray(self.model.predict(states, actions), dtype=np.float64)
        return self.geometry.clamp_states(states + delta)

    def filter(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The filtered actions for ``(M, n)`` states and ``(M, m)`` proposed actions: ``(filtered, active,
        value)``, ``value`` being V_ at the predicted next state of the executed action."""
        s = np.atleast_2d(np.asarray(states, dtype=np.float64))
        a = np.atleast_2d(np.asarray(actions, dtype=np.float64))
        if self._process is not None:
            a = np.asarray(self._process(a), dtype=np.float64)
        value = self.value(self._next_states(s, a))
        active = ~(value > self.threshold)
        out = a.copy()
        if active.any():
            rows = np.flatnonzero(active)
            k = len(self._lattice)
            s_rep = np.repeat(s[rows], k, axis=0)
            a_rep = np.tile(self._lattice, (len(rows), 1))
            v_k = self.value(self._next_states(s_rep, a_rep)).reshape(len(rows), k)
            best = np.argmax(v_k, axis=1)
            if self.fallback == "nearest":  # the passing lattice action closest to the proposed one
                dist = self.intervention(a_rep, np.repeat(a[rows], k, axis=0)).reshape(len(rows), k)
                dist = np.where(v_k > self.threshold, dist, np.inf)
                passing = np.isfinite(dist).any(axis=1)
                best = np.where(passing, np.argmin(dist, axis=1), best)
            out[rows] = self._lattice[best]
            value[rows] = v_k[np.arange(len(rows)), best]
        return out, active, value

    def intervention(self, filtered: np.ndarray, proposed: np.ndarray) -> np.ndarray:
        """|a_filtered - a_policy|_2 per row, angle differences wrapped into [-pi, pi]."""
        diff = np.atleast_2d(filtered) - np.atleast_2d(proposed)
        for i in self._angle_dims:
            diff[:, i] = (diff[:, i] + np.pi) % (2 * np.pi) - np.pi
        return np.linalg.norm(diff, axis=1)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The policy's action for one observation (or a batch), filtered by the shield."""
        if self._policy is None:
            raise ValueError("act() needs the policy: pass policy= to SafetyShield")
        obs = np.asarray(obs, dtype=np.float64)
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"act(): the observation must be finite (no NaN or inf), got {obs.tolist()}")
        states = state_from_observation(self.geometry, np.atleast_2d(obs))
        proposed = np.asarray(self._policy(states), dtype=np.float64)
        filtered = self.filter(states, proposed)[0]
        return filtered[0] if obs.ndim == 1 else filtered

    # -- gymnasium ------------------------------------------------------------------------------------
    def _state(self) -> np.ndarray:
        state = getattr(self.env.unwrapped, "state", None)
        if state is None:
            raise RuntimeError("call reset() before step()")
        return np.asarray(state, dtype=np.float64)

    def step(self, action: Any):
        state = self._state()
        proposed = np.asarray(action, dtype=np.float64).reshape(1, -1)
        if not np.all(np.isfinite(proposed)):
            raise ValueError(f"action must be finite (no NaN or inf), got {proposed.tolist()}")
        filtered, active, value = self.filter(state[None], proposed)
        executed = self._process(proposed) if self._process is not None else proposed
        dist = float(self.intervention(filtered, executed)[0])
        obs, reward, terminated, truncated, info = self.env.step(filtered[0].astype(self.action_space.dtype))
        ep = self._episode
        ep["steps"] += 1
        ep["interventions"] += int(active[0])
        ep["intervention_total"] += dist
        ep["cost"] += float(info.get("cost", 0.0))
        info = dict(info)
        info["shield"] = {"active": bool(active[0]), "value": float(value[0]), "intervention": dist}
        if terminated or truncated:
            info["shield_episode"] = dict(ep)
        return obs, reward, terminated, truncated, info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        self._episode = {"steps": 0, "interventions": 0, "intervention_total": 0.0, "cost": 0.0}
        if not self.fail_closed:
            obs, info = self.env.reset(seed=seed, options=options)
            return obs, {**info, "shield": self._start_info(self._state())}
        seed_env(self.env, seed)
        if options.get("initial_state") is not None:
            s0 = check_initial_state(self.geometry, options["initial_state"])
            if not self.in_safe_set(s0):
                raise ValueError(f"initial_state {s0.tolist()} is outside the maximal safe set S* (V* = "
                                 f"{float(self.value(s0)[0]):.4g} <= 0): no controller can be kept safe from "
                                 "there; pass fail_closed=False to start anyway")
        else:
            s0 = self._draw_start(self.env.unwrapped.np_random)
        options["initial_state"] = s0
        obs, info = self.env.reset(options=options)
        return obs, {**info, "shield": self._start_info(s0)}

    def _start_info(self, s0: np.ndarray) -> dict[str, Any]:
        v = float(self.value(s0)[0])
        return {"value": v, "in_safe_set": v > 0}

    def start_nodes(self) -> np.ndarray:
        """The grid nodes of S0 n S* (V_ > 0 there), ``(N, n)``; may be empty."""
        if self._start_nodes is None:
            points = self._grid.points.reshape(-1, self._grid.ndim)
            mask = (self.report.s0_mask() & (self._values > 0)).reshape(-1)
            self._start_nodes = points[mask]
        return self._start_nodes

    def _draw_start(self, rng: np.random.Generator) -> np.ndarray:
        def empty() -> ValueError:
            return ValueError(f"S0 n S* is empty on {self.geometry.name}: from no start in S0 can any "
                              "controller be kept safe under the model error; refusing to start an episode")

        return draw_start(rng, self.geometry, self.in_safe_set, self.start_nodes, empty)


def _check_report(report: SafeSetReport, env: gym.Env, model: DynamicsModel) -> None:
    """Refuse a safe set made for another env layout, env configuration or model."""
    if not isinstance(report, SafeSetReport):
        raise TypeError(f"safe_set must be a SafeSetReport, got {type(report).__name__}")
    geometry = env.unwrapped.geometry
    if report.env_id != geometry.name:
        raise ValueError(f"the safe set is for {report.env_id}, the env is {geometry.name}")
    stored = report.fingerprints or {}
    mine = fingerprints_of(env, model, None, None)
    key = first_mismatch(stored, mine, ("env", "env_config", "model"))
    if key is not None:
        raise ValueError(f"the safe set was made for another {key} ({key} fingerprint {stored[key]}, "
                         f"this one {mine[key]}): compute the safe set for this env and model")
