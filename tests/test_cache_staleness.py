"""Stage keys carry the version of the code they run: an edit to a source file redoes its stages.

The packages are copied into a temporary folder and the quick land plan's stage configs (what, with the
input hashes, makes each stage's key) are computed by a fresh interpreter that imports the copy; then one
file of the copy is edited and they are computed again.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safe_nav", "safe_nav_core", "safe_nav_envs", "training", "verifier")

KEYS = """
import hashlib, json, sys
import safe_nav
assert safe_nav.__file__.startswith(sys.argv[1]), safe_nav.__file__
from safe_nav.reproduction import LAND, ReproduceConfig
from safe_nav.reproduction.cache import canonical
from safe_nav.reproduction.stages import build_stages
config = ReproduceConfig.create([LAND], quick=True, out=sys.argv[2])
print(json.dumps({s.name.split("/", 1)[-1]: hashlib.sha256(canonical(s.config).encode()).hexdigest()
                  for s in build_stages(config)}))
"""


@pytest.fixture(scope="module")
def copy(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("project")
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, root / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _keys(root: Path) -> dict[str, str]:
    env = {"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin", "HOME": str(root)}
    out = subprocess.run([sys.executable, "-c", KEYS, str(root), str(root / "results")], env=env,
                         capture_output=True, text=True, check=True, cwd=root)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _changed(before: dict[str, str], after: dict[str, str]) -> set[str]:
    assert before.keys() == after.keys()
    return {name for name in before if before[name] != after[name]}


def _edit(path: Path) -> None:
    path.write_text(path.read_text() + "\n# an edit\n")


def test_every_stage_key_names_the_code_it_runs(tmp_path: Path) -> None:
    """In process (the fast lane's check): the training stages hash the training packages, the stages that
    verify the verifier's too, each with its own functions and the library versions (the figures stage:
    the hash of its plotting code)."""
    from safe_nav.reproduction import LAND, ReproduceConfig
    from safe_nav.reproduction.cache import source_hash
    from safe_nav.reproduction.stages import build_stages

    stages = build_stages(ReproduceConfig.create([LAND], quick=True, out=tmp_path / "results"))
    kinds = {s.name.rsplit("/", 1)[-1].split("_ep")[0].split("_goal")[0] for s in stages}
    assert {"data", "model", "policy", "verify", "ground_truth", "calibrate"} <= kinds
    for stage in stages:
        code = stage.config["code"]
        kind = stage.name.rsplit("/", 1)[-1]
        if kind == "figures":
            assert isinstance(code, str) and len(code) == 16
            continue
        verifies = kind.startswith(("verify", "ground_truth", "safe_set"))
        assert ("verifier" in code["packages"]) == verifies, stage.name
        assert {"safe_nav_core", "safe_nav_envs", "training"} <= set(code["packages"]), stage.name
        assert code["functions"] and code["libraries"]["numpy"] != "absent", stage.name
        assert all(code["packages"][p] == source_hash(p)[:16] for p in code["packages"])


@pytest.mark.expensive
def test_nothing_edited_nothing_changes(copy: Path) -> None:
    assert _changed(_keys(copy), _keys(copy)) == set()


@pytest.mark.expensive
def test_a_verifier_edit_redoes_verification_and_ground_truth_only(copy: Path) -> None:
    before = _keys(copy)
    _edit(copy / "verifier" / "levelset" / "hamiltonian.py")
    changed = _changed(before, _keys(copy))
    verifier_stages = {n for n in before if any(k in n for k in ("verify_", "ground_truth_", "safe_set"))}
    assert changed == verifier_stages, changed  # not data, model, policy, calibration or figures
    assert changed and not any("calibrate_" in n for n in changed)


@pytest.mark.expensive
def test_a_training_edit_redoes_the_training_stages_and_all_after_them(copy: Path) -> None:
    before = _keys(copy)
    _edit(copy / "training" / "model.py")
    changed = _changed(before, _keys(copy))
    assert {"model_300/data", "model_300/model", "model_300/policy"} <= changed
    assert {n for n in before if "verify_ep" in n} <= changed  # the verifier runs the model's code


@pytest.mark.expensive
def test_a_plotting_edit_redoes_the_figures_never_the_training(copy: Path) -> None:
    before = _keys(copy)
    _edit(copy / "verifier" / "plots.py")
    changed = _changed(before, _keys(copy))
    assert "figures" in changed
    assert {"model_300/data", "model_300/model", "model_300/policy"}.isdisjoint(changed)
