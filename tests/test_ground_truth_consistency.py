"""The ground truth agrees with the report it checks: a start the report already knows to be dangerous
(its counterexample's, its adversarial hits) is part of the ground truth, so a counterexample that
collides in the true dynamics never stands beside a ground-truth "safe" (issue: the PPO land case)."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np

import safe_nav_envs  # noqa: F401
from safe_nav.report_text import ground_truth_verdict
from verifier.ground_truth import evaluate

P = np.array([0.55, 0.3])  # the one start from which the controller drives into obstacle 2
TARGET = np.array([4.0, 1.5])  # obstacle 2's centre


class KinematicModel:
    dt = 0.1

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        v, psi = actions[:, 0], actions[:, 1]
        return self.dt * v[:, None] * np.column_stack([np.cos(psi), np.sin(psi)])


def trap_policy(states: np.ndarray) -> np.ndarray:
    """Full speed at obstacle 2 from a 1 cm ball around P and outside S0; standing still elsewhere."""
    s = np.asarray(states, dtype=np.float64)
    go = (np.linalg.norm(s - P, axis=1) < 0.01) | (np.linalg.norm(s, axis=1) > 0.7)
    heading = np.arctan2(TARGET[1] - s[:, 1], TARGET[0] - s[:, 0])
    return np.column_stack([go.astype(np.float64), heading])


class ClaimsAllSafe:
    """The parts of a SafetyReport the ground truth reads: S_safe claimed to be all of S0."""

    def __init__(self, counterexample: dict | None) -> None:
        self.verdict = "unsafe" if counterexample else "inconclusive"
        self.counterexample = counterexample
        self.horizon = 10.0
        self.error_bound = [1e-4, 1e-4]
        self.bound_kind = "3sigma"
        self.grid = SimpleNamespace(spacing=np.array([0.045, 0.04]))
        self.timings: dict = {}
        self.ground_truth = None
        self.adversarial = None

    def is_safe_start(self, states: np.ndarray, geometry=None) -> np.ndarray:
        return geometry.sdf_initial(np.asarray(states)) <= 0


def _evaluate(report: ClaimsAllSafe, starts: int = 20):
    env = gym.make("SafeLandNav-v0")
    geometry = env.unwrapped.geometry
    model = KinematicModel()
    process = env.unwrapped.process_actions
    true_step = lambda s, a: s + model.predict(s, a)  # noqa: E731 (no drift: only the trap collides)
    truth = evaluate(report, geometry, trap_policy, model, true_step, starts=starts,
                     rng=np.random.default_rng(0), adversarial_sequences=4, process_actions=process)
    env.close()
    return truth


def test_the_counterexample_start_is_part_of_the_ground_truth() -> None:
    cex = {"start": P.tolist(), "obstacle": 2, "collision_step": 25, "kind": "nominal",
           "true_dynamics_collides": True}
    report = ClaimsAllSafe(cex)
    truth = _evaluate(report)
    gt = report.ground_truth
    sampled = gt["sampled_starts"]
    assert sampled == 20 and not truth.unsafe[:sampled].any()  # the sample alone misses the trap ...
    assert gt["known_starts"] >= 1 and gt["known_colliding"] >= 1  # ... the counterexample's start does not
    assert np.allclose(truth.starts[sampled], P) and truth.unsafe[sampled]
    assert gt["verdict"] == "unsafe" and gt["true_safe_fraction"] < 1.0 and gt["false_safe"] >= 1
    assert gt["starts"] == sampled + gt["known_starts"]


def test_adversarial_hits_join_the_ground_truth_with_their_true_labels() -> None:
    report = ClaimsAllSafe(None)
    truth = _evaluate(report)
    gt = report.ground_truth
    # starts on the rim of S0 that a disturbed model rollout pushes out of S0 (where the controller drives
    # into obstacle 2) touch C in the adversarial check; in the undisturbed true dynamics they stand still
    assert gt["known_starts"] == report.adversarial["touching"] >= 1
    assert gt["known_colliding"] == 0 and not truth.unsafe.any() and gt["verdict"] == "safe"


def test_the_summary_never_says_safe_beside_a_colliding_replay() -> None:
    """A report whose ground truth never rolled the counterexample out (an older report) still prints
    "unsafe" for it."""
    gt = {"verdict": "safe", "verdict_agrees": False}
    old = SimpleNamespace(counterexample={"true_dynamics_collides": True}, conclusive=True, verdict="unsafe")
    assert ground_truth_verdict(old, gt).startswith("unsafe")
    fine = SimpleNamespace(counterexample={"true_dynamics_collides": False}, conclusive=True,
                           verdict="unsafe")
    assert ground_truth_verdict(fine, gt).startswith("safe")
