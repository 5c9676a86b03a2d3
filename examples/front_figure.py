"""Draw docs/front_tube_and_s_safe.png, the figure of the README and of the manual's home page.

The closed loop is the front page's example: the land task's nominal kinematics (``NominalModel``), a
controller that drives at full speed on a fixed heading of 0.8 rad, a constant model-error bound of 2 mm
per step. Left: the forward reachable tube (FRT) from S0 and the counterexample; right: the backward
reachable tube (BRT) of the obstacles and S_safe, the part of S0 that the BRT proves safe.

    python examples/front_figure.py            # about 20 s on two cores
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
from matplotlib.figure import Figure

import safe_nav_envs  # noqa: F401  (registers the envs)
from training import NominalModel
from verifier import verify
from verifier.ground_truth import counterexample_trajectories
from verifier.plots import plot_brt, plot_frt, save_figure

OUT = Path(__file__).resolve().parents[1] / "docs" / "front_tube_and_s_safe.png"


def northeast(states: np.ndarray) -> np.ndarray:
    """Full speed on a fixed heading of 0.8 rad, from every state."""
    return np.tile([1.0, 0.8], (len(states), 1))


def main() -> None:
    env = gym.make("SafeLandNav-v0")
    model = NominalModel.for_env(env)
    report = verify(env, model, northeast, [0.002, 0.002], grid=101)
    geometry = env.unwrapped.geometry
    paths = counterexample_trajectories(report, geometry, northeast, model, env.unwrapped.true_step,
                                        env.unwrapped.process_actions)
    fig = Figure(figsize=(11, 6.4))
    left, right = fig.subplots(1, 2)
    plot_frt(left, report, geometry, trajectories=paths,
             title=f"forward tube from S0: {report.verdict}, it reaches obstacle 2")
    plot_brt(right, report, geometry, trajectories=paths,
             title=f"backward tube of the obstacles; S_safe: {report.safe_fraction:.0%} of S0")
    print(report.verdict, f"{report.safe_fraction:.3f}", save_figure(fig, OUT))


if __name__ == "__main__":
    main()
