"""``safe-nav reproduce --quick`` on the land env: artefacts, tables vs reports, caching.

One quick plan is run once for the module (about a minute on 2 cores); the tests then read what it wrote.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from safe_nav.commands.reproduce import add_commands
from safe_nav.reproduction import LAND, ReproduceConfig, ReproduceResult, default_plan, reproduce, tables
from safe_nav.reproduction.figures import figure_names
from verifier.report import SafetyReport

# the quick land plan's verifications: the paper's bound, the local one from both sources, the trajectory
SUFFIXES = ("", "_local", "_local_closedloop", "_trajectory_closedloop")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[ReproduceResult, float]:
    out = tmp_path_factory.mktemp("reproduce")
    config = ReproduceConfig.create([LAND], quick=True, out=out, progress=False)
    t0 = time.perf_counter()
    result = reproduce(config)
    return result, time.perf_counter() - t0


@pytest.mark.expensive
def test_every_artefact_is_written(quick_run: tuple[ReproduceResult, float]) -> None:
    result, _ = quick_run
    out = Path(result.config.out)
    plan = default_plan(LAND, quick=True)
    assert not result.all_cached
    assert plan.controllers == ("ep10", "ep30", "goal") and len(plan.variants) == 3
    for n in plan.samples:
        model_dir = out / LAND / f"model_{n}"
        for name in ("env_config.json", "data.npz", "model.pt", "error_bound.json", "model_report.json",
                     "policy_report.json", "safe_set/safe_set.json", "safe_set/safe_set.npz",
                     "error_bound_policy_ep10.json", "error_bound_goal.json"):
            assert (model_dir / name).is_file(), name
        for k in plan.episodes:
            assert (model_dir / f"policy_ep{k}.zip").is_file()
        for c in plan.controllers:
            for suffix in SUFFIXES:
                vdir = model_dir / f"verify_{c}{suffix}"
                for name in ("verification.json", "verification.npz", "report.json", "report.npz",
                             "ground_truth.npz"):
                    assert (vdir / name).is_file(), f"{vdir}/{name}"
    assert set(figure_names(plan)) >= {"environment.png", "frt_grid.png", "brt_grid.png", "bound_field.png",
                                       "safe_set_model300/value.png"}
    for name in figure_names(plan):
        path = out / LAND / "figures" / name
        assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for name in ("table1_validation_std", "controllers", "stage_times", "bounds", "targets"):
        for ext in ("md", "csv"):
            assert (out / "tables" / f"{name}.{ext}").is_file()
    assert all(p.is_file() for p in result.figures + result.tables)
    summary = json.loads(result.summary_path.read_text())
    assert summary["seeds"] == {"data": 0, "model": 0, "policy": 0, "ground_truth": 0}
    assert len(summary["controllers"]) == len(plan.samples) * len(plan.controllers) * len(SUFFIXES)
    assert {s["name"] for s in summary["stages"]} == {s.name for s in result.stages}


@pytest.mark.expensive
def test_reports_are_complete(quick_run: tuple[ReproduceResult, float]) -> None:
    result, _ = quick_run
    plan = default_plan(LAND, quick=True)
    for c in result.controllers:
        report = SafetyReport.load(c.report_path)
        if c.variant == "_trajectory_closedloop":  # a nominal path near C without a real collision is
            assert report.guarantee["kind"] == "probabilistic"  # evidence: "inconclusive"
            if report.verdict == "unsafe":
                assert report.counterexample["kind"] == "real-env"
        else:
            assert report.verdict in ("safe", "unsafe")
        assert report.real_system is not None and report.real_system["episodes"] > 0
        assert report.frt_true is not None
        assert report.grid_shape == [plan.grid, plan.grid]
        assert report.ground_truth is not None and report.ground_truth["sampled_starts"] == plan.gt_starts
        assert report.adversarial is not None
        assert {"frt_learnt", "frt_true", "brt_union", "brt_obstacle1", "brt_obstacle2"} <= set(report.values)
        with np.load(c.ground_truth_path) as z:  # the figures' starts are the evaluated ones
            assert len(z["starts"]) == report.ground_truth["starts"]  # the samples and the report's own
            truly_safe = ~z["unsafe"]
            assert math.isclose(truly_safe.mean(), report.ground_truth["true_safe_fraction"])
            claimed = z["claimed"]
            assert int((claimed & ~truly_safe).sum()) == report.ground_truth["false_safe"]


def _same(csv_value: str, value: object) -> bool:
    if value is None:
        return csv_value == ""
    if isinstance(value, bool):
        return csv_value == str(value)
    if isinstance(value, float):
        return float(csv_value) == value
    if isinstance(value, list):
        return csv_value == " ".join(str(v) for v in value)
    return csv_value == str(value)


@pytest.mark.expensive
def test_tables_agree_with_reports(quick_run: tuple[ReproduceResult, float]) -> None:
    result, _ = quick_run
    out = Path(result.config.out)
    rows = tables.read_csv(out / "tables" / "controllers.csv")
    md = (out / "tables" / "controllers.md").read_text().splitlines()
    main = [c for c in result.controllers if c.variant == ""]
    assert len(rows) == len(main) == len(md) - 2
    for row, c in zip(rows, main, strict=True):
        report = SafetyReport.load(c.report_path)
        gt = report.ground_truth or {}
        expected = {
            "env": report.env_id,
            "samples": c.samples,
            "controller": tables.controller_label(c.controller),
            "verdict_learnt": report.verdict,
            "route": report.route or "-",
            "verdict_true_frt": (report.frt_true or {}).get("verdict"),
            "verdict_ground_truth": gt["verdict"],
            "agrees": gt["verdict_agrees"],
            "hit_obstacles": report.hit_obstacles,
            "safe_fraction": report.safe_fraction,
            "gt_safe_fraction": gt["true_safe_fraction"],
            "false_safe_rate": gt["false_safe_rate"],
            "false_unsafe_rate": gt["conservatism"],
            "iou": gt["iou"],
            "bound_covers": gt["bound_covers_residuals"],
            "adversarial_defects": (report.adversarial or {})["defects"],
            "consistent": report.consistent,
            "coverage": c.coverage,
        }
        for key, value in expected.items():
            assert _same(row[key], value), (key, row[key], value)
        if report.counterexample:  # the stage that found it, and what the real env does from its start
            assert f"({report.counterexample['kind']}" in row["counterexample"]
        # The Markdown row shows the same verdicts.
        cells = [x.strip() for x in md[2 + rows.index(row)].strip("|").split("|")]
        assert cells[3] == report.verdict and cells[4] == (report.route or "-") and cells[6] == gt["verdict"]
    assert all(c.coverage is not None and 0.0 <= c.coverage <= 1.0 + 1e-9 for c in main)
    # the bounds table: one row per controller, each variant's cells from its own report
    bounds = tables.read_csv(out / "tables" / "bounds.csv")
    assert len(bounds) == len(main)
    for c in result.controllers:
        report = SafetyReport.load(c.report_path)
        prefix = {"": "main", "_local": "local", "_local_closedloop": "closed",
                  "_trajectory_closedloop": "trajectory"}[c.variant]
        row = next(r for r in bounds if r["controller"] == tables.controller_label(c.controller))
        cov = report.ground_truth["coverage"]
        assert row[f"{prefix}_verdict"] == report.verdict
        assert float(row[f"{prefix}_episode_coverage"]) == cov["episode_coverage"]
        if c.variant == "_trajectory_closedloop":  # whole episodes against the model's path: no steps
            assert row[f"{prefix}_step_coverage"] == "" and report.bound_kind == "trajectory"
            assert report.bound["source"] == "closed-loop"
            continue
        assert float(row[f"{prefix}_step_coverage"]) == cov["step_coverage"]
        assert report.bound_kind == ("3sigma" if c.variant == "" else "local")
        if c.variant == "_local_closedloop":
            assert report.bound["source"] != "validation"
    targets = tables.read_csv(out / "tables" / "targets.csv")
    assert len(targets) == 8 and {t["met"] for t in targets} <= {"True", "False"}
    t1 = tables.read_csv(out / "tables" / "table1_validation_std.csv")
    for row in t1:
        train = json.loads((out / LAND / f"model_{row['samples']}" / "model_report.json").read_text())
        assert float(row["std_x"]) == train["val_std"][0] and float(row["std_y"]) == train["val_std"][1]
        bound = json.loads((out / LAND / f"model_{row['samples']}" / "error_bound.json").read_text())
        assert float(row["3sigma_x"]) == bound["bounds"]["3sigma"]["d"][0]


@pytest.mark.expensive
def test_second_run_is_fully_cached(quick_run: tuple[ReproduceResult, float]) -> None:
    result, first_seconds = quick_run
    t0 = time.perf_counter()
    again = reproduce(result.config)
    seconds = time.perf_counter() - t0
    assert again.all_cached, [s.name for s in again.stages if not s.cached]
    assert seconds < max(15.0, first_seconds / 3)
    old = tables.read_csv(Path(result.config.out) / "tables" / "controllers.csv")
    assert tables.read_csv(Path(again.config.out) / "tables" / "controllers.csv") == old


@pytest.mark.expensive
def test_a_change_redoes_only_the_stages_downstream(quick_run: tuple[ReproduceResult, float]) -> None:
    result, _ = quick_run
    out = Path(result.config.out)
    (out / LAND / "figures" / "frt_grid.png").unlink()  # a lost output: only its stage reruns
    plan = replace(result.config.plans[0], gt_starts=200)  # a changed setting: ground truth onwards
    config = replace(result.config, plans=(plan,))
    redo = {s.name for s in reproduce(config).stages if not s.cached}
    assert redo == {f"{LAND}/model_300/ground_truth_{c}{suffix}" for c in plan.controllers
                    for suffix in SUFFIXES} | {f"{LAND}/figures"}
    assert (out / LAND / "figures" / "frt_grid.png").is_file()
    # Back to the original setting: ground truth is recomputed again, nothing upstream.
    redo = {s.name for s in reproduce(result.config).stages if not s.cached}
    assert all("ground_truth" in name or name.endswith("figures") for name in redo)


def test_cli_arguments() -> None:
    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["reproduce"])
    assert args.env == "all" and not args.quick and args.out == Path("results") and callable(args.func)
    args = parser.parse_args(["reproduce", "--env", LAND, "--quick", "--out", "x"])
    assert args.env == LAND and args.quick and args.out == Path("x")
    with pytest.raises(SystemExit):
        parser.parse_args(["reproduce", "--env", "Nope-v0"])


@pytest.mark.expensive
def test_a_configured_env_reproduces_into_its_own_folder(tmp_path) -> None:
    from training.envs import config_fingerprint

    layout = {"obstacles": [{"type": "box", "center": [1.5, 4.5], "half_extents": [0.75, 0.5]},
                            {"type": "box", "center": [4.0, 3.6], "half_extents": [1.0, 1.0]}]}
    config = ReproduceConfig.create([LAND], quick=True, out=tmp_path, progress=False)
    plan = replace(config.plans[0], samples=(300,), episodes=(10,), env_config=layout, baselines=(),
                   variants=(), safe_set_grid=None)
    result = reproduce(replace(config, plans=(plan,)))
    folder = f"{LAND}-cfg{config_fingerprint(LAND, layout)[:8]}"
    assert plan.folder_name == folder and not (tmp_path / LAND).exists()
    report = SafetyReport.load(tmp_path / folder / "model_300" / "verify_ep10" / "report.json")
    assert report.env_id == LAND and report.fingerprints["env"]
    rows = [tables.controller_row(c) for c in result.controllers]
    assert [r["env"] for r in rows] == [folder]


@pytest.mark.expensive
def test_the_cache_does_not_depend_on_how_the_folder_is_spelled(quick_run, monkeypatch) -> None:
    """A relative ``--out`` from another working directory is the same folder: everything is cached."""
    result, _ = quick_run
    out = Path(result.config.out).resolve()
    monkeypatch.chdir(out.parent)
    again = reproduce(replace(result.config, out=Path(out.name)))
    assert again.all_cached, [s.name for s in again.stages if not s.cached]
