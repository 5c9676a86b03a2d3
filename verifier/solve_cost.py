"""The CFL step counts of a verification's solves, from the speeds that set them, and what to change when
they make it too slow.

A solve's time step is ``cfl / sum_i alpha_i / h_i`` with ``alpha_i = max |F_i| + delta_i``: its step
count grows with the field's largest speed and with the disturbance ``delta = d / dt``. The learnt
field and the bound set the steps of the FRT and BRT solves; the true dynamics (which the learnt model
may not know: a strong drift) set those of the true-dynamics FRT. Each is probed on the same states.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from verifier.closed_loop import periodic_difference

PROBE_STATES = 4096
# seconds of one solver time step beyond its per-node cost (kernel launch, boundary, the CFL bookkeeping),
# measured on the 2-core project machine: 0.5 to 0.9 ms on 21^2 to 61^2 grids; what dominates a small
# grid's solve when a fast field makes the step count large
STEP_OVERHEAD = 5e-4


@dataclass(frozen=True)
class Speeds:
    """Largest speed per axis on the probe states, m/s: the learnt field, the disturbance, the true field
    (None without true dynamics); and the seconds one closed-loop step of one state took (the networks'
    batched pass: what every rollout of the search and the self-checks costs)."""

    field: np.ndarray
    bound: np.ndarray
    true: np.ndarray | None
    seconds_per_state: float = 0.0


def probe_states(grid: Any, geometry: Any) -> np.ndarray:
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(grid.lo, dtype=np.float64), np.asarray(grid.hi, dtype=np.float64)
    return geometry.clamp_states(lo + (hi - lo) * rng.random((PROBE_STATES, grid.ndim)))


def speeds(grid: Any, geometry: Any, loop: Any, true_step: Any = None) -> Speeds:
    """The :class:`Speeds` of a verification (``loop``: its ``ClosedLoop``; ``true_step``: the env's)."""
    probe = probe_states(grid, geometry)
    t0 = time.perf_counter()
    field = np.abs(loop.field(probe)).max(axis=0)
    per_state = (time.perf_counter() - t0) / len(probe)
    bound = loop.bound_at(probe).max(axis=0) / loop.dt
    true = None
    if true_step is not None:
        nxt = np.asarray(true_step(probe, loop.actions(probe)), dtype=np.float64)
        delta = periodic_difference(nxt, probe, geometry.periodic_dims, geometry.arena_lo, geometry.arena_hi)
        true = np.abs(delta).max(axis=0) / loop.dt
    return Speeds(field, bound, true, per_state)


def trace_seconds(s: Speeds, dim: int, steps: int) -> float:
    """The most the tracing of unsafe slivers may add to the self-checks (``verifier.exclusions``: at most
    ``MAX_PROBES`` starts, each rolled out under every disturbance sequence of the search for the whole
    horizon): an upper estimate, spent only when a colliding start lies in the BRT's S_safe."""
    from verifier.exclusions import MAX_PROBES

    sequences = 1 + 2**dim + 2 + 2 + 1  # nominal, the corners, random, switching, the value adversary
    return MAX_PROBES * sequences * steps * s.seconds_per_state


def lattice_seconds(s: Speeds, steps: int) -> float:
    """The most the trajectory route's S0 lattice may take (``verifier.s0_lattice``: at most
    ``MAX_NODES`` nominal rollouts and ``CHECK_STARTS`` more, each for the whole horizon): an upper
    estimate, spent only when the verdict is not "safe"."""
    from verifier.s0_lattice import CHECK_STARTS, MAX_NODES

    return (MAX_NODES + CHECK_STARTS) * steps * s.seconds_per_state


def cfl_steps(speed: np.ndarray, spacing: Any, horizon: float, cfl: float) -> int:
    """Time steps of one solve over ``horizon`` with per-axis speeds ``speed`` (at least 1)."""
    rate = float(np.sum(np.asarray(speed, dtype=np.float64) / np.asarray(spacing, dtype=np.float64)))
    if not math.isfinite(rate):
        raise ValueError(f"the closed loop's speed is not finite: {np.asarray(speed).tolist()} m/s")
    return 1 if rate == 0 else int(math.ceil(horizon * rate / cfl))


def solve_steps(s: Speeds, spacing: Any, horizon: float, cfl: float, learnt_solves: int) -> int:
    """CFL steps of all solves: ``learnt_solves`` on the learnt field with the disturbance, and the true
    FRT on the true field (when ``s.true`` is given)."""
    steps = learnt_solves * cfl_steps(s.field + s.bound, spacing, horizon, cfl)
    if s.true is not None:
        steps += cfl_steps(s.true, spacing, horizon, cfl)
    return steps


LONG_HORIZON_STEPS = 1000  # env steps; the tasks here end within a few hundred


def slow_advice(s: Speeds, spacing: Any, dt: float, horizon: float | None = None) -> str:
    """What to change when the solves would take too long: a horizon of more than ``LONG_HORIZON_STEPS``
    env steps, else the cause with the largest CFL rate."""
    if horizon is not None and horizon / dt > LONG_HORIZON_STEPS:
        return (f"the horizon T = {horizon:g} s ({horizon / dt:.0f} env steps: the env's max_episode_steps, "
                "or the horizon given) is what makes the solves long: shorten it (a coarser grid would not "
                "help much)")
    h = np.asarray(spacing, dtype=np.float64)
    rates = {"field": float(np.sum(s.field / h)), "bound": float(np.sum(s.bound / h)),
             "true": float(np.sum(s.true / h)) if s.true is not None else 0.0}
    cause = max(rates, key=lambda k: rates[k])
    if cause == "bound" and rates["bound"] > rates["field"]:
        d = (s.bound * dt).tolist()
        return (f"the error bound d = {[f'{x:.3g}' for x in d]} per step (a disturbance of up to "
                f"{float(s.bound.max()):.3g} m/s) dominates the solver's time step: the bound, not the grid, "
                "is what is wrong; check how it was calibrated (a coarser grid would not help much)")
    if cause == "true" and rates["true"] > rates["field"] + rates["bound"]:
        return (f"the env's true dynamics move at up to {float(s.true.max()):.3g} m/s, which sets the true-"
                "dynamics solve's time step: check the env's configuration (drift, wind), or verify without "
                "the true dynamics (with_true_dynamics=False)")
    return "use a coarser grid or raise max_seconds"


__all__ = ["STEP_OVERHEAD", "Speeds", "cfl_steps", "probe_states", "slow_advice", "solve_steps", "speeds"]
