"""Counterexamples: a start in S0 and a disturbance sequence within the bound that drive the augmented
learnt closed loop into C within the horizon, at the env's time step.

A counterexample is a proof of "unsafe" that a user can replay (:func:`replay`); the search for one
runs from samples of S0 (a lattice, random points, and the S0 grid nodes the BRT marks unsafe):

1. nominal rollouts (no disturbance);
2. box-corner disturbances: every constant corner, random corners per step, bang-bang switching;
3. the value function's own adversary (``verifier.value_adversary``): the corner ``-sign(grad V)`` of the
   BRT's value at every step, from the search's starts and from the S0 nodes nearest the BRT;
4. a gradient attack on the disturbance sequence of the rollouts that came closest to C: projected
   sign-gradient descent on ``u`` in ``[-1, 1]^(K x n)`` (``e_k = u_k * d(s_k, a_k)``) of the signed
   distance to C at the rollout's closest approach. The gradient is back-propagated through the closed
   loop with the adjoint recursion ``lambda_k = J_k^T lambda_{k+1}``, ``dphi/du_k = d_k * lambda_{k+1}``,
   where ``J_k`` is the Jacobian of the step map at ``s_k``: by torch autograd through the model and
   the policy when both offer torch (``model.predict_torch``, ``policy.torch_actions``; the action clip
   and the state clamp as ``torch.clamp``), else by central differences of the batched step map (any
   numpy model and policy). The bound ``d(s_k, a_k)`` is held fixed along the nominal trajectory.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from safe_nav_envs.geometry import NavGeometry
from verifier.closed_loop import ClosedLoop, TrueStep
from verifier.ground_truth import true_rollouts
from verifier.rollouts import Rollouts, SignPolicy, corner_signs, rollout

FD_STEP = 1e-5  # central-difference step (m) for the Jacobians of the step map and of l_C
ATTACK_ITERATIONS = 6  # sign-gradient steps 0.5, 0.4, 0.32, ...: enough to cross the box
ATTACK_CANDIDATES = 16


@dataclass
class Counterexample:
    """A start, the disturbance of every step up to the collision, and where it hits (``obstacle`` from 1).

    ``depth`` is the signed distance to C at ``collision_step`` (<= 0); ``kind`` names the search stage
    that found it; ``true_dynamics_collides`` whether the policy from the same start collides under the
    true dynamics (no disturbance), when they were given.
    """

    start: list[float]
    disturbance: list[list[float]]
    collision_step: int
    obstacle: int
    depth: float
    kind: str
    true_dynamics_collides: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Counterexample:
        try:
            cex = cls(**{k: data[k] for k in cls.__dataclass_fields__ if k != "true_dynamics_collides"},
                      true_dynamics_collides=data.get("true_dynamics_collides"))
        except (KeyError, TypeError) as err:
            raise ValueError(f"malformed counterexample: {err}") from err
        e = np.asarray(cex.disturbance, dtype=np.float64)
        if e.ndim != 2 or e.shape[0] != cex.collision_step or e.shape[1] != len(cex.start):
            raise ValueError(f"counterexample disturbance has shape {e.shape}, expected "
                             f"({cex.collision_step}, {len(cex.start)})")
        if not np.all(np.isfinite(e)) or not np.all(np.isfinite(cex.start)):
            raise ValueError("counterexample contains non-finite numbers")
        return cex


@dataclass
class SearchResult:
    """All rollouts of the search (for the self-checks), the best counterexample, and the counts."""

    rollouts: Rollouts  # nominal and corner rollouts (the attack's are not kept)
    kinds: list[str]  # the kind of each rollout
    counterexample: Counterexample | None
    colliding_starts: np.ndarray  # (M, n): every start some rollout of the search drove into C
    stats: dict[str, Any]


def replay(cex: Counterexample, loop: ClosedLoop, geometry: NavGeometry, tol: float = 1e-9) -> np.ndarray:
    """Re-run a counterexample; returns the states ``(collision_step + 1, n)``.

    Raises ``ValueError`` if a disturbance leaves the bound at its state or the last state is not in C.
    """
    e = np.asarray(cex.disturbance, dtype=np.float64)
    s = np.asarray(cex.start, dtype=np.float64)[None]
    states = [s[0]]
    for k in range(cex.collision_step):
        a = loop.actions(s)
        d = loop.bound_at(s, a)
        if np.any(np.abs(e[k]) > d[0] + tol):
            raise ValueError(f"step {k}: disturbance {e[k].tolist()} exceeds the bound {d[0].tolist()}")
        s = loop.step(s, e[k][None])
        states.append(s[0])
    traj = np.array(states)
    if geometry.sdf_unsafe(traj[-1]) > tol:
        raise ValueError(f"the replayed rollout ends at {traj[-1].tolist()}, outside the unsafe set C")
    return traj


def _counterexample(ro: Rollouts, j: int, kind: str) -> Counterexample:
    k = int(ro.collision_step[j])
    depth = float(np.min([0.0, ro.min_distance[j]]))
    return Counterexample(start=ro.states[j, 0].tolist(), disturbance=ro.disturbance[j, :k].tolist(),
                          collision_step=k, obstacle=int(ro.obstacle[j]), depth=depth, kind=kind)


def search(
    loop: ClosedLoop,
    geometry: NavGeometry,
    starts: np.ndarray,
    steps: int,
    rng: np.random.Generator,
    true_step: TrueStep | None = None,
    attack: bool = True,
    nominal_only: bool = False,
    adversary: SignPolicy | None = None,
    adversary_starts: np.ndarray | None = None,
) -> SearchResult:
    """Search counterexamples from ``starts`` (see the module docstring); the earliest collision of the
    first stage that finds one wins (``stats["found_by"]`` names it).

    ``nominal_only``: one undisturbed rollout per start (for a closed loop without a disturbance).
    ``adversary``: the value-guided disturbance, rolled out from ``starts`` and ``adversary_starts``.
    """
    starts = np.asarray(starts, dtype=np.float64)
    seqs = corner_signs(geometry.dim, steps, rng)
    seqs = seqs[:1] if nominal_only else seqs
    kinds_per_seq = [name for name, _ in seqs]
    signs = np.stack([seq for _, seq in seqs])  # (S, K, n)
    n_seq, n_start = len(seqs), len(starts)
    all_starts = np.repeat(starts, n_seq, axis=0)  # start-major
    all_signs = np.tile(signs, (n_start, 1, 1))
    kinds = kinds_per_seq * n_start
    ro = rollout(loop, geometry, all_starts, all_signs, steps)
    n_corner = len(ro)
    if adversary is not None:
        extra = np.zeros((0, geometry.dim)) if adversary_starts is None else np.asarray(adversary_starts,
                                                                                           float)
        guided = rollout(loop, geometry, np.concatenate([starts, extra.reshape(-1, geometry.dim)]), adversary,
                         steps)
        ro = Rollouts.concatenate([ro, guided])
        kinds = kinds + ["value-guided"] * len(guided)
    stats: dict[str, Any] = {"starts": n_start, "rollouts": int(len(ro)),
                             "value_guided_rollouts": int(len(ro) - n_corner),
                             "colliding_rollouts": int(ro.collides.sum()),
                             "value_guided_colliding": int(ro.collides[n_corner:].sum()),
                             "attack_iterations": 0, "attack_rollouts": 0, "found_by": None}
    colliding = [ro.states[ro.collides, 0]]
    best = None
    for rows in (np.arange(n_corner), np.arange(n_corner, len(ro))):  # corners first, then value-guided
        hits = rows[ro.collides[rows]]
        if hits.size:
            j = int(hits[np.lexsort((ro.min_distance[hits], ro.collision_step[hits]))[0]])
            best = _counterexample(ro, j, kinds[j])
            break
    if best is None and attack and steps > 0:
        order = np.argsort(ro.min_distance)[:ATTACK_CANDIDATES]
        # the value-guided rollouts' signs are those of their disturbance (e_k = u_k d_k, d_k >= 0)
        signs_of = np.concatenate([all_signs, np.sign(ro.disturbance[n_corner:])], axis=0)
        found, attack_stats = _attack(loop, geometry, ro.states[order, 0], signs_of[order], steps)
        stats.update(attack_stats)
        if found is not None:
            best = _counterexample(found, int(np.flatnonzero(found.collides)[0]), "gradient")
            colliding.append(found.states[found.collides, 0])
    if best is not None:
        stats["found_by"] = best.kind
        if true_step is not None:
            best.true_dynamics_collides = true_rollout_collides(loop, geometry, true_step, best.start, steps)
    return SearchResult(ro, kinds, best, np.concatenate(colliding, axis=0), stats)


def true_rollout_collides(
    loop: ClosedLoop, geometry: NavGeometry, true_step: TrueStep, start: list[float], steps: int
) -> bool:
    """Whether the policy's true-dynamics episode from ``start`` touches C, labelled exactly as the ground
    truth labels its starts (``verifier.ground_truth.true_rollouts``: goal and arena end the episode)."""
    starts = np.asarray([start], dtype=np.float64)
    truth = true_rollouts(geometry, true_step, loop.policy, starts, steps=steps, process_actions=loop.process)
    return bool(truth.unsafe[0])


# ------------------------------------------------------------------------------------ the attack
def sdf_gradient(geometry: NavGeometry, points: np.ndarray) -> np.ndarray:
    """Central-difference gradient of l_C at ``points (M, n)``."""
    n = points.shape[1]
    eye = np.eye(n) * FD_STEP
    probe = np.concatenate([points[:, None] + eye[None], points[:, None] - eye[None]], axis=1)
    sd = geometry.sdf_unsafe(probe.reshape(-1, n)).reshape(len(points), 2 * n)
    return (sd[:, :n] - sd[:, n:]) / (2 * FD_STEP)


def _step_jacobians(loop: ClosedLoop, s: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``J_k = d step(s, e) / ds`` at ``(M, n)`` states, by central differences in one batched call."""
    m, n = s.shape
    eye = np.eye(n) * FD_STEP
    probe = np.concatenate([s[:, None] + eye[None], s[:, None] - eye[None]], axis=1).reshape(-1, n)
    nxt = loop.step(probe, np.repeat(e, 2 * n, axis=0)).reshape(m, 2 * n, n)
    return np.transpose((nxt[:, :n] - nxt[:, n:]) / (2 * FD_STEP), (0, 2, 1))  # (M, out n, in n)


def _attack(
    loop: ClosedLoop, geometry: NavGeometry, starts: np.ndarray, signs: np.ndarray, steps: int
) -> tuple[Rollouts | None, dict[str, Any]]:
    """Projected sign-gradient descent of the closest approach to C over the disturbance signs."""
    u = np.array(signs, dtype=np.float64)
    lr = 0.5
    stats = {"attack_iterations": 0, "attack_rollouts": int(len(starts)), "attack_best_distance": None}
    for it in range(ATTACK_ITERATIONS):
        ro = rollout(loop, geometry, starts, u, steps)
        stats["attack_iterations"] = it + 1
        stats["attack_best_distance"] = float(ro.min_distance.min())
        if ro.collides.any():
            return ro, stats
        gradient = _disturbance_gradient_torch if _has_torch(loop) else _disturbance_gradient
        grad = gradient(loop, geometry, ro, u)
        u = np.clip(u - lr * np.sign(grad), -1.0, 1.0)
        lr = max(0.1, lr * 0.8)
    ro = rollout(loop, geometry, starts, u, steps)
    stats["attack_best_distance"] = float(ro.min_distance.min())
    return (ro if ro.collides.any() else None), stats


def _closest_approach(geometry: NavGeometry, ro: Rollouts) -> tuple[np.ndarray, np.ndarray]:
    """Per rollout the step ``k*`` (>= 1) closest to C within the arena, and grad l_C there ``(B, n)``."""
    b, k1, n = ro.states.shape
    sd = geometry.sdf_unsafe(ro.states.reshape(-1, n)).reshape(b, k1)
    last = np.minimum(ro.in_arena_until - 1, k1 - 1)
    sd = np.where(np.arange(k1)[None] <= last[:, None], sd, np.inf)
    sd[:, 0] = np.inf
    k_star = sd.argmin(axis=1)
    return k_star, sdf_gradient(geometry, ro.states[np.arange(b), k_star])


def _has_torch(loop: ClosedLoop) -> bool:
    return callable(getattr(loop.model, "predict_torch", None)) and callable(
        getattr(loop.policy, "torch_actions", None))


def _disturbance_gradient_torch(loop: ClosedLoop, geometry: NavGeometry, ro: Rollouts, u: np.ndarray
                                ) -> np.ndarray:
    """d l_C(s_{k*}) / d u by torch autograd through the model and the policy (one backward pass)."""
    import torch

    k_star, g = _closest_approach(geometry, ro)
    b, _, n = ro.states.shape
    steps = int(k_star.max())
    # d(s_k, pi(s_k)) along the nominal trajectories, held fixed: one batched call for all B x K* states
    d = loop.bound_at(ro.states[:, :steps].reshape(-1, n)).reshape(b, steps, n)
    as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32))  # noqa: E731
    u_t = torch.tensor(u[:, :steps], dtype=torch.float32, requires_grad=True)
    d_t, g_t = as_t(d), as_t(g)
    k_t = torch.as_tensor(k_star)
    lo_a = None if loop.action_low is None else as_t(loop.action_low)
    hi_a = None if loop.action_high is None else as_t(loop.action_high)
    lo_s = None if loop.state_lo is None else as_t(np.where(np.isfinite(loop.state_lo), loop.state_lo, -3e38))
    hi_s = None if loop.state_hi is None else as_t(np.where(np.isfinite(loop.state_hi), loop.state_hi, 3e38))
    s = as_t(ro.states[:, 0])
    loss = torch.zeros(())
    for k in range(steps):
        a = loop.policy.torch_actions(s)
        if lo_a is not None:
            a = torch.clamp(a, lo_a, hi_a)
        s = s + loop.model.predict_torch(s, a) + u_t[:, k] * d_t[:, k]
        if lo_s is not None:
            s = torch.clamp(s, lo_s, hi_s)
        loss = loss + ((k_t == k + 1).to(s.dtype) * (g_t * s).sum(dim=1)).sum()
    loss.backward()
    grad = np.zeros_like(u)
    grad[:, :steps] = u_t.grad.numpy()
    return grad


def _disturbance_gradient(loop: ClosedLoop, geometry: NavGeometry, ro: Rollouts, u: np.ndarray) -> np.ndarray:
    """d l_C(s_{k*}) / d u for each rollout, k* its closest approach to C within the episode (central
    differences of the step map, back-propagated by the adjoint recursion)."""
    k_star, lam = _closest_approach(geometry, ro)
    grad = np.zeros_like(u)
    for k in range(int(k_star.max()) - 1, -1, -1):
        active = k < k_star
        if not active.any():
            continue
        s_k, e_k = ro.states[active, k], ro.disturbance[active, k]
        a_k = loop.actions(s_k)
        d_k = loop.bound_at(s_k, a_k)
        nxt = loop.nominal_next(s_k, a_k) + e_k
        passes = np.ones_like(nxt) if loop.clamp is None else (np.asarray(loop.clamp(nxt)) == nxt)
        grad[active, k] = d_k * passes * lam[active]
        jac = _step_jacobians(loop, s_k, e_k)
        lam[active] = np.einsum("mij,mi->mj", jac, lam[active])
    return grad
