"""Air3D (hj_reachability's quickstart): our control-stack BRT against hj_reachability 0.7.0.

Two Dubins cars in relative coordinates s = (x, y, psi) of the pursuer in the evader's frame; the evader
(speed v_e = 5, turn rate u in [-1, 1]) steers to avoid capture, the pursuer (speed v_p = 5, turn rate
d in [-1, 1]) to capture:

    dx/dt   = -v_e + v_p cos(psi) + u y
    dy/dt   =        v_p sin(psi) - u x
    dpsi/dt =                     - u     + d

i.e. ds/dt = f(s) + G_u(s) u + G_d d with f = (-v_e + v_p cos psi, v_p sin psi, 0), G_u = (y, -x, -1) and
G_d = (0, 0, 1). Capture set C = {|(x, y)| <= 5}, l(s) = |(x, y)| - 5. The BRT of C over T = 2.8:

    H(s, p) = max_{|u| <= 1} min_{|d| <= 1} p . (f + G_u u + G_d d) = p . f + |p . G_u| - |p_psi|.

The control enters linearly, so its maximum is at u = +1 or u = -1: two candidate fields F_+- = f +- G_u
and control="max" give max_k p . F_k = p . f + |p . G_u| exactly. The pursuer's term d p_psi only
involves psi, so it is the constant box disturbance delta = (0, 0, 1) (the "disturbance helps reach C"
sign of the BRT, min_d d p_psi = -|p_psi|): no new disturbance type is needed. The LF rates agree with
hj_reachability's: alpha_x = max_k |F_k,x| = |f_x| + |y|, alpha_y = |f_y| + |x|, alpha_psi = 1 + 1.

Grid (51, 40, 50) on [-6, 20] x [-10, 10] x [0, 2 pi), periodic in psi (hi excluded); WENO5 + TVD-RK3,
CFL 0.75, float32 (hj_reachability's default precision), hj_reachability's "very_high" preset with its
backwards_reachable_tube postprocessor.

Compared: tube nodes (V <= 0) of each, sign agreement on all nodes and outside a 2-cell band around hj's
zero level (nodes with a sign change within 2 cells in every axis, wrapping in psi), max |V_ours - V_hj|,
and wall and CPU times (best of --repeat after a warm-up run that compiles) in the same process, the two
solvers alternating. Prints a JSON line and a Markdown table.

    python benchmarks/air3d.py [--repeat 3] [--threads N]

Measured (2 shared cores, Intel Xeon Sapphire Rapids VM, load average 6-8 from other jobs, float32,
`python benchmarks/air3d.py --repeat 3`, our automatic mode = one thread at this size):

    ours 3.05 s wall / 2.70 s CPU, hj_reachability 0.7.0 10.71 s wall / 10.34 s CPU: 3.5x (3.8x in CPU);
    364 steps; tube 26460 nodes both; sign agreement 100 % on all 102000 nodes (28120 in hj's 2-cell band);
    max |V_ours - V_hj| = 3.4e-3. Another run (load about 10): 3.36 s vs 11.40 s (3.4x).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

V_E, V_P, U_MAX, D_MAX = 5.0, 5.0, 1.0, 1.0
LO, HI, SHAPE, T, R = (-6.0, -10.0, 0.0), (20.0, 10.0, 2 * np.pi), (51, 40, 50), 2.8, 5.0


def air3d_problem():
    """(grid, fields (2, *shape, 3), disturbance half-widths (3,), target (shape)) of Air3D."""
    from verifier import Grid

    grid = Grid.from_bounds(LO, HI, SHAPE, periodic_dims=2)
    x, y, psi = (grid.points[..., i] for i in range(3))
    drift = np.stack([-V_E + V_P * np.cos(psi), V_P * np.sin(psi), np.zeros(grid.shape)], axis=-1)
    g_u = np.stack([y, -x, -np.ones(grid.shape)], axis=-1)
    fields = np.stack([drift + U_MAX * g_u, drift - U_MAX * g_u])
    target = np.hypot(x, y) - R
    return grid, fields, np.array([0.0, 0.0, D_MAX]), target


def solve_ours(dtype="float32", threads=None):
    from verifier import SolverSettings, brt

    grid, fields, delta, target = air3d_problem()
    return brt(grid, fields, target, T, disturbance=delta, control="max",
               solver=SolverSettings(scheme="weno5", dtype=dtype, threads=threads))


def hj_solver(dtype="float32"):
    """A function () -> V_hj(s, -T) (NumPy) for hj_reachability's quickstart Air3D problem."""
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")
    import hj_reachability as hj
    import jax.numpy as jnp

    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(np.array(LO), np.array(HI)), SHAPE, periodic_dims=2
    )
    values = jnp.linalg.norm(grid.states[..., :2], axis=-1) - R
    settings = hj.SolverSettings.with_accuracy("very_high",
                                               hamiltonian_postprocessor=hj.solver.backwards_reachable_tube)
    dyn = hj.systems.Air3d(evader_speed=V_E, pursuer_speed=V_P, evader_max_turn_rate=U_MAX,
                           pursuer_max_turn_rate=D_MAX)

    def solve():
        out = hj.step(settings, dyn, grid, 0.0, values, -T, progress_bar=False)
        return np.asarray(out.block_until_ready())

    return solve


def near_zero_level(values: np.ndarray, cells: int = 2, periodic=(False, False, True)) -> np.ndarray:
    """Nodes with a sign change (V <= 0 vs V > 0) within ``cells`` nodes along every axis combination
    (a (2 cells + 1)^n box), wrapping on the periodic axes."""
    inside = values <= 0
    lo, hi = inside.copy(), inside.copy()  # any inside / all inside over the box
    for axis, per in enumerate(periodic):
        any_in, all_in = lo.copy(), hi.copy()
        for shift in range(1, cells + 1):
            for sgn in (-1, 1):
                if per:
                    a, b = np.roll(lo, sgn * shift, axis), np.roll(hi, sgn * shift, axis)
                else:
                    a, b = _shift_edge(lo, sgn * shift, axis), _shift_edge(hi, sgn * shift, axis)
                any_in |= a
                all_in &= b
        lo, hi = any_in, all_in
    return lo & ~hi


def _shift_edge(a: np.ndarray, shift: int, axis: int) -> np.ndarray:
    """np.roll without the wrap: the vacated entries repeat the edge value."""
    n = a.shape[axis]
    idx = np.clip(np.arange(n) - shift, 0, n - 1)
    return np.take(a, idx, axis=axis)


def compare(ours: np.ndarray, theirs: np.ndarray) -> dict:
    """Tube sizes, sign agreement (all nodes, and outside hj's 2-cell band), max |difference|."""
    band = near_zero_level(theirs)
    same = (ours <= 0) == (theirs <= 0)
    return {
        "inside_ours": int((ours <= 0).sum()),
        "inside_hj": int((theirs <= 0).sum()),
        "sign_agreement": float(same.mean()),
        "sign_agreement_outside_band": float(same[~band].mean()),
        "band_nodes": int(band.sum()),
        "max_abs_diff": float(np.abs(ours.astype(np.float64) - theirs).max()),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, default=None, help="numba threads (default: automatic)")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    args = p.parse_args(argv)

    solve_hj = hj_solver(args.dtype)
    solve_hj()  # jit compilation
    ours = solve_ours(args.dtype, args.threads)  # numba compilation (or the on-disk cache)
    walls_hj, walls_ours, cpu_hj, cpu_ours = [], [], [], []
    for _ in range(args.repeat):
        t, c = time.perf_counter(), time.process_time()
        theirs = solve_hj()
        walls_hj.append(time.perf_counter() - t)
        cpu_hj.append(time.process_time() - c)
        t, c = time.perf_counter(), time.process_time()
        ours = solve_ours(args.dtype, args.threads)
        walls_ours.append(time.perf_counter() - t)
        cpu_ours.append(time.process_time() - c)
    row = {
        "grid": "x".join(map(str, SHAPE)), "dtype": args.dtype, "steps_ours": ours.steps,
        "wall_ours_s": round(min(walls_ours), 3), "wall_hj_s": round(min(walls_hj), 3),
        "cpu_ours_s": round(min(cpu_ours), 3), "cpu_hj_s": round(min(cpu_hj), 3),
        "speedup": round(min(walls_hj) / min(walls_ours), 2), **compare(ours.values, theirs),
    }
    print(json.dumps(row))
    print()
    print("| Air3D 51x40x50, t = -2.8, WENO5 + RK3 | SafeNav | hj_reachability 0.7.0 |")
    print("|---|---|---|")
    print(f"| wall time (best of {args.repeat}) | {row['wall_ours_s']:.3f} s | {row['wall_hj_s']:.3f} s |")
    print(f"| nodes in the BRT | {row['inside_ours']} | {row['inside_hj']} |")
    print(f"| sign agreement, all nodes | {100 * row['sign_agreement']:.3f} % | |")
    print(f"| sign agreement outside the 2-cell band | {100 * row['sign_agreement_outside_band']:.3f} % | |")
    print(f"| max abs V difference | {row['max_abs_diff']:.2e} | |")
    cpu = f"{row['cpu_ours_s']:.3f} s | {row['cpu_hj_s']:.3f} s"
    print(f"| CPU time, all threads (best of {args.repeat}) | {cpu} |")
    print(f"| speed-up (wall) | {row['speedup']:.1f}x | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
