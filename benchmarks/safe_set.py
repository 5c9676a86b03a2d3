"""Timing and memory of ``verifier.maximal_safe_set``: K candidate fields in one controlled BRT.

Each configuration runs in a fresh Python process (so its peak resident memory is its own), after a
tiny solve that compiles the kernels (that compile time is reported apart). One JSON line each: grid,
K, solver steps, seconds for the fields and the solve, the process CPU seconds (all threads: on a
shared machine, wall seconds depend on the load, printed beside), peak RSS and the memory estimate.

    python benchmarks/safe_set.py                       # land 201^2, K = 33 (target: under 20 s)
    python benchmarks/safe_set.py --aerial 31,41,61     # aerial 3-D grids, K = 97 (and --headings 8: 49)

The land problem is the nominal kinematic model with a 0.035 m bound per step; the aerial one the nominal
3-D kinematics with 0.02 m. From the 3-D timings (cost ~ nodes x steps x K, steps ~ N) the script
extrapolates the largest N^3 grid per K that fits in 5 minutes.

Measured on the project machine (2 shared cores, load average 5 to 9 from other jobs; "CPU" is the
process's CPU seconds over both threads, wall / CPU):

    land   201^2  K = 33 (speeds {0, .5, 1})   816 steps   36.1 s / 21.5 CPU s   peak RSS 408 MiB
    land   201^2  K = 17 (speeds {0, 1})       816 steps    6.1 s /  3.0 CPU s   peak RSS 379 MiB
    aerial  51^3  K = 97                       259 steps   98.2 s / 65.3 CPU s   peak RSS 1118 MiB
    aerial  51^3  K = 49 (speeds {0, 1})       259 steps   46.7 s / 31.2 CPU s   peak RSS  754 MiB
    aerial  81^3  K = 49 (speeds {0, 1})       439 steps  328.8 s / 220 CPU s    peak RSS 1898 MiB

(the interpreter with torch and numba is 370 MiB of each RSS). Under 5 minutes at that load: K = 97 up to
about 67^3 (about 2.1 GB), K = 49 up to about 79^3 (1.8 GB); the default aerial grid 81^3 with K = 49
takes 220 CPU seconds, under 5 minutes on two idle cores. K = 33 at 201^2 misses the 20 s target in wall
time on the loaded machine (36 s), its 21.5 CPU seconds make about 11 s on two idle cores; K = 17 (the
speeds {0, 1}: for a model linear in v, v = 0.5 is a convex combination of 0 and 1 and adds nothing to
max_k p . F_k) is 6x faster: the 33 float32 fields (10.7 MB) no longer fit the cache, 17 (5.5 MB) do.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

LIMIT_SECONDS = 300.0


def one(env_id: str, grid: int, headings: int, bound: float, device: str, speeds: int = 3) -> dict:
    import numpy as np
    import torch

    from training.analytic import NominalModel
    from training.envs import make_env
    from verifier import SolverSettings
    from verifier.maximal_safe_set import action_lattice, safe_set

    torch.set_num_threads(1)
    env = make_env(env_id)
    model = NominalModel(env_id=env_id)
    dim = env.unwrapped.geometry.dim
    t0 = time.perf_counter()
    safe_set(env, model, [bound] * dim, grid=17, horizon=0.2,
             solver=SolverSettings(device=device))  # compile the kernels
    compile_s = time.perf_counter() - t0
    acts = action_lattice(env, speeds=speeds, headings=headings)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    cpu0 = time.process_time()
    rep = safe_set(env, model, [bound] * dim, actions=acts, grid=grid,
                   solver=SolverSettings(device=device))
    cpu = time.process_time() - cpu0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"env": env_id, "grid": rep.grid_shape, "K": len(acts), "steps": rep.steps, "device": device,
            "fields_s": round(rep.timings["fields"], 2), "solve_s": round(rep.timings["solve"], 2),
            "total_s": round(rep.timings["total"], 2), "compile_s": round(compile_s, 2),
            "cpu_s": round(cpu, 2), "load_avg": round(os.getloadavg()[0], 2),
            "peak_rss_mib": round(rss / 1024, 1), "rss_before_mib": round(rss0 / 1024, 1),
            "estimate_mib": round(rep.memory_bytes / 2**20, 1), "s0_fraction": rep.s0_fraction,
            "node_step_field_ns": round(1e9 * rep.timings["solve"] / (np.prod(rep.grid_shape) * rep.steps
                                                                     * len(acts)), 3)}


def spawn(*argv: str) -> dict:
    cmd = [sys.executable, __file__, "--one", *argv]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--land", default="201", help="land grids (comma-separated), '' for none")
    parser.add_argument("--aerial", default="", help="aerial grids N (N^3 nodes), comma-separated")
    parser.add_argument("--headings", default="16", help="headings of the lattice, comma-separated")
    parser.add_argument("--speeds", default="3", help="speeds of the lattice (3: {0, .5, 1}; 2: {0, 1})")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--one", nargs=6, metavar=("ENV", "GRID", "HEADINGS", "BOUND", "DEVICE", "SPEEDS"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        env_id, grid, headings, bound, device, speeds = args.one
        print(json.dumps(one(env_id, int(grid), int(headings), float(bound), device, int(speeds))))
        return
    rows = []
    for sp in [x for x in args.speeds.split(",") if x]:
        for h in [x for x in args.headings.split(",") if x]:
            for n in [x for x in args.land.split(",") if x]:
                rows.append(spawn("SafeLandNav-v0", n, h, "0.035", args.device, sp))
                print(json.dumps(rows[-1]), flush=True)
            for n in [x for x in args.aerial.split(",") if x]:
                rows.append(spawn("SafeAerialNav-v0", n, h, "0.02", args.device, sp))
                print(json.dumps(rows[-1]), flush=True)
    for k in sorted({r["K"] for r in rows if r["env"] == "SafeAerialNav-v0"}):
        last = [r for r in rows if r["env"] == "SafeAerialNav-v0" and r["K"] == k][-1]
        n0 = last["grid"][0]
        # solve time ~ N^3 nodes x N steps: the largest N with t (N / n0)^4 <= LIMIT_SECONDS
        n_max = int(n0 * (LIMIT_SECONDS / max(last["total_s"], 1e-9)) ** 0.25)  # wall seconds, as loaded
        # memory: the interpreter's baseline plus the solve's share, which grows with the nodes
        mem = last["rss_before_mib"] + (last["peak_rss_mib"] - last["rss_before_mib"]) * (n_max / n0) ** 3
        print(json.dumps({"aerial_K": k, "largest_grid_under_5_min": n_max, "from_grid": n0,
                          "extrapolated_peak_mib": round(mem, 0)}))


if __name__ == "__main__":
    main()
