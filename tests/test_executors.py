"""The Ray executor runs the same stages into the same files as the local one, and reuses the cache.

The quick land plan (without figures) is run once here and once through a local Ray instance
(``ray.init(num_cpus=2)``); the tables must agree in every column but the times. Skipped without the
``ray`` extra (CI installs it).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from safe_nav.reproduction import LAND, ReproduceConfig, reproduce, tables
from safe_nav.reproduction.sweep import SweepConfig, run_sweep

ray = pytest.importorskip("ray")

TIME_COLUMNS = {"t_data", "t_model", "t_policy", "t_verify", "t_ground_truth"}


def _without_times(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k not in TIME_COLUMNS} for row in rows]


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def local_and_ray(tmp_path_factory: pytest.TempPathFactory, local_ray) -> tuple[Path, Path]:
    base = ReproduceConfig.create([LAND], quick=True, progress=False, figures=False)
    plan = replace(base.plans[0], gt_starts=100)
    local = replace(base, out=tmp_path_factory.mktemp("local"), plans=(plan,))
    on_ray = replace(local, out=tmp_path_factory.mktemp("ray"), executor="ray")
    assert not reproduce(local).all_cached and not reproduce(on_ray).all_cached
    return Path(local.out), Path(on_ray.out)


@pytest.mark.expensive
def test_ray_gives_the_same_tables_as_local(local_and_ray: tuple[Path, Path]) -> None:
    local, on_ray = local_and_ray
    for name in ("controllers", "table1_validation_std"):
        a = tables.read_csv(local / "tables" / f"{name}.csv")
        b = tables.read_csv(on_ray / "tables" / f"{name}.csv")
        assert _without_times(a) == _without_times(b), name
    # the same files: every report has the same verdict, S_safe and ground truth
    for path in sorted(local.rglob("report.json")):
        mine = json.loads(path.read_text())
        theirs = json.loads((on_ray / path.relative_to(local)).read_text())
        for key in ("verdict", "safe_fraction", "hit_obstacles", "fingerprints", "counterexample"):
            assert mine[key] == theirs[key], (path, key)
        drop = {"seconds"}
        assert ({k: v for k, v in mine["ground_truth"].items() if k not in drop}
                == {k: v for k, v in theirs["ground_truth"].items() if k not in drop}), path


@pytest.mark.expensive
def test_ray_never_recomputes_a_cached_stage(local_and_ray: tuple[Path, Path]) -> None:
    _, on_ray = local_and_ray
    config = replace(ReproduceConfig.create([LAND], quick=True, progress=False, figures=False), out=on_ray,
                     executor="ray")
    config = replace(config, plans=(replace(config.plans[0], gt_starts=100),))
    again = reproduce(config)
    assert again.all_cached, [s.name for s in again.stages if not s.cached]


@pytest.mark.expensive
def test_sweep_of_existing_checkpoints_on_ray_matches_local(local_and_ray: tuple[Path, Path],
                                                            tmp_path: Path) -> None:
    local, _ = local_and_ray
    run = local / LAND / "model_300"
    common = {"runs": (run,), "episodes": (10, 30), "bounds": ("3sigma", "conformal"), "grids": (31,),
              "gt_starts": 50}
    before = sorted(p.name for p in run.iterdir())
    a = run_sweep(SweepConfig(out=tmp_path / "a", **common))
    b = run_sweep(SweepConfig(out=tmp_path / "b", executor="ray", **common))
    assert len(a.rows) == len(b.rows) == 4 and a.stages_cached == 0
    for ra, rb in zip(a.rows, b.rows, strict=True):
        for key in ("policy", "bound", "grid", "verdict", "safe_fraction", "gt_verdict", "false_safe"):
            assert ra[key] == rb[key], key
        report = json.loads(Path(ra["report"]).read_text())
        assert report["verdict"] == ra["verdict"] and report["bound_kind"] == ra["bound"]
        assert report["grid_shape"] == [31, 31]
    csv = tables.read_csv(a.csv_path)
    assert [r["verdict"] for r in csv] == [r["verdict"] for r in a.rows]
    assert sorted(p.name for p in run.iterdir()) == before  # a sweep never writes into the run folder
    again = run_sweep(SweepConfig(out=tmp_path / "b", executor="ray", **common))
    assert again.stages_cached == again.stages_total
