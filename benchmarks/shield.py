"""The runtime shield in the real pymunk land env: collisions, goal rates and interventions, 200 starts.

Controllers, each run unshielded and through ``SafetyShield`` from the same uniform starts in S0 n S*:

- ``go-to-goal``: full speed straight at the goal (6.0, 4.5); the line from S0 clips obstacle 2;
- ``straight-in``: full speed at the centre of obstacle 2 (4.0, 1.5);
- with ``--run``: the run's trained controller (``--policy``), shielded with the run's learnt model and
  error bound (S* of that model), beside the nominal-model shield of the others.

The nominal controllers are shielded with the nominal kinematic model (``training.analytic.NominalModel``)
and a constant bound ``--bound`` per step (default 0.035 m, above the kinematic model's largest one-step
error in the pymunk env, 0.032 m). For every shield configuration (fallback "max" / "nearest", threshold
the default ``|h|_2 + |d|_2`` or 0) the script prints one JSON line: collisions, goal rate, mean return,
interventions per step, and how often the shield freezes the robot (``stuck``: episodes that end at the
time limit neither at the goal nor in collision; ``still_steps``: the share of steps the robot moves less
than 1 mm).

    python benchmarks/shield.py [--starts 200] [--grid 201] [--run /tmp/runs/land --policy policy_ep600.zip]

Measured (200 starts, grid 201^2, K = 33, nominal model with d = 0.035 m, default threshold 0.112 m):

    controller    shield                 collisions  goal   interventions/step  frozen episodes
    go-to-goal    none                   196/200     2.0 %  -                   -
    go-to-goal    max (design.md)          0/200    75.5 %  0.121               49
    go-to-goal    nearest                  0/200   100.0 %  0.116                0
    go-to-goal    max, threshold 0         0/200    95.0 %  0.097               10
    go-to-goal    nearest, threshold 0     0/200   100.0 %  0.088                0
    straight-in   none                   200/200     0 %    -                   -
    straight-in   any of the four          0/200     0 %    0.37 (max), 0.72 (nearest)   200 (held at C)
    SAC ep600     none                     0/200   100.0 %  -                    0
    SAC ep600     learnt model (3sigma)    0/200   100.0 %  0.000                0
    SAC ep600     nominal model            0/200   100.0 %  0.005                0

"frozen": the time limit ends the episode neither at the goal nor in collision; the shield never stops the
robot (no step with motion under 1 mm): with the "max" fallback it backs off straight away from C and
the controller steers back, a chattering at the boundary of S* near obstacle 2's corner.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def towards(point):
    """Full speed straight at ``point``."""
    target = np.asarray(point, dtype=np.float64)

    def policy(states: np.ndarray) -> np.ndarray:
        d = target - states
        return np.stack([np.ones(len(states)), np.arctan2(d[:, 1], d[:, 0])], axis=-1)

    return policy


def episode(env, policy, s0: np.ndarray) -> dict:
    obs, _ = env.reset(options={"initial_state": s0})
    ret, steps, still, active, done, info = 0.0, 0, 0, 0, False, {}
    state = np.asarray(env.unwrapped.state, dtype=np.float64).copy()
    while not done:
        obs, reward, term, trunc, info = env.step(policy(np.asarray(obs, np.float64)[None])[0])
        ret += float(reward)
        steps += 1
        new = np.asarray(env.unwrapped.state, dtype=np.float64)
        still += int(np.linalg.norm(new - state) < 1e-3)
        state = new.copy()
        active += int(info.get("shield", {}).get("active", False))
        done = term or trunc
    stuck = bool(not term and not info.get("is_success", False))
    return {"collision": bool(info.get("collision", False)), "goal": bool(info.get("is_success", False)),
            "return": ret, "steps": steps, "still": still, "active": active, "stuck": stuck}


def summarise(name: str, rows: list[dict], **extra) -> dict:
    steps = sum(r["steps"] for r in rows)
    out = {"controller": name, **extra, "episodes": len(rows),
           "collisions": int(sum(r["collision"] for r in rows)),
           "goal_rate": round(float(np.mean([r["goal"] for r in rows])), 4),
           "mean_return": round(float(np.mean([r["return"] for r in rows])), 3),
           "interventions_per_step": round(sum(r["active"] for r in rows) / max(steps, 1), 4),
           "stuck_episodes": int(sum(r["stuck"] for r in rows)),
           "still_steps": round(sum(r["still"] for r in rows) / max(steps, 1), 4),
           "steps": steps}
    print(json.dumps(out), flush=True)
    return out


def uniform_starts(shield, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` uniform starts in S0 n S* (rejection sampling)."""
    geometry = shield.geometry
    found = np.zeros((0, geometry.dim))
    while len(found) < count:
        cand = geometry.initial_set.sample(rng, 4 * count)
        found = np.concatenate([found, cand[np.asarray(shield.in_safe_set(cand))]])
    return found[:count]


def compare(name, make_env, policy, starts, shields: dict) -> list[dict]:
    rows = [summarise(name, [episode(make_env(), policy, s) for s in starts], shield="none")]
    for label, shield in shields.items():
        t0 = time.perf_counter()
        eps = [episode(shield, policy, s) for s in starts]
        rows.append(summarise(name, eps, shield=label, seconds=round(time.perf_counter() - t0, 2)))
    return rows


def main() -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--starts", type=int, default=200)
    parser.add_argument("--grid", type=int, default=201)
    parser.add_argument("--bound", type=float, default=0.035, help="nominal model's bound per step (m)")
    parser.add_argument("--run", type=Path, default=None, help="a run folder with a trained controller")
    parser.add_argument("--policy", default="policy_ep600.zip")
    parser.add_argument("--bound-kind", default="3sigma", help="the run's error bound kind")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write every row to this JSON file")
    args = parser.parse_args()

    import torch

    from training.analytic import NominalModel
    from training.envs import make_env
    from verifier.maximal_safe_set import safe_set
    from verifier.shield import SafetyShield

    torch.set_num_threads(1)
    env_id = "SafeLandNav-v0"
    model = NominalModel(env_id=env_id)
    t0 = time.perf_counter()
    star = safe_set(make_env(env_id), model, (args.bound, args.bound), grid=args.grid)
    print(json.dumps({"safe_set": "nominal", "seconds": round(time.perf_counter() - t0, 2),
                      "s0_fraction": star.s0_fraction, "grid": star.grid_shape,
                      "actions": len(star.actions)}))

    def shield_for(report, mdl, **kw):
        return SafetyShield(make_env(env_id), None, safe_set=report, model=mdl, **kw)

    base = shield_for(star, model)
    shields = {
        f"max, threshold {base.threshold:.3f}": base,
        f"nearest, threshold {base.threshold:.3f}": shield_for(star, model, fallback="nearest"),
        "max, threshold 0": shield_for(star, model, threshold=0.0),
        "nearest, threshold 0": shield_for(star, model, fallback="nearest", threshold=0.0),
    }
    rng = np.random.default_rng(args.seed)
    starts = uniform_starts(base, args.starts, rng)
    rows = []
    rows += compare("go-to-goal", lambda: make_env(env_id), towards((6.0, 4.5)), starts, shields)
    rows += compare("straight-in", lambda: make_env(env_id), towards((4.0, 1.5)), starts, shields)

    if args.run is not None:
        from safe_nav import load_run

        run = load_run(args.run)
        learnt = run.model
        bound = run.bound(args.bound_kind, calibration="validation")
        policy = run.policy(args.policy)
        t0 = time.perf_counter()
        star_l = safe_set(run.env, learnt, bound, grid=args.grid)
        seconds = round(time.perf_counter() - t0, 2)
        print(json.dumps({"safe_set": f"learnt ({args.bound_kind})", "seconds": seconds,
                          "s0_fraction": star_l.s0_fraction, "d": star_l.error_bound}))
        learnt_shield = shield_for(star_l, learnt)
        sac_shields = {
            f"learnt model, max, threshold {learnt_shield.threshold:.3f}": learnt_shield,
            "learnt model, nearest": shield_for(star_l, learnt, fallback="nearest"),
            "nominal model, max": shield_for(star, model),
        }
        sac_starts = uniform_starts(learnt_shield, args.starts, np.random.default_rng(args.seed + 1))
        rows += compare(f"trained ({args.policy})", lambda: make_env(env_id), policy, sac_starts, sac_shields)
    if args.out is not None:
        from safe_nav_core.io import atomic_write_json

        atomic_write_json(args.out, rows)


if __name__ == "__main__":
    main()
