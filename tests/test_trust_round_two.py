"""Issue 31: a bound is the bound of the policy it names, nothing a user made is lost, names resolve in
the run folder. Each test fails on the code before the issue's fix."""

from __future__ import annotations

import json
import shutil
import warnings

import pytest

from safe_nav.cli import main
from safe_nav.runs import load_run, resolve_bound
from tests.helpers import tiny_mbrl_run
from training import bound_checks
from training import error_bound as eb

pytestmark = pytest.mark.filterwarnings("ignore")


@pytest.fixture(scope="module")
def tiny_source(tmp_path_factory):
    """A tiny run folder (one model, checkpoints after 1 and 3 episodes) with the closed-loop bound of
    policy_ep3.zip; tests copy it (``tiny``) before changing anything."""
    folder = tmp_path_factory.mktemp("tiny") / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tiny_mbrl_run(folder)
        with load_run(folder) as run:
            resolve_bound(run, run.path / "policy_ep3.zip")
    return folder


@pytest.fixture
def tiny(tiny_source, tmp_path):
    return shutil.copytree(tiny_source, tmp_path / "run")


def _rewrite(path, edit, digest: bool = True) -> None:
    """Apply ``edit`` to a bound file's JSON; ``digest``: recompute its digest (a careful forger), else
    drop it and call it a version-2 file (one of before digests), so that only the other checks can
    catch the edit."""
    payload = json.loads(path.read_text())
    edit(payload)
    payload.pop(bound_checks.DIGEST_KEY, None)
    if digest:
        payload[bound_checks.DIGEST_KEY] = bound_checks.payload_digest(payload)
    else:
        payload["version"] = 2
    path.write_text(json.dumps(payload))


# ------------------------------------------------------------------ 2. a bound is its policy's bound
def test_a_named_kind_refuses_the_bound_file_of_another_policy(tiny) -> None:
    own = tiny / "error_bound_policy_ep3.json"
    shutil.copy(own, tiny / "error_bound_policy_ep1.json")  # a copied file: ep3's bound under ep1's name
    with load_run(tiny) as run:
        assert resolve_bound(run, run.path / "policy_ep3.zip", "conformal")[0].source == "closed-loop"
        with pytest.raises(ValueError, match="another policy file"):
            resolve_bound(run, run.path / "policy_ep1.zip", "conformal")
        shutil.copy(own, tiny / "error_bound.json")  # ... or over the validation split's file
        with pytest.raises(ValueError, match="another policy file"):
            resolve_bound(run, run.path / "policy_ep1.zip", "3sigma", "validation")
        with pytest.raises(ValueError, match="without naming the policy"):
            run.bound("3sigma", calibration="validation")


def test_a_closed_loop_bound_without_a_policy_hash_is_refused(tiny) -> None:
    _rewrite(tiny / "error_bound_policy_ep3.json", lambda p: p.pop("policy_sha256"))
    with load_run(tiny) as run, pytest.raises(ValueError, match="records no policy_sha256"):
        resolve_bound(run, run.path / "policy_ep3.zip", "conformal")


def test_an_onnx_export_beside_the_zip_has_its_own_bound_file(tmp_path) -> None:
    zipped, onnx = tmp_path / "policy_ep600.zip", tmp_path / "policy_ep600.onnx"
    assert eb.policy_bound_name(zipped) == "error_bound_policy_ep600.json"  # unchanged for SB3's zips
    assert eb.policy_bound_name(onnx) != eb.policy_bound_name(zipped)
    zipped.write_bytes(b"zip"), onnx.write_bytes(b"onnx")
    assert eb.closed_loop_path(tmp_path, onnx) != eb.closed_loop_path(tmp_path, zipped)


def _scale_d(kind: str, factor: float):
    def edit(payload):
        payload["bounds"][kind]["d"] = [x * factor for x in payload["bounds"][kind]["d"]]
    return edit


def _set(kind: str, key: str, value):
    def edit(payload):
        payload["bounds"][kind][key] = value
    return edit


def _mean_d(payload):
    payload["bounds"]["conformal"]["coverage"]["mean_d"] = [1.0, 1.0]


EDITS = {
    "d / 100 (conformal)": (_scale_d("conformal", 0.01), "mean_d"),
    "d / 100 (3sigma)": (_scale_d("3sigma", 0.01), "3 std"),
    "mean_d contradicts d": (_mean_d, "mean_d"),
    "one value of d": (_set("conformal", "d", [0.01]), "1 value"),
    "alpha 7.5": (_set("conformal", "alpha", 7.5), "alpha"),
    "n -3": (_set("conformal", "n", -3), "n must be"),
    "n_episodes 0": (_set("local_episode", "n_episodes", 0), "n_episodes"),
    "coverage above 1": (lambda p: p["bounds"]["conformal"]["coverage"].update(step_coverage=1.5),
                         "step_coverage"),
}


@pytest.mark.parametrize("name", sorted(EDITS))
def test_edited_bound_values_are_refused(tiny, name: str) -> None:
    edit, match = EDITS[name]
    path = tiny / "error_bound_policy_ep3.json"
    kind = "local_episode" if "episodes" in name else "conformal"
    pristine = path.read_bytes()
    _rewrite(path, edit, digest=False)  # a file of before the digest: caught by the consistency checks
    with pytest.raises(ValueError, match=match):
        eb.load(path, kind)
    path.write_bytes(pristine)
    payload = json.loads(path.read_text())
    edit(payload)  # edited, digest left as it was
    path.write_text(json.dumps(payload))
    with pytest.raises(ValueError, match="bounds_sha256"):
        eb.load(path, kind)


def test_bound_files_still_load_and_round_trip(tiny) -> None:
    path = tiny / "error_bound_policy_ep3.json"
    payload = json.loads(path.read_text())
    assert payload["version"] == eb.BOUND_VERSION and payload[bound_checks.DIGEST_KEY]
    with load_run(tiny) as run:
        bound = run.bound("conformal", run.path / "policy_ep3.zip", file=path)
    assert bound.coverage["step_coverage"] >= 0.0


def test_deeply_nested_json_names_the_file(tmp_path) -> None:
    path = tmp_path / "error_bound.json"
    path.write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(ValueError, match=r"error_bound\.json.*nested too deeply"):
        eb.load(path)


# ------------------------------------------------------------------ 1. nothing a user made is lost
@pytest.mark.parametrize("target", ["model.pt", "policy_ep3.zip", "data.npz", "error_bound.json",
                                    "env_config.json", "policy_ep1.zip"])
def test_calibrate_out_never_replaces_a_user_file(tiny, cli_error, target: str) -> None:
    before = (tiny / target).read_bytes()
    cli_error(["calibrate", "--run", str(tiny), "--policy", "policy_ep3.zip", "--out", str(tiny / target),
               "--episodes", "4"], "calibrate --out")
    assert (tiny / target).read_bytes() == before


def test_calibrate_out_folder_says_so(tiny, cli_error) -> None:
    cli_error(["calibrate", "--run", str(tiny), "--policy", "policy_ep3.zip", "--out", str(tiny),
               "--episodes", "4"], "a folder; --out names the bound file")


def test_calibrate_of_a_policy_from_elsewhere_keeps_the_runs_bound(tiny, tmp_path) -> None:
    own = tiny / "error_bound_policy_ep3.json"
    before = own.read_bytes()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.copy(tiny / "policy_ep1.zip", elsewhere / "policy_ep3.zip")  # another policy, the same name
    assert main(["calibrate", "--run", str(tiny), "--policy", str(elsewhere / "policy_ep3.zip"),
                 "--episodes", "40"]) == 0
    assert own.read_bytes() == before
    (theirs,) = tiny.glob("error_bound_policy_ep3_*.json")  # the name verify gives it, by its hash
    assert theirs == eb.closed_loop_path(tiny, elsewhere / "policy_ep3.zip")


# ------------------------------------------------------------------ 3. names resolve in --run
def test_a_policy_name_is_the_run_folders_not_the_working_directorys(tiny, tmp_path, monkeypatch) -> None:
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    shutil.copy(tiny / "policy_ep1.zip", cwd / "policy_ep3.zip")
    monkeypatch.chdir(cwd)
    with load_run(tiny) as run:
        assert run.policy_path("policy_ep3.zip") == tiny / "policy_ep3.zip"
