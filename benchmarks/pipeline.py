"""Benchmark of the training stages on SafeLandNav-v0 (issue 4's acceptance numbers).

1. Table 1 of the paper: models from 300, 600 and 1000 random transitions (one data set of 1000, its
   first N), validation std (and the 3-sigma / conformal bounds) per state dimension, training seconds.
2. One full run at 1000 samples: data + model + a SAC policy for 600 episodes in the learnt model,
   with the wall time of each stage, then the checkpoints evaluated from S0 starts in the learnt
   model and in the real env (success rate, collisions per episode).

    python benchmarks/pipeline.py                 # both parts
    python benchmarks/pipeline.py --table-only    # part 1 only (seconds)
    python benchmarks/pipeline.py --seeds 0 1 2   # part 2 for several seeds

One torch thread (``--threads``): on 2 shared cores that is the fastest setting for SB3.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from training import error_bound as eb
from training.agent import PolicyConfig, evaluate_model, evaluate_real, initial_states, train_policy
from training.data import collect_random
from training.envs import env_spec
from training.model import ModelConfig, train_model
from training.policy import load_policy


def table(env_id: str, seed: int, sizes: tuple[int, ...]) -> None:
    data = collect_random(env_id, max(sizes), seed)
    print(f"validation residual std per state dimension ({env_id}, seed {seed}):")
    print(
        f"{'samples':>8} {'std x':>10} {'std y':>10} {'3sig x':>10} {'3sig y':>10} "
        f"{'conf x':>10} {'conf y':>10} {'val MSE':>10} {'seconds':>8}"
    )
    for n in sizes:
        model, rep = train_model(data.subset(n), ModelConfig(), seed=seed)
        b = eb.compute_bounds(rep.val_residuals)
        conf = b["conformal"].d if "conformal" in b else (float("nan"),) * 2
        print(
            f"{n:>8} {rep.val_std[0]:>10.2e} {rep.val_std[1]:>10.2e} {b['3sigma'].d[0]:>10.2e} "
            f"{b['3sigma'].d[1]:>10.2e} {conf[0]:>10.2e} {conf[1]:>10.2e} {rep.val_mse:>10.2e} "
            f"{rep.seconds:>8.1f}"
        )


def full_run(
    env_id: str, seed: int, samples: int, episodes: tuple[int, ...], starts_n: int, out: Path
) -> dict:
    spec = env_spec(env_id)
    t0 = time.perf_counter()
    data = collect_random(env_id, samples, seed)
    t1 = time.perf_counter()
    model, rep = train_model(data, ModelConfig(), seed=seed)
    t2 = time.perf_counter()
    _, prep = train_policy(model, out, PolicyConfig(episodes=episodes), seed=seed, spec=spec)
    t3 = time.perf_counter()
    starts = initial_states(spec, starts_n, seed + 12345)
    result = {
        "seed": seed,
        "seconds": {"data": t1 - t0, "model": t2 - t1, "policy": t3 - t2, "total": t3 - t0},
        "val_std": rep.val_std,
        "policy_timesteps": prep.timesteps,
        "checkpoints": {},
    }
    for k, path in prep.checkpoints.items():
        policy = load_policy(path, env_id)
        m, r = evaluate_model(policy, model, starts, spec), evaluate_real(policy, env_id, starts)
        result["checkpoints"][k] = {"model": m.__dict__, "real": r.__dict__}
        print(f"seed {seed} ep{k}: learnt model {m.line()} | real env {r.line()}")
    s = result["seconds"]
    print(
        f"seed {seed}: data {s['data']:.1f}s, model {s['model']:.1f}s, policy {s['policy']:.0f}s "
        f"({prep.timesteps} steps), total {s['total']:.0f}s"
    )
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="SafeLandNav-v0")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--episodes", default="100,300,600")
    p.add_argument("--starts", type=int, default=50, help="S0 starts for the evaluation")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--table-only", action="store_true")
    p.add_argument("--json", default=None, help="write the full-run results here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    table(args.env, args.seeds[0], (300, 600, 1000))
    if args.table_only:
        return
    episodes = tuple(int(e) for e in args.episodes.split(","))
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            results.append(
                full_run(args.env, seed, args.samples, episodes, args.starts, Path(tmp) / str(seed))
            )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, default=float))
    real = [r["checkpoints"][max(episodes)]["real"]["success_rate"] for r in results if r["checkpoints"]]
    print(f"real-env success of the ep{max(episodes)} policies: {np.round(real, 2).tolist()}")


if __name__ == "__main__":
    main()
