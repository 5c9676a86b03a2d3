"""The verdict: how the tubes meet the sets, their resolution bands, and the two routes to "safe".

"FRT(S0) n C = {}" and "S0 n BRT(C) = {}" are one statement (same horizon, same disturbance set), and each
tube is well resolved where the other is not (design.md, section 8): a converging closed loop (every goal
seeker) contracts its FRT below any grid while its BRT, grown backwards, stays wide; a diverging one (starts
split around an obstacle) thins its BRT near the split while its FRT stays wide. So "safe" may rest on
either route, each with its own band and self-checks:

- **FRT route.** The FRT misses C; its *clearance* ``c_F = min over FRT nodes (W <= 0) of l_C`` exceeds
  ``band_F = |h|_2 + (dt^2 / 2) max |DF F|`` (the cell diagonal: every point of the FRT lies within one of
  an FRT node; the discretisation term: the continuous-time flow of ``F = f/dt`` and the executed map
  ``s + f`` part by about ``dt^2 |DF F| / 2`` per step, taken over the FRT nodes near the closest
  approach); every rollout stays in the FRT (``frt_contains_rollouts``); and S_unsafe is empty.
- **BRT route.** S_unsafe = S0 n BRT is empty and S0 keeps from the BRT by more than the BRT's own band:
  ``c_B = min of V over the nodes within a cell diagonal of S0`` (``l_0 <= |h|_2``: every point of S0 lies
  in a cell of such nodes, so the interpolated V is at least ``c_B`` on all of S0). V is the closest
  approach to C that the worst disturbance can force (metres of ``l_C``), so
  ``band_B = |h|_2 max(1, max |grad V|) + (dt^2 / 2) max |DF F|``: a cell diagonal measured on the BRT's
  value near S0 (its steepest slope there, at least that of ``l_C``), plus the same discretisation term
  over the nodes whose ``l_C`` lies within ``c_B + 2 |h|_2 + dt max |F|`` of C, where the closest approaches
  happen. Its self-checks pass: colliding starts lie outside S_safe (``brt_contains_colliding_starts``) and
  no rollout, the value-guided ones from the S0 nodes nearest the BRT included, comes closer to C than V
  allows (``brt_value_consistent``).

Either route needs "no counterexample", and the other tube must not contradict it: a resolved FRT (its
containment check passes) that meets C blocks the BRT route; the FRT route needs an empty S_unsafe anyway.
An unresolved tube (a collapsed FRT) is then a note, not a blocker. "unsafe" needs a replayable
counterexample; everything else is "inconclusive", with reasons.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from safe_nav_envs.geometry import NavGeometry
from verifier.levelset.grid import Grid

ROUTES = ("frt", "brt")


@dataclass(frozen=True)
class TubeCheck:
    """How a tube meets a set: ``margin = min_s max(tube(s), set(s))``; they meet iff margin <= 0."""

    safe: bool
    margin: float
    hit_obstacles: list[int]  # numbered from 1, as in the paper's figures


@dataclass
class Route:
    """One route to "safe": whether it ``proves`` it, its ``clearance`` and ``band`` (metres), whether its
    tube is ``resolved`` (its self-checks pass), and, when it does not prove, ``why`` (one line each)."""

    name: str
    proves: bool
    clearance: float
    band: float
    resolved: bool
    why: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def tube_check(tube: np.ndarray, geometry: NavGeometry, points: np.ndarray) -> TubeCheck:
    """Where the tube ``{tube <= 0}`` meets each inflated obstacle (``max(tube, l_Ci) <= 0``)."""
    margins = [float(np.max([tube, geometry.sdf_obstacle(points, i)], axis=0).min())
               for i in range(len(geometry.obstacles))]
    hits = [i + 1 for i, m in enumerate(margins) if m <= 0]
    return TubeCheck(safe=not hits, margin=min(margins), hit_obstacles=hits)


def clearance(tube: np.ndarray, l_c: np.ndarray) -> float:
    """``c_F = min over the tube's nodes of l_C``: how far, in metres, the tube's nodes keep from C."""
    inside = tube <= 0
    return float(l_c[inside].min()) if inside.any() else float("inf")


def discretisation_gap(grid: Grid, field: np.ndarray, near: np.ndarray, dt: float) -> float:
    """``(dt^2 / 2) max over the nodes `near` of |DF F|``, ``(DF F)_i = sum_j dF_i/ds_j F_j`` (central
    differences on the grid)."""
    if not near.any():
        return 0.0
    h = np.asarray(grid.spacing, dtype=np.float64)
    dfdf = np.zeros(field.shape)
    for j in range(grid.ndim):
        dfdf += np.gradient(field, h[j], axis=j) * field[..., j:j + 1]
    return 0.5 * dt * dt * float(np.linalg.norm(dfdf, axis=-1)[near].max())


def resolution_band(grid: Grid, field: np.ndarray, tube: np.ndarray, l_c: np.ndarray, dt: float
                    ) -> tuple[float, float]:
    """The FRT's ``band_F = |h|_2 + (dt^2 / 2) max |DF F|`` (module docstring) and that discretisation
    term, the maximum over the tube's nodes within ``c_F + 2 |h|_2 + dt max |F|`` of C."""
    diag = float(np.linalg.norm(grid.spacing))
    speed = float(np.linalg.norm(field, axis=-1).max())
    near = (tube <= 0) & (l_c <= clearance(tube, l_c) + 2 * diag + dt * speed)
    gap = discretisation_gap(grid, field, near, dt)
    return diag + gap, gap


def brt_clearance(v: np.ndarray, l_0: np.ndarray, grid: Grid) -> float:
    """``c_B = min of V over the nodes with l_0 <= |h|_2`` (module docstring)."""
    near_s0 = l_0 <= float(np.linalg.norm(grid.spacing))
    return float(v[near_s0].min()) if near_s0.any() else float("inf")


def brt_resolution_band(grid: Grid, field: np.ndarray, v: np.ndarray, l_0: np.ndarray, l_c: np.ndarray,
                        dt: float) -> tuple[float, float, float]:
    """The BRT's ``band_B`` (module docstring), its discretisation term and ``max |grad V|`` near S0."""
    h = np.asarray(grid.spacing, dtype=np.float64)
    diag = float(np.linalg.norm(h))
    near_s0 = l_0 <= diag
    grad = np.gradient(v, *h) if grid.ndim > 1 else [np.gradient(v, h[0])]
    slope = float(np.sqrt(sum(g * g for g in grad))[near_s0].max()) if near_s0.any() else 1.0
    speed = float(np.linalg.norm(field, axis=-1).max())
    c_b = brt_clearance(v, l_0, grid)
    near_c = (l_c >= 0) & (l_c <= (c_b if np.isfinite(c_b) else 0.0) + 2 * diag + dt * speed)
    gap = discretisation_gap(grid, field, near_c, dt)
    return diag * max(1.0, slope) + gap, gap, slope


def frt_route(check: TubeCheck, c_f: float, band_f: float, frt_ok, unsafe_fraction: float | None,
              found: bool = False) -> Route:
    """The FRT route (module docstring); ``unsafe_fraction`` None: no BRT was computed; ``found``: the
    search found a counterexample (then the texts say that it confirms the tube, never that none was
    found)."""
    why: list[str] = []
    unexplained = ("a counterexample confirms it" if found else "but no counterexample was found: the tube "
                   "may be conservative; refine the grid or tighten the error bound")
    if not frt_ok.passed:
        f = frt_ok.failures[0]
        why.append(f"FRT thinner than the grid near {f['state']} (a {f['kind']} rollout leaves it at "
                   f"t = {f['time']:.2f} s; {frt_ok.failed} of {frt_ok.checked} rollouts leave it): refine "
                   "the grid")
    if not check.safe:
        why.append(f"FRT meets C (obstacles {check.hit_obstacles}, margin {check.margin:.4g}); {unexplained}")
    elif c_f <= band_f:
        why.append(f"FRT clearance {c_f:.4g} m from C is within the grid's resolution band {band_f:.4g} m: "
                   "refine the grid")
    if unsafe_fraction is not None and unsafe_fraction > 0:
        why.append(f"S_unsafe = BRT n S0 covers {100 * unsafe_fraction:.1f} % of S0; "
                   + unexplained.replace("the tube", "the BRT"))
    return Route("frt", not why, c_f, band_f, bool(frt_ok.passed), why)


def brt_route(unsafe_fraction: float, c_b: float, band_b: float, brt_checks: list, frt: Route,
              frt_meets_c: bool) -> Route:
    """The BRT route (module docstring); ``brt_checks`` its self-checks, ``frt`` the FRT's route (a
    resolved FRT that meets C contradicts it)."""
    why: list[str] = []
    failed = [c for c in brt_checks if not c.passed]
    for c in failed:
        first = c.failures[0] if c.failures else {}
        why.append(f"BRT self-check {c.name} failed on {c.failed} of {c.checked} (first {first}): the BRT is "
                   "under-resolved there; refine the grid")
    if unsafe_fraction > 0:
        why.append(f"S0 meets the BRT ({100 * unsafe_fraction:.1f} % of S0 in S_unsafe)")
    elif c_b <= band_b:
        why.append(f"S0 keeps {c_b:.4g} m from the BRT, within the BRT's resolution band {band_b:.4g} m: "
                   "refine the grid")
    if frt.resolved and frt_meets_c:
        why.append("the FRT, resolved (every rollout stays in it), meets C: the tubes contradict each other")
    return Route("brt", not why, c_b, band_b, not failed, why)


def judge(frt: Route, brt: Route | None, counterexample, brt_completeness=None
          ) -> tuple[str, list[str], str | None, list[str]]:
    """The three-valued verdict: ``(verdict, reasons, route, notes)``.

    "unsafe" iff a counterexample exists; "safe" iff a route proves it (the route with the larger
    ``clearance / band`` when both do); else "inconclusive", the reasons being every route's ``why``.
    ``notes`` say what the proving route did not need (the other route's failures).
    """
    reasons: list[str] = []
    if counterexample is not None:
        c = counterexample
        reasons.append(f"counterexample: from {np.round(c.start, 3).tolist()} the augmented model enters "
                       f"obstacle {c.obstacle} at step {c.collision_step} ({c.kind} disturbance)")
        if brt_completeness is not None and not brt_completeness.passed:
            where = brt_completeness.failures[0]["start"]
            reasons.append(f"BRT self-check failed: {brt_completeness.failed} colliding start(s) lay in the "
                           f"BRT's S_safe (first {where}): S_safe leaves out the region around them")
        reasons += [w for w in frt.why if w.startswith("FRT thinner")]
        return "unsafe", reasons, None, []
    routes = [r for r in (frt, brt) if r is not None]
    proving = [r for r in routes if r.proves]
    if not proving:
        for r in routes:
            reasons += [w for w in r.why if w not in reasons]
        return "inconclusive", reasons, None, []
    best = max(proving, key=lambda r: r.clearance / max(r.band, 1e-300))
    notes = [f"{r.name.upper()} route not needed ({'; '.join(r.why)})" for r in routes if not r.proves]
    return "safe", [], best.name, notes
