"""The kernels' on-disk cache follows every kernel source file, not only _numba_kernels.py.

In a temporary copy of the verifier package (own __pycache__, own NUMBA_CACHE_DIR), a fresh subprocess
solves a small first-order problem; then the first-order scheme's formula is changed (p = D -> p = D / 2)
and a fresh subprocess solves again: the values must change (numba's own cache=True would have reloaded
the stale machine code, since _numba_kernels.py did not change). A third run without an edit loads from
the cache and reproduces the second.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import verifier

_SCRIPT = """
import json, sys
import numpy as np
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.levelset.solver import brt
import verifier.levelset._numba_kernels as k
assert k.__file__.startswith(sys.argv[1]), k.__file__
g = Grid.from_bounds((-2.0,), (2.0,), (41,))
res = brt(g, np.ones((41, 1)), np.abs(g.points[:, 0]) - 0.5, 0.5,
          solver=SolverSettings(scheme="first", dtype="float64", threads=1))
print(json.dumps([float(x) for x in res.values]))
"""


def _copy_package(tmp: Path) -> Path:
    src = Path(verifier.__file__).resolve().parent
    dst = tmp / "verifier"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.nbi", "*.nbc"))
    # a minimal package __init__: the kernels need only grid, solver and their formula modules
    (dst / "__init__.py").write_text('"""Temporary copy of the verifier package for the cache test."""\n')
    # and the shared core the solver imports (the memory rule, progress bars)
    shutil.copytree(src.parent / "safe_nav_core", tmp / "safe_nav_core",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def _solve(tmp: Path) -> list:
    env = dict(os.environ, PYTHONPATH=str(tmp), NUMBA_CACHE_DIR=str(tmp / "numba_cache"))
    out = subprocess.run([sys.executable, "-c", _SCRIPT, str(tmp)], capture_output=True, text=True, env=env,
                         cwd=tmp, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.expensive
def test_editing_a_scheme_file_recompiles_the_kernels(tmp_path):
    pkg = _copy_package(tmp_path) / "levelset"
    before = _solve(tmp_path)
    assert list((tmp_path / "numba_cache").rglob("*_run*.nbi")), "nothing was cached"
    scheme = pkg / "schemes" / "first.py"
    text = scheme.read_text()
    assert "    return v1\n" in text
    scheme.write_text(text.replace("    return v1\n", "    return v1 * 0.5\n"))
    after = _solve(tmp_path)
    assert after != before  # half the upwind slope: a different tube
    again = _solve(tmp_path)
    assert again == after


def test_source_hash_covers_every_kernel_source(tmp_path):
    from verifier.levelset._numba_cache import kernel_source_hash

    pkg = _copy_package(tmp_path) / "levelset"
    base = kernel_source_hash(pkg)
    for rel in ("schemes/weno5.py", "boundary.py", "hamiltonian.py", "_numba_compat.py", "_numba_kernels.py",
                "_thread_team.py"):
        path = pkg / rel
        text = path.read_text()
        path.write_text(text + "\n# edit\n")
        assert kernel_source_hash(pkg) != base, rel
        path.write_text(text)
        assert kernel_source_hash(pkg) == base
    (pkg / "grid.py").write_text((pkg / "grid.py").read_text() + "\n# not a kernel source\n")
    assert kernel_source_hash(pkg) == base


_ONLY_WHAT_IS_USED = """
import json
import numpy as np
from numba.core import event
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.levelset.solver import brt
import verifier.levelset._numba_kernels as k

compiled = []


class _Count(event.Listener):
    def on_start(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__qualname__)

    def on_end(self, ev):
        pass


event.register("numba:compile", _Count())
g = Grid.from_bounds((-2.0, -2.0), (2.0, 2.0), (21, 21))
brt(g, np.ones((21, 21, 2)), np.abs(g.points[..., 0]) - 0.5, 0.5,
    solver=SolverSettings(scheme="first", dtype="float32", threads=1))
serial = list(compiled)
brt(g, np.ones((21, 21, 2)), np.abs(g.points[..., 0]) - 0.5, 0.5,
    solver=SolverSettings(scheme="first", dtype="float32", threads=2))
parallel = list(compiled)
brt(g, np.ones((21, 21, 2)), np.abs(g.points[..., 0]) - 0.5, 0.5,
    solver=SolverSettings(scheme="weno5", dtype="float32", threads=1))
runs = {"time_loop": len(k._TIME_LOOP.overloads)}
rows = {str(key): len(fn.overloads) for key, fn in k._ROWS.items()}
print(json.dumps({"runs": runs, "rows": rows, "serial": serial, "parallel": parallel,
                  "compiled": compiled}))
"""


def _kernels(names):
    return sorted(n for n in names if "_make_" in n or n == "_run")


@pytest.mark.expensive
def test_a_solve_compiles_only_the_kernel_it_uses(tmp_path):
    """A serial float32 first-order 2-D solve compiles the time loop and the rows kernel of its scheme,
    for float32 only (no other scheme, variant, dimension or dtype, no helper compiled on its own). A
    solve of the same problem in two threads then compiles nothing (the threads run the same time loop),
    and a solve with another scheme only that scheme's rows: the time loop calls the rows through their
    address, so it serves every scheme."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    out = subprocess.run([sys.executable, "-c", _ONLY_WHAT_IS_USED], capture_output=True, text=True, env=env,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert _kernels(res["serial"]) == ["_make_fused_rows.<locals>.rows", "_run"], res["serial"]
    assert len(res["serial"]) <= 8, res["serial"]  # the kernels and a few numba-internal helpers
    assert res["parallel"] == res["serial"], res["compiled"]
    assert _kernels(res["compiled"][len(res["parallel"]):]) == ["_make_fused_rows.<locals>.rows"]
    assert res["runs"] == {"time_loop": 1}
    # key (scheme id, variant, dimension): first order (0) and WENO5 (3), one box, 2-D
    assert res["rows"] == {"(0, 0, 2)": 1, "(3, 0, 2)": 1}


_EDIT_WHILE_RUNNING = """
import json, sys
from pathlib import Path
import numpy as np
import verifier.levelset._numba_kernels as k  # the kernels as they are now
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.levelset.solver import brt
scheme = Path(sys.argv[1]) / "verifier" / "levelset" / "schemes" / "first.py"
text = scheme.read_text()
scheme.write_text(text.replace("    return v1\\n", "    return v1 * 0.5\\n"))  # edited while this runs
g = Grid.from_bounds((-2.0,), (2.0,), (41,))
res = brt(g, np.ones((41, 1)), np.abs(g.points[:, 0]) - 0.5, 0.5,
          solver=SolverSettings(scheme="first", dtype="float64", threads=1))
print(json.dumps([float(x) for x in res.values]))
"""


@pytest.mark.expensive
def test_an_edit_while_a_process_runs_never_leaves_stale_machine_code(tmp_path):
    """A process compiles the kernels it loaded, after their file was edited: its cache entry must carry
    the stamp of the code it compiled, so the next process (the edited code) recompiles instead of loading
    the old machine code under the new sources' name."""
    _copy_package(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(tmp_path), NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    out = subprocess.run([sys.executable, "-c", _EDIT_WHILE_RUNNING, str(tmp_path)], capture_output=True,
                         text=True, env=env, cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    old = json.loads(out.stdout.strip().splitlines()[-1])  # the unedited formula, compiled after the edit
    edited = _solve(tmp_path)  # a fresh process: the edited formula
    assert edited != old
    shutil.rmtree(tmp_path / "numba_cache")
    assert _solve(tmp_path) == edited  # what the edited code computes without any cache


_PER_NODE = """
import sys
import numpy as np
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.levelset.solver import brt
import verifier.levelset._numba_kernels as k
assert k.__file__.startswith(sys.argv[1]), k.__file__
g = Grid.from_bounds((-2.0, -2.0), (2.0, 2.0), (41, 41))
x, y = g.points[..., 0], g.points[..., 1]
field = np.stack([-y + 0.3, x], -1)
node = np.stack([0.02 + 0.03 * np.abs(x), 0.01 + 0.02 * np.abs(y)], -1)  # a local bound: per-node box
res = brt(g, field, np.hypot(x - 0.5, y) - 0.6, 0.6, disturbance=node,
          solver=SolverSettings(scheme=sys.argv[2], dtype="float32", threads=1))
print(res.values.tobytes().hex())
"""


@pytest.mark.expensive
def test_a_cached_kernel_gives_bitwise_the_values_of_a_freshly_compiled_one(tmp_path):
    """Issue 20: a freshly compiled kernel and the same kernel loaded from the on-disk cache give the same
    values to the bit (the previous kernels differed by about 1e-7 for a float32 per-node box), for the
    local bound's variant in the fused (WENO5) and per-axis-fused (first order) column loops."""
    _copy_package(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(tmp_path), NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    for scheme in ("weno5", "first"):
        got = []
        for _ in range(2):  # the first compiles and writes the cache, the second loads it
            out = subprocess.run([sys.executable, "-c", _PER_NODE, str(tmp_path), scheme],
                                 capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
            assert out.returncode == 0, out.stderr[-3000:]
            got.append(out.stdout.strip().splitlines()[-1])
        assert any((tmp_path / "numba_cache").rglob("*.nbc")), "nothing was cached"
        assert got[0] == got[1], scheme
