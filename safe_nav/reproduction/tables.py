"""The tables of ``safe-nav reproduce`` as Markdown and CSV, built only from the saved reports.

- ``table1_validation_std``: the validation std of the learnt model's one-step error per state
  dimension, one row per model (the paper's Table 1), with the 3 sigma and conformal bounds.
- ``controllers``: one row per controller: the verdict ("safe", "unsafe" or "inconclusive", never
  rounded to "safe") over the augmented learnt model and the route that proved a "safe", over the true
  dynamics (FRT of the true closed loop) and from the ground-truth rollouts, the stored counterexample
  (obstacle, step, the search stage that found it, whether the real env collides from its start), the
  obstacles the FRT hits, the safe fraction of S0 and the ground-truth one, false-safe /
  false-unsafe rates, IoU, whether the error bound covered the true one-step residuals, adversarial
  defects, and the time of each stage.
- ``stage_times``: every stage of the plan, its compute time and whether this run took it from cache.

Every number is read from ``report.json`` / ``model_report.json`` / ``error_bound.json`` / the stamps;
nothing is typed in by hand. ``read_csv`` reads a table back (for the consistency test).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from safe_nav_core.io import atomic_write_text, folder_swap
from training.error_bound import BOUND_KINDS, CONSTANT_KINDS

CONTROLLER_COLUMNS = (
    ("env", "env"),
    ("samples", "model samples"),
    ("controller", "controller"),
    ("verdict_learnt", "verdict (augmented learnt)"),
    ("route", "route"),
    ("verdict_true_frt", "verdict (true-dynamics FRT)"),
    ("verdict_ground_truth", "verdict (ground truth)"),
    ("agrees", "learnt = G.T."),
    ("counterexample", "counterexample"),
    ("hit_obstacles", "FRT hits"),
    ("brt_unsafe_obstacles", "S0 in BRT of obstacle"),
    ("safe_fraction", "S_safe / S0"),
    ("gt_safe_fraction", "G.T. safe / S0"),
    ("false_safe_rate", "false-safe rate"),
    ("false_unsafe_rate", "false-unsafe rate"),
    ("iou", "IoU"),
    ("bound_covers", "bound covers residuals"),
    ("max_residual_over_bound", "max residual / bound"),
    ("adversarial_defects", "adversarial defects"),
    ("consistent", "FRT = BRT"),
    ("coverage", "S_safe / (S* n S0)"),
    ("t_data", "t data (s)"),
    ("t_model", "t model (s)"),
    ("t_policy", "t policy (s)"),
    ("t_verify", "t verify (s)"),
    ("t_ground_truth", "t G.T. (s)"),
)


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "n/a"
        return f"{value:.3g}" if abs(value) < 1e-2 and value != 0 else f"{value:.3f}"
    if isinstance(value, (list, tuple)):
        return " ".join(str(v) for v in value) if value else "-"
    return str(value)


def controller_row(controller: Any) -> dict[str, Any]:
    """The table row of one ``ControllerResult``, read from its saved ``report.json``."""
    report = json.loads(Path(controller.report_path).read_text())
    gt = report.get("ground_truth") or {}
    adv = report.get("adversarial") or {}
    frt_true = report.get("frt_true") or {}
    bound = report.get("error_bound") or []
    residual = gt.get("max_true_residual")
    ratio = (
        max(r / b if b > 0 else math.inf for r, b in zip(residual, bound, strict=True))
        if residual and bound
        else None
    )
    brt = report.get("brt_unsafe_fraction", {})
    t = controller.stage_seconds
    return {
        "env": controller.env_id,  # the plan's folder name: <env>-cfg<hash> for a configured env
        "samples": int(controller.samples),
        "controller": controller_label(controller.controller),
        "verdict_learnt": report["verdict"],
        "route": report.get("route") or "-",
        "verdict_true_frt": frt_true.get("verdict"),
        "verdict_ground_truth": gt.get("verdict"),
        "agrees": gt.get("verdict_agrees"),
        "counterexample": _counterexample_cell(report.get("counterexample")),
        "hit_obstacles": list(report.get("hit_obstacles", [])),
        "brt_unsafe_obstacles": [int(k) for k, v in brt.items() if k != "union" and v > 0],
        "safe_fraction": float(report["safe_fraction"]),
        "gt_safe_fraction": gt.get("true_safe_fraction"),
        "false_safe_rate": gt.get("false_safe_rate"),
        "false_unsafe_rate": gt.get("conservatism"),
        "iou": gt.get("iou"),
        "bound_covers": gt.get("bound_covers_residuals"),
        "max_residual_over_bound": ratio,
        "adversarial_defects": adv.get("defects"),
        "consistent": report.get("consistent"),
        "coverage": getattr(controller, "coverage", None),
        "t_data": t.get("data"),
        "t_model": t.get("model"),
        "t_policy": t.get("policy"),
        "t_verify": t.get("verify"),
        "t_ground_truth": t.get("ground_truth"),
    }


def controller_label(controller: str) -> str:
    """``SAC ep100`` for a checkpoint, ``go-to-goal`` for the baseline."""
    return "go-to-goal" if controller == "goal" else f"SAC {controller}"


# The verification variants side by side: (variant suffix, column prefix, title prefix).
VARIANTS = (("", "main", "3 sigma"), ("_local", "local", "local (validation)"),
            ("_local_closedloop", "closed", "local (closed loop)"),
            ("_trajectory_closedloop", "trajectory", "trajectory (closed loop)"))
VARIANT_FIELDS = (("verdict", "verdict"), ("route", "route"), ("safe_fraction", "S_safe / S0"),
                  ("iou", "IoU"),
                  ("step_coverage", "step cov."), ("episode_coverage", "episode cov."),
                  ("max_ratio", "max r / d"), ("false_safe", "false safe"))


def _variant_cells(report: dict[str, Any]) -> dict[str, Any]:
    gt = report.get("ground_truth") or {}
    cov = gt.get("coverage") or {}
    return {"verdict": report["verdict"], "route": report.get("route") or "-",
            "safe_fraction": float(report["safe_fraction"]),
            "iou": gt.get("iou"),
            "step_coverage": cov.get("step_coverage"), "episode_coverage": cov.get("episode_coverage"),
            "max_ratio": cov.get("max_ratio"), "false_safe": gt.get("false_safe")}


def bounds_rows(controllers: Sequence[Any]) -> tuple[list[tuple[str, str]], list[dict[str, Any]]]:
    """One row per controller, the verification variants side by side: verdict, S_safe / S0, IoU with
    the ground truth, held-out step and episode coverage of the bound, largest residual / bound."""
    present = {c.variant for c in controllers}
    variants = [v for v in VARIANTS if v[0] in present]
    columns = [("env", "env"), ("samples", "model samples"), ("controller", "controller"),
               ("gt_verdict", "verdict (ground truth)"), ("gt_safe_fraction", "G.T. safe / S0")]
    columns += [(f"{prefix}_{key}", f"{title}: {name}") for _, prefix, title in variants
                for key, name in VARIANT_FIELDS]
    rows: dict[tuple[str, int, str], dict[str, Any]] = {}
    for c in controllers:
        by_suffix = {suffix: prefix for suffix, prefix, _ in variants}
        if c.variant not in by_suffix:
            continue
        report = json.loads(Path(c.report_path).read_text())
        gt = report.get("ground_truth") or {}
        row = rows.setdefault((c.env_id, c.samples, c.controller), {
            "env": c.env_id, "samples": int(c.samples), "controller": controller_label(c.controller)})
        if c.variant == "":
            row.update(gt_verdict=gt.get("verdict"), gt_safe_fraction=gt.get("true_safe_fraction"))
        row.update({f"{by_suffix[c.variant]}_{k}": v for k, v in _variant_cells(report).items()})
    return columns, list(rows.values())


TARGET_COLUMNS = (("env", "env"), ("variant", "bound"), ("target", "target"), ("measured", "measured"),
                  ("met", "met"))


def targets_rows(controllers: Sequence[Any], min_step_coverage: float = 0.95, min_agree: float = 0.9,
                 min_safe_share: float = 0.9) -> list[dict[str, Any]]:
    """The closed-loop bound's targets, measured per env over every controller verified with it (and
    the 3-sigma bound beside it): per-step coverage on held-out episodes >= 95 % for every controller;
    the verdict agrees with the ground truth for at least 9 in 10; zero false-safe starts; where the
    ground truth is safe, S_safe >= 90 % of S0."""
    out = []
    envs = sorted({c.env_id for c in controllers if c.variant == "_local_closedloop"})
    for env in envs:
        for suffix, _, title in (VARIANTS[2], VARIANTS[0]):
            reports = [json.loads(Path(c.report_path).read_text()) for c in controllers
                       if c.env_id == env and c.variant == suffix]
            if not reports:
                continue
            gts = [r.get("ground_truth") or {} for r in reports]
            cover = [(g.get("coverage") or {}).get("step_coverage", math.nan) for g in gts]
            agree = sum(bool(g.get("verdict_agrees")) for g in gts)
            false_safe = sum(int(g.get("false_safe") or 0) for g in gts)
            safe = [r["safe_fraction"] for r, g in zip(reports, gts, strict=True)
                    if g.get("verdict") == "safe"]
            n = len(reports)
            out += [
                {"env": env, "variant": title,
                 "target": f"step coverage >= {min_step_coverage:.0%}, every controller",
                 "measured": f"{sum(c >= min_step_coverage for c in cover)} of {n} (min {min(cover):.3f})",
                 "met": all(c >= min_step_coverage for c in cover)},
                {"env": env, "variant": title, "target": f"verdict = ground truth, >= {min_agree:.0%}",
                 "measured": f"{agree} of {n}", "met": agree >= min_agree * n},
                {"env": env, "variant": title, "target": "zero false-safe starts",
                 "measured": f"{false_safe}", "met": false_safe == 0},
                {"env": env, "variant": title,
                 "target": f"S_safe >= {min_safe_share:.0%} of S0 where G.T. safe",
                 "measured": f"{sum(x >= min_safe_share for x in safe)} of {len(safe)}"
                             + (f" (min {min(safe):.3f})" if safe else ""),
                 "met": all(x >= min_safe_share for x in safe)},
            ]
    return out


def _counterexample_cell(cex: dict[str, Any] | None) -> str:
    """``obst k @ step n (stage)`` of a stored counterexample (the search stage that found it; "real env
    collides" when its start collides in the true dynamics too), ``-`` when there is none."""
    if not cex:
        return "-"
    real = {True: ", real env collides", False: ", real env does not"}.get(
        cex.get("true_dynamics_collides"), "")
    return f"obst {cex['obstacle']} @ step {cex['collision_step']} ({cex.get('kind', '?')}{real})"


def markdown(columns: Sequence[tuple[str, str]], rows: Sequence[dict[str, Any]]) -> str:
    head = "| " + " | ".join(title for _, title in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(_fmt(row.get(key)) for key, _ in columns) + " |" for row in rows]
    return "\n".join([head, rule, *body])


def csv_text(columns: Sequence[tuple[str, str]], rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([key for key, _ in columns])
    for row in rows:
        out = []
        for key, _ in columns:
            v = row.get(key)
            if isinstance(v, (list, tuple)):
                v = " ".join(str(x) for x in v)
            elif isinstance(v, float):
                v = repr(v)
            out.append("" if v is None else v)
        writer.writerow(out)
    return buf.getvalue()


def read_csv(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def controllers_markdown(rows: Sequence[dict[str, Any]]) -> str:
    return markdown(CONTROLLER_COLUMNS, rows)


def table1_rows(models: dict[str, dict[int, dict[str, Any]]]) -> tuple[list[tuple[str, str]], list[dict]]:
    """Validation std per state dimension of every model (and its constant bounds), paper's Table 1."""
    rows: list[dict[str, Any]] = []
    names: list[str] = []
    for env_id, by_samples in models.items():
        for n, info in sorted(by_samples.items()):
            bounds = info["error_bound"]
            dims = bounds.get("state_names") or [f"s{i}" for i in range(len(info["model_report"]["val_std"]))]
            row: dict[str, Any] = {
                "env": env_id,
                "samples": int(n),
                "n_val": info["model_report"]["n_val"],
                "val_mse": info["model_report"]["val_mse"],
            }
            for i, name in enumerate(dims):
                if name not in names:
                    names.append(name)
                row[f"std_{name}"] = float(info["model_report"]["val_std"][i])
                for kind in CONSTANT_KINDS:
                    b = bounds["bounds"].get(kind)
                    row[f"{kind}_{name}"] = float(b["d"][i]) if b else None
            rows.append(row)
    columns = [("env", "env"), ("samples", "samples"), ("n_val", "validation n")]
    columns += [(f"std_{n}", f"std({n})") for n in names]
    for kind in CONSTANT_KINDS:  # a column per constant kind of training.error_bound.BOUND_KINDS
        columns += [(f"{kind}_{n}", f"{BOUND_KINDS[kind].label} d({n})") for n in names]
    columns += [("val_mse", "validation MSE")]
    return columns, rows


STAGE_COLUMNS = (
    ("name", "stage"),
    ("cached", "cached this run"),
    ("compute_seconds", "compute time (s)"),
    ("seconds", "this run (s)"),
)


def write_tables(
    out_dir: str | Path,
    controllers: Sequence[Any],
    models: dict[str, dict[int, dict[str, Any]]],
    stages: Sequence[Any] = (),
) -> list[Path]:
    """Write table1_validation_std, controllers (and stage_times if given) as .md and .csv into
    ``out_dir``, which is written whole in a fresh folder and swapped in (``folder_swap``): tables of
    one run, never a mix with an older run's; returns their paths in ``out_dir``."""
    out = Path(out_dir)
    main = [c for c in controllers if getattr(c, "variant", "") == ""]
    rows = [controller_row(c) for c in main]
    t1_cols, t1_rows = table1_rows(models)
    tables = [("table1_validation_std", t1_cols, t1_rows), ("controllers", list(CONTROLLER_COLUMNS), rows)]
    if any(getattr(c, "variant", "") for c in controllers):
        b_cols, b_rows = bounds_rows(controllers)
        tables.append(("bounds", b_cols, b_rows))
        targets = targets_rows(controllers)
        if targets:
            tables.append(("targets", list(TARGET_COLUMNS), targets))
    if stages:
        stage_rows = [
            {"name": s.name, "cached": s.cached, "compute_seconds": s.compute_seconds, "seconds": s.seconds}
            for s in stages
        ]
        tables.append(("stage_times", list(STAGE_COLUMNS), stage_rows))
    paths = []
    with folder_swap(out) as tmp:
        for name, cols, trows in tables:
            paths += [out / p.name for p in write_table(tmp / name, trows, cols)]
    return paths


def write_table(stem: Path, rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str]]
                ) -> tuple[Path, Path]:
    """``<stem>.csv`` and ``<stem>.md`` of ``rows`` (each written atomically)."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    csv_path = atomic_write_text(stem.with_name(stem.name + ".csv"), csv_text(columns, rows))
    md_path = atomic_write_text(stem.with_name(stem.name + ".md"), markdown(columns, rows) + "\n")
    return csv_path, md_path
