"""Benchmark the first verification on a fresh install: numba's kernel compilation (issue 13).

Each repeat runs, in a fresh subprocess with ``NUMBA_CACHE_DIR`` set to a new empty temporary directory,
``verify`` of a SafeLandNav-v0 go-to-goal controller (a numpy state policy, no training, no torch) on the
nominal kinematics (``training.analytic.NominalModel``) with a constant error bound, at the default 201^2
grid (WENO5 + TVD-RK3, float32), timed:

- ``cold_s``: the first call, empty numba cache (everything the call uses is compiled);
- ``warm_s``: a second call in the same process (nothing compiled, nothing loaded);
- ``cold_process_warm_cache_s``: the first call in another fresh subprocess reusing the now-filled cache
  directory (the kernels are loaded from disk, not compiled);
- ``cold_cpu_s``: the CPU time of the first call (the process's, all threads): on a loaded machine the
  wall time also counts the waits for a core, and this is about what the first call takes on a quiet one.

``compiles`` is the number of numba compilations during the first call (numba's ``numba:compile``
events, nested ones included: the kernels and every jitted function they call); ``kernel_signatures``
lists the compiled specialisations of the kernel dispatchers afterwards; ``cache_loads`` counts the
kernels the third run took from the disk cache. Prints one JSON line with the medians over ``--repeats``
and the load average. Target: ``cold_s`` under 8 s.

    python benchmarks/cold_start.py --repeats 3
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

# Run in the child: prints one JSON line.
_CHILD = r"""
import json, sys, time
t_start = time.perf_counter()
import numpy as np
from numba.core import event

compiles = []


class _Count(event.Listener):
    def on_start(self, ev):
        compiles.append(str(ev.data.get("dispatcher", "?")))

    def on_end(self, ev):
        pass


event.register("numba:compile", _Count())

from training.analytic import NominalModel
from training.envs import make_env
from verifier.verification import verify

env = make_env("SafeLandNav-v0")
model = NominalModel.for_env(env)
goal = np.asarray(env.unwrapped.geometry.goal.center, dtype=np.float64)


def policy(states):
    d = goal - np.asarray(states, dtype=np.float64)
    return np.stack([np.ones(len(d)), np.arctan2(d[:, 1], d[:, 0])], axis=-1)


bound = (0.01, 0.01)
t_import = time.perf_counter() - t_start
times, cpu = [], []
for _ in range(int(sys.argv[1])):
    t0, c0 = time.perf_counter(), time.process_time()
    report = verify(env, model, policy, bound, grid=201)
    times.append(time.perf_counter() - t0)
    cpu.append(time.process_time() - c0)
    if len(times) == 1:
        first_compiles = len(compiles)

import verifier.levelset._numba_kernels as kern
from numba.core.dispatcher import Dispatcher

# the kernel dispatchers: module-level ones (the time loop) and the rows kernels
found = [obj for obj in vars(kern).values() if isinstance(obj, Dispatcher)]
found += list(getattr(kern, "_ROWS", {}).values())
sigs, loads = {}, 0
for obj in found:
    if obj.overloads:
        name = obj.py_func.__qualname__.replace("<locals>.", "")
        key = getattr(obj.py_func, "_safenav_kernel_key", None)
        sigs[f"{name}[{key}]" if key else name] = len(obj.overloads)
        loads += sum(obj.stats.cache_hits.values())
print(json.dumps({"times": times, "cpu": cpu, "import_s": t_import, "compiles": first_compiles,
                  "compiled": sorted(set(compiles)), "kernel_signatures": sigs, "cache_loads": loads,
                  "verdict": report.verdict, "grid": list(report.grid_shape)}))
"""


def _child(cache_dir: str, calls: int) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", _CHILD, str(calls)], capture_output=True, text=True, env=env,
                         cwd=ROOT, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-4000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def one_repeat() -> dict:
    with tempfile.TemporaryDirectory(prefix="numba-cold-") as cache_dir:
        first = _child(cache_dir, 2)
        again = _child(cache_dir, 1)
    return {
        "cold_s": first["times"][0],
        "cold_cpu_s": first["cpu"][0],
        "warm_s": first["times"][1],
        "cold_process_warm_cache_s": again["times"][0],
        "import_s": first["import_s"],
        "compiles": first["compiles"],
        "compiles_warm_cache": again["compiles"],
        "cache_loads": again["cache_loads"],
        "kernel_signatures": first["kernel_signatures"],
        "compiled": first["compiled"],
        "verdict": first["verdict"],
        "grid": first["grid"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=1, help="fresh caches to time (medians reported)")
    args = parser.parse_args()
    runs = [one_repeat() for _ in range(args.repeats)]
    keys = ("cold_s", "warm_s", "cold_process_warm_cache_s", "import_s", "cold_cpu_s")
    row = {k: round(statistics.median(r[k] for r in runs), 3) for k in keys}
    row.update({f"{k}_all": [round(r[k], 3) for r in runs] for k in keys[:3]})
    last = runs[-1]
    row.update({k: last[k] for k in ("compiles", "compiles_warm_cache", "cache_loads", "kernel_signatures",
                                     "compiled", "verdict", "grid")})
    row["repeats"] = args.repeats
    row["loadavg"] = [round(x, 2) for x in os.getloadavg()]
    row["target_cold_s"] = 8.0
    print(json.dumps(row))


if __name__ == "__main__":
    main()
