"""Benchmark of the level-set solver on the closed-form problem (issue 3), optionally against hj_reachability.

Problem: ds/dt = A s + e, A = -I + w J (J the rotation in the first two dimensions), w = 0.5, target the
ball |s| <= r = 0.25, horizon T = 2, CFL 0.75, on [-4, 4]^n. With a ball disturbance |e| <= delta = 0.1 the
BRT value function is known in closed form,

    V(s, -T) = max(exp(-T) |s| - delta (1 - exp(-T)), 0) - r,

and "error" below is max |V - V_exact| over the nodes with |V_exact| < 0.1 (the band around the zero level
set, away from the kink at the tube's flat core). The timed runs use the box disturbance |e_i| <= 0.1 (as
the issue asks); the error is measured on a separate ball run of the same scheme, grid and dtype.

Each case prints one JSON line:
    grid, scheme, dtype, steps, wall_s (best of --repeat after a warm-up), point_updates_per_s
    (nodes x steps x RK stages / wall), peak_mem_mb (see below), max_error (ball run), inside (tube nodes).

Peak memory: numba allocates its arrays outside Python's allocator, so tracemalloc cannot see them. Each
case runs in a fresh subprocess that first imports everything and compiles (a tiny warm-up solve); the
reported ``peak_rss_delta_mb`` is the growth of the process's maximum resident set size
(resource.getrusage ru_maxrss) over that baseline during the case, i.e. the solve's own peak. ``peak_rss_mb``
is the absolute peak of the subprocess, and ``est_mem_mb`` the solver's own allocation estimate.

With --vs-hj the same problem is run with hj_reachability 0.7.0 (presets very_high = WENO5 + TVD-RK3 for
"weno5", low = first order + Euler for "first", its backwards_reachable_tube postprocessor), jax in the
same dtype as ours (float32 unless --dtype float64, via jax_enable_x64). Both solvers run in warm worker
processes (compiled and warmed up at full size), timed alternately, one solve of ours then one of hj,
--repeat times (issue 21): each case prints the medians (and minima), the ratio of the medians hj / ours,
the ratio goal of issue 21 where there is one, and how far ours is from the machine's limits measured at
the start of the run (``machine_limits``: FMA throughput on 1 and 2 threads, one thread's triad
bandwidth): achieved GFLOP/s (``flops_per_node_stage``) as a percentage of the 2-thread FMA figure, and
the bytes a stage must move (u, base, the field, out) per second against the triad bandwidth. A last
line sums up the four ratios. On a loaded machine the wall times grow for both solvers; the load average
before and after each case is printed with it.

    python benchmarks/solver.py                       # 201^2 and 61^3, weno5 and first
    python benchmarks/solver.py --vs-hj               # plus hj_reachability and the speed-up ratios
    python benchmarks/solver.py --case 101^3 --schemes weno5     # the memory check
    python benchmarks/solver.py --per-node --case 201^2 --case 61^3   # per-node box vs constant box

--per-node times, in one process and interleaved (best of --repeat after a warm-up, threads=1 and the
automatic mode), the box |e_i| <= 0.1 given as a constant DisturbanceBox and as a per-node array
(*grid.shape, n) of the same values (the results are bitwise equal), and a per-node box that varies,
0.05 + 0.05 |s_0| / 4.
Measured (same machine, load average 7-11, float32, --repeat 3; per-node / constant wall time):

    201^2 weno5 (547 steps):  0.82 / 0.81 s (1.02x same values, 1.01x varying)
    61^3  weno5 (246 steps):  4.18 / 4.00 s (1.05x, 1.03x) with one thread; 3.05 / 2.96 s (1.03x) automatic
    201^2 first:              0.105 / 0.073 s (1.44x, 1.22x);  61^3 first: 0.289 / 0.243 s (1.19x, 1.22x)

(first order is memory bound: the per-node half-widths are one more array read per axis.)

Measured with --vs-hj --repeat 3 (2 shared cores, AMD EPYC VM, float32, 2026-12-17) under heavy load
(load average 8-12 from other jobs; wall times about 5x a quiet machine's, for both solvers):

    grid   scheme  steps  ours (s)  ours CPU (s)  hj 0.7.0 (s)  hj/ours  max error ours / hj   tube nodes
    201^2  weno5     547     3.42       0.54         13.06        3.8    3.475e-05 / 3.481e-05  13825 / 13825
    201^2  first     547     0.275      0.058         4.59       16.7    1.760e-02 / 1.760e-02  12933 / 12933
    61^3   weno5     246    20.55       3.92        145.13        7.1    4.691e-03 / 4.692e-03  36601 / 36601
    61^3   first     246     1.158      0.364        23.84       20.6    9.013e-02 / 9.013e-02  18101 / 18101

Earlier release, quiet machine (Intel Xeon Sapphire Rapids VM): 101^3 weno5 410 steps 17.02 s, peak RSS
284 MB (the solve's own growth 56 MB).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import numpy as np

W, DELTA, R, T = 0.5, 0.1, 0.25, 2.0
HJ_PRESET = {"weno5": "very_high", "first": "low", "eno2": "medium", "weno3": "high"}


def problem(ndim: int, n: int):
    from verifier import Grid

    grid = Grid.from_bounds((-4.0,) * ndim, (4.0,) * ndim, (n,) * ndim)
    a = -np.eye(ndim)
    a[0, 1], a[1, 0] = -W, W
    pts = grid.points
    field = pts @ a.T
    radius = np.linalg.norm(pts, axis=-1)
    target = radius - R
    exact = np.maximum(np.exp(-T) * radius - DELTA * (1 - np.exp(-T)), 0.0) - R
    return grid, a, field, target, exact


def band_error(values, exact, band=0.1) -> float:
    mask = np.abs(exact) < band
    return float(np.max(np.abs(np.asarray(values, dtype=np.float64)[mask] - exact[mask])))


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


# --------------------------------------------------------------------------------------------- ours
def run_ours(ndim, n, scheme, dtype, repeat):
    from verifier import DisturbanceBall, DisturbanceBox, SolverSettings, brt
    from verifier.levelset.schemes import get_scheme
    from verifier.levelset.solver import estimate_memory

    grid, _a, field, target, exact = problem(ndim, n)
    # Warm-up (numba compilation, page faults of the first arrays) on a tiny grid, then the baseline RSS.
    g0, _, f0, t0, _ = problem(ndim, 9)
    brt(g0, f0, t0, T, disturbance=DisturbanceBox(DELTA), solver=SolverSettings(scheme=scheme, dtype=dtype))
    brt(g0, f0, t0, T, disturbance=DisturbanceBall(DELTA), solver=SolverSettings(scheme=scheme, dtype=dtype))
    base = _maxrss_mb()
    walls = []
    res = None
    for _ in range(repeat + 1):  # first run: warm-up at full size
        t = time.perf_counter()
        res = brt(grid, field, target, T, disturbance=DisturbanceBox(DELTA),
                  solver=SolverSettings(scheme=scheme, cfl=0.75, dtype=dtype))
        walls.append(time.perf_counter() - t)
    peak = _maxrss_mb()
    ball = brt(grid, field, target, T, disturbance=DisturbanceBall(DELTA),
               solver=SolverSettings(scheme=scheme, cfl=0.75, dtype=dtype))
    wall = min(walls[1:]) if repeat > 0 else walls[0]
    stages = get_scheme(scheme).RK_ORDER
    return {
        "solver": "safenav",
        "grid": "x".join(map(str, grid.shape)),
        "scheme": scheme,
        "dtype": dtype,
        "steps": res.steps,
        "wall_s": round(wall, 4),
        "point_updates_per_s": float(f"{grid.size * res.steps * stages / wall:.4g}"),
        "peak_rss_delta_mb": round(peak - base, 1),
        "peak_rss_mb": round(peak, 1),
        "est_mem_mb": round(estimate_memory(grid.shape, ndim, dtype, 0, callables=False) / 2**20, 1),
        "max_error": float(f"{band_error(ball.values, exact):.3e}"),
        "inside": int(np.count_nonzero(res.values <= 0)),
        "inside_ball": int(np.count_nonzero(ball.values <= 0)),
    }


# --------------------------------------------------------------------------------------------- per-node
def run_per_node(ndim, n, scheme, dtype, repeat):
    """Constant box vs the same box per node vs a varying per-node box (see the module docstring)."""
    from verifier import DisturbanceBox, SolverSettings, brt

    grid, _a, field, target, _exact = problem(ndim, n)
    boxes = {
        "constant": DisturbanceBox(DELTA),
        "per_node_same": np.full((*grid.shape, ndim), DELTA),
        "per_node_varying": np.broadcast_to(
            (0.05 + 0.05 * np.abs(grid.points[..., :1]) / 4.0), (*grid.shape, ndim)
        ).copy(),
    }
    rows = []
    for threads in (1, None):
        walls = {k: [] for k in boxes}
        values = {}
        for rep in range(repeat + 1):  # the first round warms up (compilation, page faults)
            for name, dist in boxes.items():
                t = time.perf_counter()
                res = brt(grid, field, target, T, disturbance=dist, solver=SolverSettings(scheme=scheme,
                          dtype=dtype, threads=threads))
                if rep > 0:
                    walls[name].append(time.perf_counter() - t)
                values[name] = res.values
        best = {k: min(v) for k, v in walls.items()}
        rows.append({
            "grid": "x".join(map(str, grid.shape)), "scheme": scheme, "dtype": dtype,
            "threads": threads if threads else "auto", "steps": res.steps,
            **{f"{k}_s": round(v, 4) for k, v in best.items()},
            "ratio_same": round(best["per_node_same"] / best["constant"], 3),
            "ratio_varying": round(best["per_node_varying"] / best["constant"], 3),
            "bitwise_same": bool(np.array_equal(values["constant"], values["per_node_same"])),
        })
    return rows


# --------------------------------------------------------------------------------------------- limits
# Floating-point operations per node and RK stage of the kernels (multiply, add and compare 1 each, an FMA 2,
# a division 1, abs 0), counted from the formulas: per axis the 2W differences (subtract, scale), the two
# one-sided reconstructions, the LF terms (11); per node the tube and RK update (8).
_ONE_SIDED_FLOPS = {"first": 0, "eno2": 5, "weno3": 19, "weno5": 66}
_WIDTH = {"first": 1, "eno2": 2, "weno3": 2, "weno5": 3}


def flops_per_node_stage(scheme: str, ndim: int) -> int:
    """Floating-point operations of one node's stage update (see _ONE_SIDED_FLOPS)."""
    per_axis = 2 * 2 * _WIDTH[scheme] + 2 * _ONE_SIDED_FLOPS[scheme] + 11
    return ndim * per_axis + 8


def bytes_per_node_stage(ndim: int, itemsize: int = 4) -> int:
    """Bytes a stage must move per node at least: u, base, the n field components read, out written."""
    return (3 + ndim) * itemsize


_PEAK = r"""
import json, statistics, sys, time
import numpy as np
from numba import njit, prange
FM = {"nsz", "arcp", "contract", "afn"}


@njit(fastmath=FM, error_model="numpy", parallel=True)
def fma(xs, reps, a, b):
    # 16 dependent FMAs per element and pass, independent across elements: 8-lane vectors, pipelined
    for c in prange(xs.shape[0]):
        x = xs[c]
        for r in range(reps):
            for j in range(x.shape[0]):
                y = x[j]
                for _ in range(16):
                    y = y * a + b
                x[j] = y


@njit(fastmath=FM, error_model="numpy")
def triad(out, x, y, a, reps):
    # one thread (a parallel region per pass would time the threads' start-up under load, not memory)
    for r in range(reps):
        for i in range(out.shape[0]):
            out[i] = x[i] + a * y[i]


a, b = np.float32(0.999), np.float32(0.001)
res = {}
for threads in (1, 2):
    xs = np.ones((threads, 2048), np.float32)
    fma(xs, 1, a, b)
    walls = []
    for _ in range(5):
        t = time.perf_counter()
        fma(xs, 4000, a, b)
        walls.append(time.perf_counter() - t)
    res[f"fma_gflops_{threads}t"] = round(threads * 2048 * 4000 * 32 / statistics.median(walls) / 1e9, 1)
for size in (201 ** 2, 61 ** 3):
    x, y, out = (np.ones(size, np.float32) for _ in range(3))
    triad(out, x, y, a, 1)
    walls = []
    for _ in range(5):
        t = time.perf_counter()
        triad(out, x, y, a, 200)
        walls.append(time.perf_counter() - t)
    res[f"triad_gbytes_1t_{size}"] = round(12 * size * 200 / statistics.median(walls) / 1e9, 1)
print(json.dumps(res))
"""


def machine_limits() -> dict:
    """The machine's limits as measured now (numba): FMA throughput (GFLOP/s, 1 and 2 threads) and one
    thread's triad bandwidth (GB/s, out = x + a y) over arrays of the 201^2 and 61^3 grids."""
    out = subprocess.run([sys.executable, "-c", _PEAK], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------------------------- alternating
_SERVE = r"""
import json, sys, time
sys.path[:0] = [sys.argv[1]]
from benchmarks import solver as bench
kind, ndim, n, scheme, dtype = sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5], sys.argv[6]
run, finish = bench.server(kind, ndim, n, scheme, dtype)
print("ready", flush=True)
for line in sys.stdin:
    if line.strip() == "finish":
        print(json.dumps(finish()), flush=True)
        break
    t, c = time.perf_counter(), time.process_time()
    run()
    print(json.dumps({"wall": time.perf_counter() - t, "cpu": time.process_time() - c}), flush=True)
"""


def server(kind, ndim, n, scheme, dtype):
    """(run, finish) for one solver and case: run() times one box solve, finish() the details (ball error,
    tube sizes). Compiled and warmed up at full size before it returns."""
    grid, a, field, target, exact = problem(ndim, n)
    if kind == "ours":
        from verifier import DisturbanceBall, DisturbanceBox, SolverSettings, brt

        def solve(ball=False):
            dist = DisturbanceBall(DELTA) if ball else DisturbanceBox(DELTA)
            return brt(grid, field, target, T, disturbance=dist, solver=SolverSettings(scheme=scheme,
                       cfl=0.75, dtype=dtype)).values

        steps = brt(grid, field, target, T, disturbance=DisturbanceBox(DELTA),
                    solver=SolverSettings(scheme=scheme, cfl=0.75, dtype=dtype)).steps
    else:
        solve = _hj_solver(ndim, n, scheme, dtype, a, target)
        steps = None
    solve()
    state = {}

    def run():
        state["values"] = solve()

    def finish():
        vball = solve(ball=True)
        return {"steps": steps, "max_error": float(f"{band_error(vball, exact):.3e}"),
                "inside": int(np.count_nonzero(state["values"] <= 0)), "nodes": grid.size}

    return run, finish


def _hj_solver(ndim, n, scheme, dtype, a, target):
    """A function solving the problem with hj_reachability (box, or ball with ``ball=True``)."""
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")
    import hj_reachability as hj
    import jax.numpy as jnp

    jdt = jnp.float64 if dtype == "float64" else jnp.float32

    class Linear(hj.ControlAndDisturbanceAffineDynamics):
        def __init__(self, dist_space):
            super().__init__("max", "min", hj.sets.Box(jnp.zeros(1), jnp.zeros(1)), dist_space)

        def open_loop_dynamics(self, state, time):
            return jnp.asarray(a, dtype=jdt) @ state

        def control_jacobian(self, state, time):
            return jnp.zeros((ndim, 1), dtype=jdt)

        def disturbance_jacobian(self, state, time):
            return jnp.eye(ndim, dtype=jdt)

    hgrid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.full(ndim, -4.0, dtype=jdt), jnp.full(ndim, 4.0, dtype=jdt)), (n,) * ndim
    )
    settings = hj.SolverSettings.with_accuracy(
        HJ_PRESET[scheme], hamiltonian_postprocessor=hj.solver.backwards_reachable_tube
    )
    box = Linear(hj.sets.Box(jnp.full(ndim, -DELTA, dtype=jdt), jnp.full(ndim, DELTA, dtype=jdt)))
    ballsys = Linear(hj.sets.Ball(jnp.zeros(ndim, dtype=jdt), DELTA))
    v0 = jnp.asarray(target, dtype=jdt)
    compiled = set()

    def solve(ball=False):
        out = hj.step(settings, ballsys if ball else box, hgrid, 0.0, v0, -T, progress_bar=False)
        if ball not in compiled:  # the first call of each system compiles
            compiled.add(ball)
            out = hj.step(settings, ballsys if ball else box, hgrid, 0.0, v0, -T, progress_bar=False)
        return np.asarray(out.block_until_ready())

    return solve


def alternate(ndim, n, scheme, dtype, repeat) -> dict:
    """SafeNav and hj_reachability on one case in two warm worker processes, timed alternately ``repeat``
    times each (one solve of ours, one of hj, ...): medians and minima of the wall times, the ratio of the
    medians, the load average before and after."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ)
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    load0 = os.getloadavg()[0]
    procs = {}
    for kind in ("ours", "hj"):
        cmd = [sys.executable, "-c", _SERVE, root, kind, str(ndim), str(n), scheme, dtype]
        procs[kind] = subprocess.Popen(cmd,
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        line = procs[kind].stdout.readline().strip()
        if line != "ready":
            raise RuntimeError(f"{kind} worker failed for {n}^{ndim} {scheme}")
    times = {"ours": [], "hj": []}
    for _ in range(repeat):
        for kind, proc in procs.items():
            proc.stdin.write("run\n")
            proc.stdin.flush()
            times[kind].append(json.loads(proc.stdout.readline()))
    details = {}
    for kind, proc in procs.items():
        proc.stdin.write("finish\n")
        proc.stdin.flush()
        details[kind] = json.loads(proc.stdout.readline())
        proc.stdin.close()
        proc.wait()
    med = {k: statistics.median(t["wall"] for t in v) for k, v in times.items()}
    steps = details["ours"]["steps"]
    stages = {"first": 1, "eno2": 2}.get(scheme, 3)
    node_stages = details["ours"]["nodes"] * steps * stages
    return {
        "grid": f"{n}^{ndim}", "scheme": scheme, "dtype": dtype, "steps": steps, "repeat": repeat,
        "hj_s": round(med["hj"], 4), "ours_s": round(med["ours"], 4),
        "hj_min_s": round(min(t["wall"] for t in times["hj"]), 4),
        "ours_min_s": round(min(t["wall"] for t in times["ours"]), 4),
        "ours_cpu_s": round(statistics.median(t["cpu"] for t in times["ours"]), 4),
        "ratio": round(med["hj"] / med["ours"], 2),
        "node_stages_per_s": float(f"{node_stages / med['ours']:.4g}"),
        "gflops": round(node_stages * flops_per_node_stage(scheme, ndim) / med["ours"] / 1e9, 1),
        "gbytes_s": round(node_stages * bytes_per_node_stage(ndim, np.dtype(dtype).itemsize) / med["ours"]
                          / 1e9, 1),
        "error_ours": details["ours"]["max_error"], "error_hj": details["hj"]["max_error"],
        "inside_ours": details["ours"]["inside"], "inside_hj": details["hj"]["inside"],
        "loadavg": [round(load0, 2), round(os.getloadavg()[0], 2)],
    }


GOALS = {("201^2", "weno5"): 8.0, ("61^3", "weno5"): 10.0, ("201^2", "first"): 15.0, ("61^3", "first"): 15.0}


def vs_hj(cases, schemes, dtype, repeat) -> int:
    """The side-by-side comparison (``--vs-hj``): one JSON line per case, then the summary with the ratios,
    the goals of issue 21 and how far each case is from the machine's limits."""
    limits = machine_limits()
    print(json.dumps({"machine_limits": limits, "cpus": os.cpu_count(), "loadavg": os.getloadavg()}),
          flush=True)
    rows = []
    for ndim, n in cases:
        for scheme in schemes:
            row = alternate(ndim, n, scheme, dtype, repeat)
            peak = limits["fma_gflops_2t"]
            bw = limits.get(f"triad_gbytes_1t_{n ** ndim}")
            row["pct_of_fma_peak_2t"] = round(100 * row["gflops"] / peak, 1)
            if bw:
                row["pct_of_triad_bandwidth_1t"] = round(100 * row["gbytes_s"] / bw, 1)
            goal = GOALS.get((row["grid"], scheme))
            if goal:
                row["goal"] = goal
                row["goal_met"] = row["ratio"] >= goal
            print(json.dumps(row), flush=True)
            rows.append(row)
    summary = {f"{r['grid']} {r['scheme']}": {"hj_s": r["hj_s"], "ours_s": r["ours_s"], "ratio": r["ratio"],
                                              "goal": r.get("goal"), "met": r.get("goal_met")} for r in rows}
    print(json.dumps({"summary": summary, "loadavg": os.getloadavg()}), flush=True)
    return 0


# --------------------------------------------------------------------------------------------- driver
def _subprocess(kind, ndim, n, scheme, dtype, repeat):
    cmd = [sys.executable, __file__, "--_worker", kind, str(ndim), str(n), scheme, dtype, str(repeat)]
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"{kind} {ndim}-D {n} {scheme} failed:\n{out.stderr[-4000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _parse_case(text):
    n, _, d = text.partition("^")
    return int(d or 2), int(n)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vs-hj", action="store_true", help="also run hj_reachability 0.7.0 and print ratios")
    p.add_argument("--case", action="append", help="grid as N^d, e.g. 201^2, 61^3, 101^3 (repeatable)")
    p.add_argument("--schemes", default="weno5,first")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument("--repeat", type=int, default=5, help="timed runs per solver (alternating with --vs-hj)")
    p.add_argument("--per-node", action="store_true", help="time per-node vs constant box disturbances")
    p.add_argument("--_worker", nargs=6, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.per_node:
        for ndim, n in [_parse_case(c) for c in (args.case or ["201^2", "61^3"])]:
            for scheme in args.schemes.split(","):
                for row in run_per_node(ndim, n, scheme, args.dtype, args.repeat):
                    print(json.dumps(row), flush=True)
        return 0
    if args._worker:
        kind, ndim, n, scheme, dtype, repeat = args._worker
        print(json.dumps(run_ours(int(ndim), int(n), scheme, dtype, int(repeat))))
        return 0
    cases = [_parse_case(c) for c in (args.case or ["201^2", "61^3"])]
    if args.vs_hj:
        return vs_hj(cases, args.schemes.split(","), args.dtype, max(args.repeat, 1))
    for ndim, n in cases:
        for scheme in args.schemes.split(","):
            ours = _subprocess("ours", ndim, n, scheme, args.dtype, args.repeat)
            print(json.dumps(ours), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
