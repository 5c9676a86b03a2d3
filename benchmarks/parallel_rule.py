"""Measure the serial/parallel crossover of the solver's stages per scheme and dimension (issue 21).

For every scheme, dimension and grid size, the closed-form problem of ``benchmarks/solver.py`` (box
disturbance, CFL 0.75, float32) is solved over a short horizon with ``threads=1`` and ``threads=2``,
alternating, ``--repeat`` times each; the medians of the wall times give the ratio serial / parallel (> 1:
parallel is faster). Both runs must give bitwise the same values (checked). ``--load K`` starts K busy
processes (pure Python loops) for the whole measurement: the "under load" case of the issue. Prints one
JSON line per case and, last, per (scheme, dimension) the smallest grid size from which parallel is at
least ``--margin`` faster at that size and every larger one: the tables behind ``PARALLEL_MIN_NODES`` in
the scheme modules ``verifier/levelset/schemes/*.py``.

    python benchmarks/parallel_rule.py                 # as the machine is (note the load average)
    python benchmarks/parallel_rule.py --load 2        # with two busy processes
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

SIZES = {2: (41, 61, 91, 131, 201, 301, 451), 3: (13, 17, 23, 31, 41, 61, 81)}


def _busy(stop) -> None:
    while not stop.is_set():
        sum(range(10_000))


def measure(ndim: int, n: int, scheme: str, repeat: int, horizon: float) -> dict:
    from benchmarks.solver import DELTA, problem
    from verifier import DisturbanceBox, SolverSettings, brt

    grid, _a, field, target, _exact = problem(ndim, n)
    settings = SolverSettings(scheme=scheme, cfl=0.75, dtype="float32")
    walls: dict[int, list[float]] = {1: [], 2: []}
    values = {}
    for rep in range(repeat + 1):  # round 0 warms up (compilation, page faults)
        for threads in (1, 2):
            t = time.perf_counter()
            res = brt(grid, field, target, horizon, DisturbanceBox(DELTA),
                      solver=settings.replace(threads=threads))
            if rep > 0:
                walls[threads].append(time.perf_counter() - t)
            values[threads] = res.values
    serial, parallel = statistics.median(walls[1]), statistics.median(walls[2])
    return {"ndim": ndim, "n": n, "nodes": grid.size, "scheme": scheme, "steps": res.steps,
            "serial_s": round(serial, 5), "parallel_s": round(parallel, 5),
            "serial_over_parallel": round(serial / parallel, 3),
            "bitwise_equal": bool(np.array_equal(values[1], values[2])),
            "loadavg": round(os.getloadavg()[0], 2)}


def crossover(rows: list[dict], margin: float) -> int | None:
    """Smallest node count from which every measured size has serial / parallel >= margin (None: never)."""
    rows = sorted(rows, key=lambda r: r["nodes"])
    best = None
    for r in reversed(rows):
        if r["serial_over_parallel"] >= margin:
            best = r["nodes"]
        else:
            break
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--schemes", default="first,eno2,weno3,weno5")
    p.add_argument("--dims", default="2,3")
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--horizon", type=float, default=0.2,
                   help="backward time per solve (about 55 steps at 201^2)")
    p.add_argument("--load", type=int, default=0, help="busy processes to start for the measurement")
    p.add_argument("--margin", type=float, default=1.1,
                   help="serial / parallel needed to call parallel faster")
    args = p.parse_args(argv)
    stop = mp.Event()
    busy = [mp.Process(target=_busy, args=(stop,), daemon=True) for _ in range(args.load)]
    for b in busy:
        b.start()
    table = {}
    try:
        for ndim in (int(d) for d in args.dims.split(",")):
            for scheme in args.schemes.split(","):
                rows = []
                for n in SIZES[ndim]:
                    row = measure(ndim, n, scheme, args.repeat, args.horizon)
                    row["busy_processes"] = args.load
                    print(json.dumps(row), flush=True)
                    rows.append(row)
                table[f"{scheme} {ndim}-D"] = crossover(rows, args.margin)
    finally:
        stop.set()
        for b in busy:
            b.join()
    print(json.dumps({"parallel_from_nodes": table, "margin": args.margin, "busy_processes": args.load,
                      "loadavg": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
