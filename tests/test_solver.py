"""brt / frt: duality, monotonicity, sampled trajectories, save times, backends, bad input."""

import os

import numpy as np
import pytest

from verifier import DisturbanceBall, DisturbanceBox, Grid, ReachResult, SolverSettings, brt, frt
from verifier.levelset.solver import GridTooLargeError, NonFiniteValueError

GRID = Grid.from_bounds((-3.0, -3.0), (3.0, 3.0), (61, 61))


def swirl(s):
    """A non-symmetric, nonlinear field: drift to the right, a swirl and a y-dependent push."""
    x, y = s[:, 0], s[:, 1]
    return np.stack([0.8 + 0.3 * np.sin(y), 0.6 * x - 0.2 * y + 0.1 * x * x], axis=1)


def disc(c, r):
    c = np.asarray(c, dtype=float)
    return lambda s: np.linalg.norm(s - c, axis=1) - r


def test_result_fields_and_step_count():
    res = brt(GRID, swirl, disc((1, 0), 0.5), 0.5, disturbance=(0.1, 0.05),
              solver=SolverSettings(scheme="weno5"))
    assert isinstance(res, ReachResult)
    assert res.values.shape == GRID.shape and res.values.dtype == np.float32
    assert res.times[0] == 0.0 and res.times[-1] == 0.5 and len(res.times) == res.steps + 1
    assert np.all(np.diff(res.times) <= res.dt * (1 + 1e-12))
    f = swirl(GRID.points.reshape(-1, 2))
    alpha = np.abs(f) + [0.1, 0.05]
    assert res.dt == pytest.approx(0.75 / np.max(alpha[:, 0] / 0.1 + alpha[:, 1] / 0.1))
    assert res.steps == int(np.ceil(0.5 / res.dt))
    assert res.tube.sum() > 0 and res.saved == {}


def test_array_and_callable_inputs_agree():
    f = swirl(GRID.points.reshape(-1, 2)).reshape(61, 61, 2)
    l0 = disc((1, 0), 0.5)(GRID.points.reshape(-1, 2)).reshape(61, 61)
    a = brt(GRID, f, l0, 0.3, disturbance=0.1, solver=SolverSettings(dtype="float64"))
    b = brt(GRID, swirl, disc((1, 0), 0.5), 0.3, disturbance=DisturbanceBox(0.1),
            solver=SolverSettings(dtype="float64"))
    np.testing.assert_array_equal(a.values, b.values)


def test_frt_is_brt_of_reversed_field():
    a = frt(GRID, swirl, disc((-1, 0), 0.4), 0.6, disturbance=0.05, solver=SolverSettings(dtype="float64"))
    b = brt(GRID, lambda s: -swirl(s), disc((-1, 0), 0.4), 0.6, disturbance=0.05,
            solver=SolverSettings(dtype="float64"))
    np.testing.assert_array_equal(a.values, b.values)
    assert a.kind == "frt"


def test_tube_contains_target_and_grows_with_horizon():
    target = disc((0.5, 0.5), 0.4)
    res = brt(GRID, swirl, target, 1.0, disturbance=0.05, save_times=[0.25, 0.5],
              solver=SolverSettings(dtype="float64"))
    l0 = target(GRID.points.reshape(-1, 2)).reshape(GRID.shape)
    assert np.all(res.values <= l0 + 1e-12)  # V never increases: the target stays in the tube
    v25, v50 = res.saved[0.25], res.saved[0.5]
    assert np.all(res.values <= v50 + 1e-12) and np.all(v50 <= v25 + 1e-12)
    assert res.tube.sum() > (v50 <= 0).sum() > (v25 <= 0).sum() > (l0 <= 0).sum()
    assert 0.25 in res.times and 0.5 in res.times
    # a separate, shorter solve gives a sub-tube too
    short = brt(GRID, swirl, target, 0.5, disturbance=0.05, solver=SolverSettings(dtype="float64"))
    assert not np.any(short.tube & ~res.tube)


@pytest.mark.expensive
def test_larger_disturbance_never_shrinks_the_tube():
    tubes = [
        brt(GRID, swirl, disc((0.5, 0.5), 0.4), 0.8, disturbance=d,
            solver=SolverSettings(dtype="float64")).tube
        for d in (0.0, 0.1, 0.3)
    ]
    for small, big in zip(tubes[:-1], tubes[1:], strict=True):
        assert not np.any(small & ~big) and big.sum() > small.sum()
    ball = brt(GRID, swirl, disc((0.5, 0.5), 0.4), 0.8, disturbance=DisturbanceBall(0.1),
               solver=SolverSettings(dtype="float64")).tube
    boxed = brt(GRID, swirl, disc((0.5, 0.5), 0.4), 0.8, disturbance=DisturbanceBox(0.1),
                solver=SolverSettings(dtype="float64")).tube
    # the ball lies inside the box of the same radius
    assert not np.any(tubes[0] & ~ball) and not np.any(ball & ~boxed)


def test_frt_brt_duality_on_non_symmetric_field():
    """FRT(A) meets B iff BRT(B) meets A (decided away from the resolution limit)."""
    horizon, delta = 1.0, 0.05
    grid = Grid.from_bounds((-3.0, -3.0), (3.0, 3.0), (41, 41))
    a_set = disc((-1.5, -0.5), 0.35)
    pts = grid.points.reshape(-1, 2)
    la = a_set(pts).reshape(grid.shape)
    fw = frt(grid, swirl, a_set, horizon, disturbance=delta).values
    decided, hits = 0, 0
    for cx in np.linspace(-1.8, 0.6, 5):
        for cy in np.linspace(-2.2, 0.6, 5):
            b_set = disc((cx, cy), 0.3)
            lb = b_set(pts).reshape(grid.shape)
            bw = brt(grid, swirl, b_set, horizon, disturbance=delta).values
            m_frt = np.min(np.maximum(fw, lb))  # <= 0 iff FRT(A) meets B on the grid
            m_brt = np.min(np.maximum(bw, la))
            if min(abs(m_frt), abs(m_brt)) > grid.spacing[0]:
                decided += 1
                hits += m_frt <= 0
                assert (m_frt <= 0) == (m_brt <= 0), (cx, cy, m_frt, m_brt)
    assert decided >= 12 and 0 < hits < decided, (decided, hits)


def test_sampled_disturbed_trajectories_stay_in_frt():
    horizon, delta = 1.0, np.array([0.1, 0.05])
    start = disc((-1.0, -0.5), 0.3)
    res = frt(GRID, swirl, start, horizon, disturbance=delta, solver=SolverSettings(scheme="weno5",
              dtype="float64"))
    rng = np.random.default_rng(1)
    ang, rad = rng.uniform(0, 2 * np.pi, 300), 0.3 * np.sqrt(rng.uniform(0, 1, 300))
    s = np.stack([-1.0 + rad * np.cos(ang), -0.5 + rad * np.sin(ang)], axis=1)
    dt, steps = 0.005, int(horizon / 0.005)
    corner = rng.choice([-1.0, 1.0], size=s.shape)
    visited = [s.copy()]
    for k in range(steps):
        if k % 20 == 0:  # switch to a fresh random corner of the box
            flip = rng.random(s.shape) < 0.5
            corner = np.where(flip, -corner, corner)
        e = corner * delta
        k1 = swirl(s) + e
        k2 = swirl(s + 0.5 * dt * k1) + e
        s = s + dt * k2
        visited.append(s.copy())
    visited = np.concatenate(visited)
    idx = GRID.nearest_index(visited)
    padded = np.pad(res.values, 1, constant_values=np.inf)
    # min of the FRT values over the 3x3 block of nodes around the nearest node: allows one grid cell
    block = np.min(
        [padded[idx[:, 0] + 1 + i, idx[:, 1] + 1 + j] for i in (-1, 0, 1) for j in (-1, 0, 1)], axis=0
    )
    assert np.all(block <= 0), int(np.sum(block > 0))


@pytest.mark.expensive
@pytest.mark.parametrize("scheme", ["first", "eno2", "weno3", "weno5"])
def test_torch_backend_matches_numba(scheme):
    cpu = SolverSettings(scheme=scheme, dtype="float64")
    torch = cpu.replace(backend="torch")
    a = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.4, DisturbanceBall(0.1), solver=cpu)
    b = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.4, DisturbanceBall(0.1), solver=torch)
    assert b.backend == "torch" and a.steps == b.steps
    np.testing.assert_allclose(a.values, b.values, atol=1e-12)
    g3 = Grid.from_bounds((-2, -2, -2), (2, 2, 2), (13, 11, 9))
    c = brt(g3, f3, disc((0.5, 0, 0), 0.8), 0.5, (0.1, 0.0, 0.05), solver=cpu)
    d = brt(g3, f3, disc((0.5, 0, 0), 0.8), 0.5, (0.1, 0.0, 0.05), solver=torch)
    np.testing.assert_allclose(c.values, d.values, atol=1e-12)


G3 = Grid.from_bounds((-2, -2, -2), (2, 2, 2), (23, 21, 19))


def f3(s):
    return np.stack([1 - 0.5 * s[:, 1], 0.3 * s[:, 0], -0.4 * s[:, 2]], axis=1)


@pytest.mark.expensive
@pytest.mark.parametrize("scheme", ["first", "eno2", "weno3", "weno5"])
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_parallel_stages_bitwise_equal_serial(scheme, dtype):
    numba = pytest.importorskip("numba")
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread")
    serial = SolverSettings(scheme=scheme, dtype=dtype, threads=1)
    parallel = serial.replace(threads=2)
    kw = dict(disturbance=(0.1, 0.05), save_times=[0.2])
    one = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.5, solver=serial, **kw)
    two = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.5, solver=parallel, **kw)
    assert np.array_equal(one.values, two.values)
    assert np.array_equal(one.saved[0.2], two.saved[0.2])
    a = brt(G3, f3, disc((0.5, 0, 0), 0.8), 0.5, DisturbanceBall(0.1), solver=serial)
    b = brt(G3, f3, disc((0.5, 0, 0), 0.8), 0.5, DisturbanceBall(0.1), solver=parallel)
    assert np.array_equal(a.values, b.values)


G3P = Grid.from_bounds((-2, -2, -np.pi), (2, 2, np.pi), (17, 15, 24), periodic_dims=(2,))


@pytest.mark.expensive
@pytest.mark.parametrize("threads", [2, 3])
def test_thread_counts_give_identical_values_per_node_and_periodic(threads):
    """Issue 21: the values do not depend on the thread count (1, 2, 3: other row chunks) for a per-node box
    on a 3-D grid with a periodic axis and a constant box in 2-D, in every scheme."""
    numba = pytest.importorskip("numba")
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba has one thread")
    pts = G3P.points
    node = np.stack([0.05 + 0.05 * np.abs(pts[..., 0]), np.full(G3P.shape, 0.02), 0.03 + 0 * pts[..., 2]], -1)
    target = disc((0.5, 0, 0), 0.8)
    for scheme in ("first", "weno5"):
        a = brt(G3P, f3, target, 0.4, disturbance=node, solver=SolverSettings(scheme=scheme, threads=1))
        b = brt(G3P, f3, target, 0.4, disturbance=node, solver=SolverSettings(scheme=scheme, threads=threads))
        assert np.array_equal(a.values, b.values), scheme
        c = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.5, disturbance=(0.1, 0.05),
                solver=SolverSettings(scheme=scheme, threads=1))
        d = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.5, disturbance=(0.1, 0.05),
                solver=SolverSettings(scheme=scheme, threads=threads))
        assert np.array_equal(c.values, d.values), scheme


@pytest.mark.expensive
@pytest.mark.parametrize(("grid", "field", "target", "dist", "scheme"), [
    (GRID, swirl, disc((0.5, 0.0), 0.6), (0.1, 0.05), "weno5"),
    (GRID, swirl, disc((0.5, 0.0), 0.6), DisturbanceBall(0.1), "eno2"),
    (G3P, f3, disc((0.5, 0, 0), 0.8), DisturbanceBall(0.1), "first"),
    (G3, f3, disc((0.5, 0, 0), 0.8), (0.1, 0.0, 0.05), "weno3"),
], ids=["2d-box-weno5", "2d-ball-eno2", "3d-periodic-ball-first", "3d-box-weno3"])
def test_fused_kernels_equal_the_per_axis_kernels(monkeypatch, grid, field, target, dist, scheme):
    """Issue 21: the fused 2-D/3-D kernels (all axes of a node in one pass, or one loop per axis without the
    row buffers' extra passes) give bitwise the values of the per-axis kernels that serve every dimension."""
    import verifier.levelset._numba_kernels as kern

    fused = brt(grid, field, target, 0.4, disturbance=dist, save_times=[0.2],
                solver=SolverSettings(scheme=scheme, threads=1))
    monkeypatch.setattr(kern, "FUSED_DIMS", ())
    generic = brt(grid, field, target, 0.4, disturbance=dist, save_times=[0.2],
                  solver=SolverSettings(scheme=scheme, threads=1))
    assert any(key[2] == 0 for key in kern._ROWS)  # the per-axis rows ran
    assert np.array_equal(fused.values, generic.values)
    assert np.array_equal(fused.saved[0.2], generic.saved[0.2])


def test_busy_cpus_leaves_out_this_process_threads(monkeypatch):
    """A thread of this process that runs (as a parallel region's workers spin for a while after it)
    is counted by _own_running_threads and left out of busy_cpus: the load of other processes."""
    import hashlib
    import threading

    import verifier.levelset.solver as solver

    stop = threading.Event()
    data = bytes(20_000_000)

    def spin():  # hashlib releases the GIL on large inputs: this thread stays runnable
        while not stop.is_set():
            hashlib.sha256(data).digest()

    worker = threading.Thread(target=spin)
    worker.start()
    try:
        seen = max(solver._own_running_threads() for _ in range(200))
    finally:
        stop.set()
        worker.join()
    assert seen >= 2
    base = solver.busy_cpus()
    monkeypatch.setattr(solver, "_own_running_threads", lambda: 1 + 10_000)
    assert solver.busy_cpus() == 0  # never below zero
    monkeypatch.setattr(solver, "_own_running_threads", lambda: 1)
    assert solver.busy_cpus() >= 0 and base >= 0


def test_repeated_runs_identical_and_automatic_rule(monkeypatch):
    import verifier.levelset.solver as solver

    kw = dict(disturbance=(0.1, 0.05), solver=SolverSettings(scheme="weno5"), save_times=[0.2])
    runs = [brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.5, **kw) for _ in range(2)]
    assert np.array_equal(runs[0].values, runs[1].values)
    # the automatic choice: the table's node count per scheme and dimension, and a spare core
    spare, loaded = 0, os.cpu_count() or 1
    assert solver.parallel_rule((201, 201), "weno5", 2, busy=spare) == ((os.cpu_count() or 1) >= 2)
    assert not solver.parallel_rule((201, 201), "weno5", 2, busy=loaded)  # every core busy: serial
    assert not solver.parallel_rule((101, 101), "first", 2, busy=spare)  # 10,201 < 40,000 nodes
    assert not solver.parallel_rule((101, 101, 101), "weno5", 1, busy=spare)  # one thread
    assert not solver.parallel_rule((1, 20000), "weno5", 2, busy=spare)  # one row
    assert solver.parallel_rule((21, 21, 21, 21), "weno5", 4, busy=spare) == ((os.cpu_count() or 1) >= 2)
    assert solver.busy_cpus() >= 0
    # forced parallel in automatic mode, many short segments with a progress bar: still the same values
    monkeypatch.setattr(solver, "parallel_rule", lambda shape, scheme, n_threads, busy=None: n_threads > 1)
    monkeypatch.setattr(solver, "SEGMENT_WORK", 1)
    auto = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.5, progress=True, **kw)
    assert np.array_equal(runs[0].values, auto.values)
    assert np.array_equal(runs[0].saved[0.2], auto.saved[0.2])
    with pytest.raises(ValueError, match="threads"):
        brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.5, solver=SolverSettings(threads=0))


def test_interrupt_between_segments_is_a_plain_keyboard_interrupt(monkeypatch):
    import safe_nav_core.progress
    import verifier.levelset.solver as solver

    calls = []

    class Bar:  # the progress bar moves between compiled segments: interrupted at the second
        def update(self, n):
            calls.append(n)
            if len(calls) == 2:
                raise KeyboardInterrupt

        def close(self, stopped=None):
            calls.append(stopped)

    monkeypatch.setattr(solver, "SEGMENT_WORK", 1)
    monkeypatch.setattr(safe_nav_core.progress, "progress_bar", lambda *args, **kw: Bar())
    with pytest.raises(KeyboardInterrupt) as err:
        brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.5, progress=True)
    assert err.value.__context__ is None and err.value.__cause__ is None
    assert calls == [1, 1, "stopped by KeyboardInterrupt"]  # the bar says it stopped, not "done"
    import signal

    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the handler is restored


_SIGINT_SCRIPT = """
import os, signal, sys, threading, time
import numpy as np
from verifier import Grid, SolverSettings, brt
g = Grid.from_bounds((-3.0, -3.0), (3.0, 3.0), (201, 201))
f = np.stack([np.ones(g.shape), np.zeros(g.shape)], axis=-1)
l0 = np.linalg.norm(g.points, axis=-1) - 0.5
brt(g, f, l0, 0.05, solver=SolverSettings(scheme="first"))  # compiled before the timer starts
threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
try:
    brt(g, f, l0, 300.0, solver=SolverSettings(scheme="first", threads=1))
except KeyboardInterrupt as err:
    print("INTERRUPTED", repr(err.__context__), repr(err.__cause__))
    sys.exit(3)
"""


@pytest.mark.expensive
def test_sigint_during_compiled_loop_subprocess():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _SIGINT_SCRIPT], capture_output=True, text=True, timeout=300)
    assert out.returncode == 3, out.stderr[-3000:]
    assert "INTERRUPTED None None" in out.stdout
    assert "SystemError" not in out.stderr


def test_torch_float32_and_progress_and_saves(capsys):
    a = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.3, disturbance=0.1, save_times=[0.1], progress=True)
    b = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.3, disturbance=0.1, save_times=[0.1],
            solver=SolverSettings(backend="torch"))
    np.testing.assert_allclose(a.values, b.values, atol=2e-5)
    np.testing.assert_allclose(a.saved[0.1], b.saved[0.1], atol=2e-5)
    assert a.saved[0.1].shape == GRID.shape
    assert "brt weno5" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ bad input
FIELD = np.zeros((*GRID.shape, 2))
TARGET = np.ones(GRID.shape)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(field=np.zeros((61, 61, 3))), r"field has shape \(61, 61, 3\), expected"),
        (dict(field=np.zeros((2, 61, 61))), "components first"),
        (dict(field=lambda s: s[:, :1]), "field callable returned shape"),
        (dict(target=np.ones((61, 60))), "target has shape"),
        (dict(target=lambda s: s), "target callable returned shape"),
        (dict(horizon=0.0), "horizon must be finite and > 0"),
        (dict(horizon=-1.0), "horizon"),
        (dict(horizon=np.nan), "horizon"),
        (dict(disturbance=(0.1, -0.1)), "must be >= 0"),
        (dict(disturbance=-0.2), "must be >= 0"),
        (dict(disturbance=(0.1, 0.1, 0.1)), "3 half-widths but the grid has 2"),
        (dict(disturbance=DisturbanceBall(0.1).__class__.__new__(DisturbanceBall)), None),
        (dict(scheme="weno7"), "unknown scheme 'weno7'; valid schemes: first, eno2, weno3, weno5"),
        (dict(cfl=0.0), "cfl"),
        (dict(cfl=1.5), "cfl"),
        (dict(dtype="int32"), "dtype"),
        (dict(save_times=[3.0]), "save_times"),
        (dict(backend="jax"), "unknown backend"),
        (dict(device="cuda:0", backend="numba"), "CPU only"),
    ],
)
def test_bad_inputs_raise_value_error(kwargs, match):
    args = dict(grid=GRID, field=FIELD, target=TARGET, horizon=1.0)
    args.update(kwargs)
    settings = {k: args.pop(k) for k in ("scheme", "cfl", "dtype", "backend", "device") if k in args}
    if settings:  # the solver settings are checked when they are made
        with pytest.raises(ValueError, match=match):
            brt(**args, solver=SolverSettings(**settings))
        return
    if match is None:  # an un-initialised DisturbanceBall (no radius) also fails cleanly
        with pytest.raises((ValueError, AttributeError)):
            brt(**args)
        return
    with pytest.raises(ValueError, match=match):
        brt(**args)


def test_negative_ball_radius():
    with pytest.raises(ValueError, match=">= 0"):
        DisturbanceBall(-0.1)


def test_non_finite_field_and_target_say_how_many_and_where():
    f = FIELD.copy()
    f[3, 4, 1] = np.nan
    f[10, 2, 0] = np.inf
    with pytest.raises(ValueError, match=r"field contains 2 non-finite value\(s\).*\(3, 4, 1\)"):
        brt(GRID, f, TARGET, 1.0)
    t = TARGET.copy()
    t[5, 6] = np.nan
    with pytest.raises(ValueError, match=r"target contains 1 non-finite.*grid node \(5, 6\)"):
        brt(GRID, FIELD, t, 1.0)
    with pytest.raises(ValueError, match="target contains"):
        brt(GRID, FIELD, lambda s: np.where(s[:, 0] > 2.9, np.nan, 1.0), 1.0)


@pytest.mark.parametrize("row", [5, 55])
def test_nan_in_any_thread_rows_stops_every_thread_at_the_same_step(row):
    """The thread team (verifier.levelset._thread_team) stops together: a non-finite value in the rows
    of the first or of the last thread gives the same error, at the same step and node, with 1, 2 or 3
    threads (and no thread is left waiting at the barrier)."""
    t = np.ones(GRID.shape, dtype=np.float64)
    t[row, 30] = -3e38
    t[row, 31] = 3e38
    messages = set()
    for threads in (1, 2, 3):
        with pytest.raises(NonFiniteValueError) as err:
            brt(GRID, swirl, t, 1.0, solver=SolverSettings(dtype="float32", scheme="weno5", threads=threads))
        messages.add(str(err.value))
    assert len(messages) == 1, messages
    first_row = int(messages.pop().split("grid index (")[1].split(",")[0])
    assert (first_row < 21) if row < 21 else (first_row >= 42)  # in the first / the last thread's rows


def test_thread_team_starts_all_or_none(monkeypatch):
    """run_team: if a helper cannot be submitted, the helpers already submitted never call (they would
    wait at a barrier for a thread that never comes), and the error reaches the caller."""
    import verifier.levelset._thread_team as team

    calls = []

    class Pool:
        def __init__(self):
            self.n = 0
            self.threads = []

        def submit(self, fn, c):
            self.n += 1
            if self.n == 2:
                raise RuntimeError("cannot start a thread")
            import concurrent.futures
            import threading

            fut = concurrent.futures.Future()

            def run():
                fut.set_result(fn(c))

            th = threading.Thread(target=run)
            th.start()
            self.threads.append(th)
            return fut

    pool = Pool()
    monkeypatch.setattr(team, "_pool", lambda workers: pool)
    with pytest.raises(RuntimeError, match="cannot start a thread"):
        team.run_team(calls.append, 3)
    for th in pool.threads:
        th.join(timeout=10)
    assert calls == []
    assert team.run_team(lambda c: c + 10, 1) == 10
    monkeypatch.undo()
    seen = []
    assert team.run_team(lambda c: seen.append(c) or c, 3) == 0
    assert sorted(seen) == [0, 1, 2]


_FORK_AFTER_THREADS = """
import multiprocessing as mp
import numpy as np
from verifier.levelset.grid import Grid
from verifier.levelset.settings import SolverSettings
from verifier.levelset.solver import brt

g = Grid.from_bounds((-3.0, -3.0), (3.0, 3.0), (61, 61))


def solve(queue):
    target = np.hypot(g.points[..., 0] - 0.5, g.points[..., 1]) - 0.6
    res = brt(g, np.ones((61, 61, 2)), target, 0.3, disturbance=(0.1, 0.05),
              solver=SolverSettings(scheme="first", threads=2))
    queue.put(float(res.values.sum()))


if __name__ == "__main__":
    ctx = mp.get_context("fork")
    here = ctx.Queue()
    solve(here)
    expected = here.get(timeout=60)
    queue = ctx.Queue()
    child = ctx.Process(target=solve, args=(queue,))
    child.start()
    child.join(timeout=120)
    if child.is_alive():
        child.kill()
        raise SystemExit("the forked child's solve did not finish")
    assert child.exitcode == 0, child.exitcode
    assert queue.get(timeout=10) == expected
    print("ok")
"""


@pytest.mark.expensive
def test_a_forked_child_solves_in_threads_after_its_parent_did(tmp_path):
    """The thread team's pool is forgotten in a forked child (its threads are not there): a child forked
    after the parent solved in two threads solves in two threads too, with the parent's values, instead
    of waiting for ever at the barrier. (In a fresh interpreter: this test process has JAX's threads.)"""
    import multiprocessing as mp
    import subprocess
    import sys

    if "fork" not in mp.get_all_start_methods():
        pytest.skip("no fork on this platform")
    script = tmp_path / "fork_after_threads.py"
    script.write_text(_FORK_AFTER_THREADS)
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")


def test_a_system_without_sched_yield_solves_in_one_thread(monkeypatch):
    """Where libc has no sched_yield the team is unavailable: the solver runs one thread, with the same
    values, and the time loop gets a valid no-op in its place (a zero address was refused)."""
    import verifier.levelset._thread_team as team

    kw = dict(disturbance=(0.1, 0.05), solver=SolverSettings(scheme="first", threads=2))
    expected = brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.3, **kw).values
    monkeypatch.setattr(team, "_YIELD_ADDRESS", 0)
    assert not team.available()
    assert team.YIELD.__wrapper_address__() > 0
    assert np.array_equal(brt(GRID, swirl, disc((0.5, 0.0), 0.6), 0.3, **kw).values, expected)


def test_grid_too_large_is_refused_before_allocating():
    huge = Grid.from_bounds((-1,) * 3, (1,) * 3, (20000,) * 3)
    with pytest.raises(GridTooLargeError, match=r"would need about .* TiB .* available") as err:
        brt(huge, lambda s: -s, lambda s: np.linalg.norm(s, axis=1) - 0.5, 1.0)
    assert isinstance(err.value, ValueError)


def test_nan_during_solve_names_time_and_index():
    # finite float32 inputs whose differences overflow: Inf/NaN appear in the first step
    t = np.ones(GRID.shape, dtype=np.float64)
    t[30, 30] = -3e38
    t[30, 31] = 3e38
    with pytest.raises(NonFiniteValueError, match=r"time t = -[0-9.e-]+ .*step 1.*grid index \(\d+, \d+\)"):
        brt(GRID, swirl, t, 1.0, solver=SolverSettings(dtype="float32"))
    with pytest.raises(FloatingPointError):
        brt(GRID, swirl, t, 1.0, solver=SolverSettings(dtype="float32", backend="torch"))
