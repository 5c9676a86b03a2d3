"""Sweep files: what they expand to, and how a bad one is refused (nothing is trained here)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safe_nav.reproduction.plan import LAND
from safe_nav.reproduction.sweep import SweepConfig

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sweep.yaml"


def test_the_example_expands_to_every_combination(tmp_path: Path) -> None:
    config = SweepConfig.load(EXAMPLE)
    assert config.envs == (LAND,) and config.seeds == (0, 1) and config.bounds == ("3sigma", "local")
    configs = config.reproduce_configs()
    assert [c.seeds.data for c in configs] == [0, 1]
    plans = configs[0].plans
    assert [(p.bound_kind, p.grid, p.tag) for p in plans] == [("3sigma", 201, ""), ("local", 201, "_local")]
    assert all(p.samples == (300, 1000) and p.episodes == (100, 600) for p in plans)
    assert all(not p.baselines and not p.variants and p.safe_set_grid is None for p in plans)
    from safe_nav.reproduction.stages import merge_stages, plan_stages

    stages = merge_stages([s for c in configs for p in c.plans
                           for s in plan_stages(p, c.out, c.seeds, figures=False, prefix=c.stage_prefix)])
    names = [s.name for s in stages]
    assert len(names) == len(set(names)) and names[0] == "seed0/SafeLandNav-v0/model_300/data"
    # per seed: 2 models x (data, model, policy) shared by both bounds; 2 x 2 x 2 verify + ground truth
    assert len(stages) == 2 * (2 * 3 + 2 * 2 * 2 * 2)
    assert {s.folder for s in stages if s.name.endswith("/verify_ep100_local")} == {
        config.out / f"seed{k}" / LAND / f"model_{n}" / "verify_ep100_local"
        for k in (0, 1) for n in (300, 1000)}


@pytest.mark.parametrize("text, match", [
    ("envs: [SafeLandNav-v0]\nsampels: [300]\n", "unknown sweep settings \\['sampels'\\]"),
    ("envs: [SafeLandNav-v0]\nbounds: [5sigma]\n", "bounds \\['5sigma'\\] unknown"),
    ("envs: [SafeLandNav-v0]\ngrids: [4]\n", "grids must be null or integers >= 8"),
    ("envs: [Nope-v0]\n", "unknown env 'Nope-v0'"),
    ("samples: [300]\n", "needs envs .* or runs"),
    ("envs: [SafeLandNav-v0]\ngt_starts: many\n", "gt_starts must be a non-negative integer"),
    ("envs: [SafeLandNav-v0]\nscheme: weno9\n", "scheme must be one of"),
    ("- just\n- a list\n", "mapping of settings"),
    ("envs: [SafeLandNav-v0\n", "not a valid sweep file"),
    ("!!python/object/apply:os.system ['echo pwned']\n", "not a valid sweep file"),
])
def test_a_bad_sweep_file_is_refused_naming_the_file(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "sweep.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as err:
        SweepConfig.load(path)
    assert str(path) in str(err.value)


def test_json_sweep_and_missing_run_folder(tmp_path: Path) -> None:
    path = tmp_path / "sweep.json"
    path.write_text(json.dumps({"runs": ["nope"], "bounds": ["3sigma"]}))
    with pytest.raises(FileNotFoundError, match="has no model.pt"):
        SweepConfig.load(path)


def test_the_cli_reports_a_bad_sweep_file_in_one_line(tmp_path: Path, cli_error) -> None:
    path = tmp_path / "sweep.yaml"
    path.write_text("envs: [SafeLandNav-v0]\nseeds: [-1]\n")
    cli_error(["sweep", "--config", str(path)], "seeds must be a non-empty list of non-negative integers")
