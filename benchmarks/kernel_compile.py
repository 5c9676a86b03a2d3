"""Benchmark the compile time of the solver's kernels: a serial and then a parallel solve of one scheme on
a small grid, in a fresh subprocess with an empty ``NUMBA_CACHE_DIR`` per repeat.

A verify whose solves run serially and in parallel (the automatic rule follows the load,
``verifier.levelset.solver.parallel_rule``) runs one time loop either way. The first serial solve
compiles the rows kernel of its scheme and the time loop; the parallel solve after it nothing (its
threads run the same time loop, which calls the rows through their address). Prints one JSON line:
per repeat the wall and CPU seconds of the two solves, their medians, and the load average.

    python benchmarks/kernel_compile.py --scheme weno5 --ndim 2 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CHILD = r"""
import json, sys, time
import numpy as np
from benchmarks.solver import DELTA, problem
from verifier import DisturbanceBox, SolverSettings, brt

scheme, ndim = sys.argv[1], int(sys.argv[2])
grid, _, field, target, _ = problem(ndim, 41 if ndim == 2 else 13)
out = {}
for name, threads in (("serial", 1), ("parallel_after", 2)):
    t0, c0 = time.perf_counter(), time.process_time()
    brt(grid, field, target, 0.1, disturbance=DisturbanceBox(DELTA),
        solver=SolverSettings(scheme=scheme, dtype="float32", threads=threads))
    out[name] = (time.perf_counter() - t0, time.process_time() - c0)
print(json.dumps(out))
"""


def one_repeat(scheme: str, ndim: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="numba-compile-") as cache_dir:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH", "")]))
        out = subprocess.run([sys.executable, "-c", _CHILD, scheme, str(ndim)], capture_output=True,
                             text=True, env=env, cwd=ROOT, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-4000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scheme", default="weno5")
    parser.add_argument("--ndim", type=int, default=2, choices=(2, 3))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    runs = [one_repeat(args.scheme, args.ndim) for _ in range(args.repeats)]
    row: dict = {"scheme": args.scheme, "ndim": args.ndim, "repeats": args.repeats}
    for name in ("serial", "parallel_after"):
        row[f"{name}_wall_s"] = round(statistics.median(r[name][0] for r in runs), 2)
        row[f"{name}_cpu_s"] = round(statistics.median(r[name][1] for r in runs), 2)
        row[f"{name}_cpu_all"] = [round(r[name][1], 2) for r in runs]
    row["loadavg"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(row))


if __name__ == "__main__":
    main()
