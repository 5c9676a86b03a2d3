"""A verification report as text: the table ``safe-nav verify`` prints (:func:`format_report`) and the
summary ``--json`` prints (:func:`report_summary`), for scripts and notebooks as for the CLI.

>>> from safe_nav import format_report, report_summary
>>> print(format_report(report))               # doctest: +SKIP
>>> report_summary(report)["verdict"]          # doctest: +SKIP
'safe'
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safe_nav.options import BOUND_COVERAGE_TARGET

if TYPE_CHECKING:
    from verifier.report import SafetyReport

__all__ = ["bound_coverage", "bound_rows", "format_report", "ground_truth_verdict", "report_summary"]


def _agreement(report: SafetyReport, gt: dict) -> str:
    if gt["verdict_agrees"]:
        return " (agrees)"
    return " (the verifier could not conclude)" if not report.conclusive else " (DIFFERS)"


def ground_truth_verdict(report: SafetyReport, gt: dict) -> str:
    """The ground truth's verdict, never "safe" beside a counterexample that collides in the true dynamics
    (a report whose ground truth did not roll the counterexample's start out, e.g. an older one)."""
    cex = report.counterexample or {}
    if gt["verdict"] == "safe" and cex.get("true_dynamics_collides"):
        return "unsafe (its sampled starts are safe, but the counterexample collides in the true dynamics)"
    return gt["verdict"] + _agreement(report, gt)


CALIBRATION_KEYS = ("source", "alpha", "n", "n_episodes", "score", "q", "q_path")


def _route(report: SafetyReport) -> str:
    """`` by the BRT route (clearance 0.27 m > band 0.14 m)`` for a safe verdict, else nothing."""
    route = report.routes.get(report.route or "")
    if not route:
        return ""
    return (f" by the {report.route.upper()} route (clearance {route['clearance']:.4f} m > band "
            f"{route['band']:.4f} m)")


def bound_coverage(report: SafetyReport) -> tuple[str, dict | None]:
    """Where the bound's held-out coverage comes from and the coverage: the ground-truth episodes when they
    were run (held out from any calibration), else the calibration's own held-out episodes."""
    gt_cov = (report.ground_truth or {}).get("coverage")
    if gt_cov:
        if "all_starts" in gt_cov:  # the trajectory bound: over the ground truth's i.i.d. starts
            return f"{gt_cov['episodes']} G.T. episodes from i.i.d. starts", gt_cov
        return f"{report.ground_truth['starts']} G.T. episodes", gt_cov
    cov = report.bound.get("coverage")
    if cov and "episodes" in cov:
        return f"{cov['episodes']} held-out calibration episodes", cov
    return "", None


def _is_trajectory(report: SafetyReport) -> bool:
    return report.bound_kind == "trajectory"


def _coverage_text(report: SafetyReport, cov: dict, where: str) -> str:
    """The bound's held-out coverage in one phrase, with what each number means."""
    if _is_trajectory(report):
        pac = (report.bound.get("coverage") or {}).get("pac_coverage_95")
        meaning = "come at most q closer to C than" if cov.get("score") == "clearance" else \
            "stray less than q from"
        return (f"{cov['episode_coverage']:.3f} of whole episodes {meaning} the model's path "
                f"({where})" + (f"; at least {pac:.3f} of fresh episodes, with 95 % confidence"
                                if pac is not None else ""))
    text = (f"{cov['step_coverage']:.3f} of steps and {cov['episode_coverage']:.3f} of whole episodes within "
            f"the bound ({where})")
    ratio = cov.get("max_ratio")
    known = ratio is not None and math.isfinite(ratio)
    return text + (f"; largest residual {ratio:.2f}x the bound" if known else "")


def _caveat(report: SafetyReport, cov: dict) -> str:
    """What a "safe" verdict does not show, given the bound's held-out coverage ("" when nothing)."""
    if _is_trajectory(report):
        pac = (report.bound.get("coverage") or {}).get("pac_coverage_95")
        if pac is not None and cov["episode_coverage"] < pac:
            return (f" (but the bound covers only {cov['episode_coverage']:.3f} of held-out episodes, below "
                    f"its 95 % level {pac:.3f}: the episodes may not be exchangeable with the calibration's)")
        return ""
    if cov["step_coverage"] < BOUND_COVERAGE_TARGET:
        return (f" (but the bound covers only {cov['step_coverage']:.3f} of held-out steps, below "
                f"{BOUND_COVERAGE_TARGET}: safe for the learnt model, not shown for the true system)")
    return ""


def bound_rows(report: SafetyReport) -> list[tuple[str, str]]:
    """The verdict's first line and the bound line beside it: which bound, and the share of held-out
    closed-loop steps and episodes it covers (for a trajectory bound: of episodes that come at most q
    closer to C than the model's path). A "safe" whose bound covers fewer than it should says so on its
    first line."""
    where, cov = bound_coverage(report)
    source = report.bound.get("source") or "?"
    verdict = report.verdict + _route(report)
    label = "verdict (learnt model's nominal paths)" if _is_trajectory(report) else \
        "verdict (augmented learnt model)"
    name = report.bound_kind
    if _is_trajectory(report):
        name += f" (q = {report.bound.get('q', float('nan')):.4f} m, alpha {report.bound.get('alpha')})"
    if cov is None:
        line = f"{name} ({source}); held-out coverage not measured"
        if report.verdict == "safe":
            verdict += " (under a bound whose coverage of the true errors was not measured)"
    else:
        line = f"{name} ({source}); held-out coverage: {_coverage_text(report, cov, where)}"
        if report.verdict == "safe":
            verdict += _caveat(report, cov)
    return [(label, verdict), ("bound", line)]


def _per_step_text(report: SafetyReport) -> str:
    """The per-step box the tubes were solved with (none for a trajectory bound: C grown by q instead)."""
    if _is_trajectory(report):
        return (f"no per-step box: the nominal loop against C grown by q = {report.bound.get('q', 0.0):.4f} "
                f"m (time-indexed: q_time = {report.bound.get('q_time', float('nan')):.4f} m)")
    return ", ".join(f"{x:.2e}" for x in report.error_bound) + (
        " (envelope of q sigma(s, a))" if report.bound.get("state_dependent") else "")


def format_report(report: SafetyReport) -> str:
    """The report's answers as the small text table ``safe-nav verify`` prints: the verdict and its route,
    the bound and its held-out coverage, what the verdict rests on, the FRT's margin and band, the
    counterexample, the self-checks, the ground truth (when :func:`safe_nav.check_ground_truth` filled
    it), the real-system statement and the timings; one ``label  value`` row per line.

    Args:
        report: a ``verifier.SafetyReport`` (from ``verifier.verify``, ``safe_nav.verify_policy`` or
            ``SafetyReport.load``).

    Returns:
        The table as one string (no trailing newline).
    """
    rows = [*bound_rows(report)]
    if getattr(report, "guarantee", None):
        rows.append(("what the verdict rests on", f"{report.guarantee['rests_on']} "
                     f"({report.guarantee['kind']}): {report.guarantee['text']}"))
    rows += [
        ("FRT margin", f"{report.margin:.4f}"),
        ("FRT clearance / resolution band (m)", f"{report.clearance:.4f} / {report.resolution_band:.4f}"),
        ("FRT hits obstacles", ", ".join(map(str, report.hit_obstacles)) or "none"),
    ]
    for reason in report.reasons:
        rows.append(("  reason", reason))
    cex = report.counterexample
    if cex:
        true = {True: "collides", False: "does not collide", None: "not checked"}[
            cex.get("true_dynamics_collides")]
        rows.append(("counterexample", f"start {[round(x, 3) for x in cex['start']]}, obstacle "
                     f"{cex['obstacle']} at step {cex['collision_step']} ({cex['kind']}); true dynamics "
                     f"from it: {true}"))
    for check in report.self_checks:
        rows.append((f"self-check {check['name']}", "passed" if check["passed"]
                     else f"FAILED ({check['failed']} of {check['checked']})"))
    if report.frt_true:
        rows.append(("verdict (true dynamics FRT)", report.frt_true["verdict"]))
    for step in report.refinement:
        rows.append(("grid refinement", f"{step['grid']}: {step.get('verdict', step.get('skipped'))}"))
    rows.append(("safe fraction of S0 (S_safe)", f"{report.safe_fraction:.4f}"))
    lattice = getattr(report, "s_safe_lattice", None)
    if lattice:
        rows.append(("  on the S0 lattice", f"{lattice['refinement']}x finer than the grid near S_safe's "
                     f"boundary, from the model's nominal paths (the grid's BRT alone: "
                     f"{lattice['grid_safe_fraction']:.4f})"))
    if (report.guarantee or {}).get("s_safe"):
        rows.append(("  a start in S_safe", report.guarantee["s_safe"]["text"]))
    rows += [
        ("FRT and BRT agree", "yes" if report.consistent else "NO: " + "; ".join(report.notes)),
        (f"error bound ({report.bound_kind})", _per_step_text(report)),
        ("bound calibration", ", ".join(f"{k} {report.bound[k]}" for k in CALIBRATION_KEYS
                                        if report.bound.get(k) is not None) or "n/a"),
    ]
    gt = report.ground_truth
    if gt:
        known = gt.get("known_starts", 0)
        of = f"{gt['starts']}" + (f" starts: {gt['starts'] - known} sampled, {known} the report's own"
                                  if known else "")
        rows += [
            ("ground-truth verdict", ground_truth_verdict(report, gt)),
            ("ground-truth safe fraction", f"{gt['true_safe_fraction']:.4f}"),
            ("false-safe rate", f"{gt['false_safe_rate']:.4f} ({gt['false_safe']} of {of})"),
            ("conservatism (false unsafe)", f"{gt['conservatism']:.4f}"),
            ("IoU of S_safe with ground truth", f"{gt['iou']:.4f}"),
        ]
    if getattr(report, "real_system", None):
        rows.append(("real system", report.real_system["text"] + f" ({report.real_system['source']})"))
    if report.adversarial:
        adv = report.adversarial
        rows.append(("adversarial defects", f"{adv['defects']} of {adv['starts']} safe starts"))
    rows.append(("verification time (s)", f"{report.timings.get('total', float('nan')):.2f}"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _finite(x: Any) -> Any:
    """JSON has no NaN or Infinity: those become null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


GROUND_TRUTH_KEYS = ("verdict", "verdict_agrees", "true_safe_fraction", "false_safe", "false_safe_rate",
                     "conservatism", "iou", "starts", "sampled_starts", "known_starts", "known_colliding",
                     "bound_covers_residuals", "coverage")


def report_summary(report: SafetyReport, path: Path | None = None) -> dict[str, Any]:
    """The report's answers as plain JSON data: what ``safe-nav verify --json`` prints (``path``: where
    ``report.json`` was written, recorded as ``report``; NaN and infinities become null).

    ``verdict``, ``route`` (the verdict's route where the report has one, else null), ``reasons``,
    ``safe_fraction``, ``s_safe_lattice`` (the trajectory route's finer lattice of S0 and its checks, or
    null), ``report`` (the path of report.json), the FRT's margin, clearance and band, the
    obstacles it hits, the counterexample (start, obstacle, step, kind, whether the true dynamics collide
    from it), the self-checks, the true-dynamics FRT's verdict, the error bound, ``ground_truth`` (its
    figures, or null when it was not computed), ``adversarial``, ``guarantee`` (what the verdict rests on:
    the per-step box, robust, or the trajectory bound, probabilistic), ``real_system`` (k collisions in N
    real episodes and the 95 % bound on P(collision) they give, ``verifier.real_system``), ``bound`` (the
    report's bound summary) and the timings.
    """
    cex = report.counterexample
    gt = report.ground_truth
    out: dict[str, Any] = {
        "verdict": report.verdict,
        "route": getattr(report, "route", None),
        "routes": getattr(report, "routes", None) or None,
        "reasons": list(report.reasons),
        "safe_fraction": report.safe_fraction,
        "s_safe_lattice": getattr(report, "s_safe_lattice", None),
        "report": None if path is None else str(path),
        "env_id": report.env_id,
        "margin": report.margin,
        "clearance": report.clearance,
        "resolution_band": report.resolution_band,
        "hit_obstacles": list(report.hit_obstacles),
        "counterexample": None if not cex else {
            k: cex.get(k) for k in ("start", "obstacle", "collision_step", "kind", "true_dynamics_collides")},
        "self_checks": [{k: c.get(k) for k in ("name", "passed", "checked", "failed")}
                        for c in report.self_checks],
        "verdict_true_dynamics": report.frt_true["verdict"] if report.frt_true else None,
        "consistent": report.consistent,
        "bound_kind": report.bound_kind,
        "error_bound": list(report.error_bound),
        "grid_shape": list(report.grid_shape),
        "ground_truth": None if not gt else {k: gt[k] for k in GROUND_TRUTH_KEYS if k in gt}
        | {"verdict": ground_truth_verdict(report, gt).split(" ")[0]},
        "adversarial": None if not report.adversarial else {
            k: report.adversarial.get(k) for k in ("starts", "defects", "touching")},
        "guarantee": getattr(report, "guarantee", None) or None,
        "real_system": getattr(report, "real_system", None),
        "bound": dict(report.bound),
        "timings": dict(report.timings),
    }
    return _finite(out)
