"""How the verdict depends on where the error bound is calibrated (an experiment, not a timing).

The paper's bound is 3 sigma of the model's residuals on its validation split, i.e. on the random
transitions the model was trained from. Along the controller's own trajectories the model may err more
(distribution shift), and then the bound carries no guarantee. This script re-verifies one controller of
a run folder with a split-conformal bound calibrated on transitions of the controller itself in the real
env (from S0, small Gaussian action noise), and prints both answers side by side as JSON lines.

    python benchmarks/bound_coverage.py --run runs/SafeLandNav-v0/default --policy policy_ep600.zip
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch


def main() -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--run", type=Path, required=True, help="run folder with model.pt, error_bound.json")
    parser.add_argument("--policy", default="policy_ep600.zip")
    parser.add_argument("--samples", type=int, default=2000, help="policy transitions to calibrate on")
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument("--noise", type=float, default=0.05, help="action noise, share of the half-range")
    parser.add_argument("--gt-starts", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=1, help="seed of the calibration rollouts")
    args = parser.parse_args()
    torch.set_num_threads(1)

    from safe_nav import check_ground_truth, load_run, verify_policy
    from training.data import collect_policy
    from training.error_bound import conformal

    run = load_run(args.run)
    model = run.model
    policy = run.policy(args.policy)
    data = collect_policy(model.env_id, policy, args.samples, seed=args.seed, noise_std=args.noise,
                          config=run.env.unwrapped.config)
    residuals = model.predict(data.states, data.actions) - data.deltas
    bounds = {
        "3sigma (validation split)": run.bound("3sigma", calibration="validation"),
        f"conformal (policy transitions, n={len(data)})": conformal(residuals, args.alpha),
    }
    for name, bound in bounds.items():
        report = verify_policy(run, policy, bound)
        check_ground_truth(run, report, policy, bound, starts=args.gt_starts, seed=0)
        gt = report.ground_truth
        print(json.dumps({
            "bound": name, "d": [round(x, 5) for x in bound.d], "verdict": report.verdict,
            "hit_obstacles": report.hit_obstacles, "margin": round(report.margin, 4),
            "safe_fraction": round(report.safe_fraction, 4), "ground_truth_verdict": gt["verdict"],
            "ground_truth_safe_fraction": gt["true_safe_fraction"], "false_safe": gt["false_safe"],
            "steps_above_bound": f"{gt['residual_steps_exceeding_bound']}/{gt['residual_steps']}",
        }), flush=True)
    run.close()


if __name__ == "__main__":
    main()
