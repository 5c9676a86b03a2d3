"""The tables of ``safe-nav reproduce`` as Markdown and CSV, built only from the saved reports.

- ``table1_validation_std``: the validation std of the learnt model's one-step error per state
  dimension, one row per model (the paper's Table 1), with the 3 sigma and conformal bounds.
- ``controllers``: one row per controller: the verdict ("safe", "unsafe" or "inconclusive", never
  rounded to "safe") over the augmented learnt model, over the true dynamics (FRT of the true closed
  loop) and from the ground-truth rollouts, the stored counterexample (obstacle and step), the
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

from safe_nav_core.io import atomic_write_text

CONTROLLER_COLUMNS = (
    ("env", "env"),
    ("samples", "model samples"),
    ("episodes", "episodes"),
    ("verdict_learnt", "verdict (augmented learnt)"),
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
        "episodes": int(controller.episodes),
        "verdict_learnt": report["verdict"],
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
        "t_data": t.get("data"),
        "t_model": t.get("model"),
        "t_policy": t.get("policy"),
        "t_verify": t.get("verify"),
        "t_ground_truth": t.get("ground_truth"),
    }


def _counterexample_cell(cex: dict[str, Any] | None) -> str:
    """``obstacle@step`` of a stored counterexample, ``-`` when there is none."""
    if not cex:
        return "-"
    return f"obst {cex['obstacle']} @ step {cex['collision_step']}"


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
    """Validation std per state dimension of every model (and both bounds), paper's Table 1."""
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
                for kind in ("3sigma", "conformal"):
                    b = bounds["bounds"].get(kind)
                    row[f"{kind}_{name}"] = float(b["d"][i]) if b else None
            rows.append(row)
    columns = [("env", "env"), ("samples", "samples"), ("n_val", "validation n")]
    columns += [(f"std_{n}", f"std({n})") for n in names]
    columns += [(f"3sigma_{n}", f"3 sigma d({n})") for n in names]
    columns += [(f"conformal_{n}", f"conformal d({n})") for n in names]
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
    """Write table1_validation_std, controllers (and stage_times if given) as .md and .csv."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = [controller_row(c) for c in controllers]
    t1_cols, t1_rows = table1_rows(models)
    tables = [("table1_validation_std", t1_cols, t1_rows), ("controllers", list(CONTROLLER_COLUMNS), rows)]
    if stages:
        stage_rows = [
            {"name": s.name, "cached": s.cached, "compute_seconds": s.compute_seconds, "seconds": s.seconds}
            for s in stages
        ]
        tables.append(("stage_times", list(STAGE_COLUMNS), stage_rows))
    paths = []
    for name, cols, trows in tables:
        paths += write_table(out / name, trows, cols)
    return paths


def write_table(stem: Path, rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str]]
                ) -> tuple[Path, Path]:
    """``<stem>.csv`` and ``<stem>.md`` of ``rows`` (each written atomically)."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    csv_path = atomic_write_text(stem.with_name(stem.name + ".csv"), csv_text(columns, rows))
    md_path = atomic_write_text(stem.with_name(stem.name + ".md"), markdown(columns, rows) + "\n")
    return csv_path, md_path
