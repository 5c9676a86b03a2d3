"""Issue 20: nothing a user saved is lost, reports that do not hold together are refused, bad inputs
are bounded and end in clear errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import gymnasium as gym
import pytest

import safe_nav_envs  # noqa: F401 (registers the envs)
from safe_nav.cli import main


def digests(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder`` (relative paths)."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def land_run(tmp_path_factory) -> Path:
    """A run folder with 200 collected transitions and a small model (no policy)."""
    run = tmp_path_factory.mktemp("integrity") / "run"
    assert main(["train-model", "--env", "SafeLandNav-v0", "--samples", "200", "--out", str(run),
                 "--hidden", "16", "--ensemble", "1", "--no-progress"]) == 0
    return run


# ------------------------------------------------------------------------------------------ data loss
def test_train_model_never_replaces_a_smaller_data_file(tmp_path, capsys) -> None:
    run = tmp_path / "D"
    assert main(["collect", "--env", "SafeLandNav-v0", "--samples", "120", "--out", str(run),
                 "--no-progress"]) == 0
    before = digests(run)
    capsys.readouterr()
    assert main(["train-model", "--out", str(run), "--env", "SafeLandNav-v0", "--hidden", "8",
                 "--ensemble", "1", "--no-progress"]) == 0
    err = capsys.readouterr()
    assert "holds 120 transitions, fewer than --samples 1000" in err.err
    assert "120 samples" in err.out  # trained on what is there
    after = digests(run)
    assert {k: after[k] for k in before} == before  # data.npz and env_config.json are unchanged


def test_a_failing_safe_set_leaves_the_old_folder_as_it_was(land_run, tmp_path, capsys) -> None:
    from training.error_bound import load as load_bound
    from training.model import LearnedModel
    from verifier.verification import verify

    assert main(["safe-set", "--run", str(land_run), "--grid", "21", "--horizon", "0.5"]) == 0
    folder = land_run / "safe_set"
    before = digests(folder)
    assert "value.png" in before and "safe_set.npz" in before

    env = gym.make("SafeLandNav-v0")
    model = LearnedModel.load(land_run / "model.pt")
    report = verify(env, model, lambda s: s[:, :2] * 0.0, load_bound(land_run / "error_bound.json"), grid=25,
                    horizon=0.5, with_true_dynamics=False)
    report.save(tmp_path / "report.json")
    capsys.readouterr()
    assert main(["safe-set", "--run", str(land_run), "--grid", "21", "--horizon", "0.5", "--report",
                 str(tmp_path / "report.json")]) == 1
    assert "different grids" in capsys.readouterr().err
    assert digests(folder) == before
    assert sorted(p.name for p in land_run.iterdir() if p.name.startswith(".")) == []  # no leftovers

    # a --no-plots rerun replaces the folder whole: no stale figures beside the new S*
    assert main(["safe-set", "--run", str(land_run), "--grid", "23", "--horizon", "0.5", "--no-plots"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["safe_set.json", "safe_set.npz"]


def test_concurrent_swaps_of_one_folder_never_fail(tmp_path) -> None:
    import threading

    from safe_nav_core.io import folder_swap

    out = tmp_path / "report"
    errors: list[BaseException] = []

    def write(k: int) -> None:
        try:
            for i in range(20):
                with folder_swap(out) as tmp:
                    (tmp / "a.txt").write_text(f"{k} {i}")
                    (tmp / "b.txt").write_text(f"{k} {i}")
        except BaseException as err:  # noqa: BLE001
            errors.append(err)

    threads = [threading.Thread(target=write, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert (out / "a.txt").read_text() == (out / "b.txt").read_text()  # never a mix of two writers
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


# ------------------------------------------------------------------------------ report consistency
class _Kinematic:
    """Delta s = dt * v * (cos psi, sin psi): the nominal land kinematics."""

    def __init__(self) -> None:
        from safe_nav_envs.geometry import LAND_GEOMETRY

        self.dt = LAND_GEOMETRY.dt

    def predict(self, states, actions):
        import numpy as np

        v, psi = actions[:, 0], actions[:, 1]
        return self.dt * np.stack([v * np.cos(psi), v * np.sin(psi)], axis=-1)


def _east(states):
    import numpy as np

    return np.tile([1.0, 0.0], (len(states), 1))


@pytest.fixture(scope="module")
def unsafe_report(tmp_path_factory) -> Path:
    """A real "unsafe" report (driving east into obstacle 2), saved."""
    from safe_nav_envs.geometry import LAND_GEOMETRY
    from verifier.verification import verify

    report = verify(LAND_GEOMETRY, _Kinematic(), _east, (0.0, 0.0), grid=41, horizon=5.0,
                    true_step=lambda s, a: s + _Kinematic().predict(s, a))
    assert report.verdict == "unsafe" and report.counterexample is not None and report.safe_fraction < 1
    return report.save(tmp_path_factory.mktemp("reports") / "report.json")


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copy(src, dst / src.name)
    shutil.copy(src.with_suffix(".npz"), dst / src.with_suffix(".npz").name)
    return dst / src.name


def _edit_json(path: Path, **changes) -> None:
    import json

    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


def test_a_verdict_edited_to_safe_is_refused(unsafe_report, tmp_path) -> None:
    from verifier.verification import SafetyReport

    assert SafetyReport.load(unsafe_report).verdict == "unsafe"
    path = _copy(unsafe_report, tmp_path)
    _edit_json(path, verdict="safe")
    with pytest.raises(ValueError, match=rf"{path}: consistency check 'verdict' failed.*counterexample"):
        SafetyReport.load(path)
    _edit_json(path, verdict="safe", counterexample=None, self_checks=[], reasons=[])  # S_unsafe remains
    with pytest.raises(ValueError, match="consistency check 'verdict' failed.*S_unsafe is not empty"):
        SafetyReport.load(path)


def test_edited_arrays_are_refused(unsafe_report, tmp_path) -> None:
    import json

    import numpy as np

    from verifier.report_checks import DIGEST_KEY, array_manifest
    from verifier.verification import SafetyReport

    path = _copy(unsafe_report, tmp_path)
    good = SafetyReport.load(path)
    values = dict(good.values)
    values["brt_union"] = np.abs(values["brt_union"]) + 1.0  # no BRT: every S0 node safe
    values["brt_obstacle2"] = values["brt_union"]
    np.savez_compressed(path.with_suffix(".npz"), **values)
    with pytest.raises(ValueError, match="consistency check 'array digests' failed: array 'brt_obstacle2'"):
        SafetyReport.load(path)
    # the digests rewritten too: the claim no longer follows from the arrays
    data = json.loads(path.read_text())
    data[DIGEST_KEY] = array_manifest(values)
    path.write_text(json.dumps(data))
    match = r"check 'safe_fraction' failed: the report states .* its arrays put (\d+) of \1 S0 nodes"
    with pytest.raises(ValueError, match=match):
        SafetyReport.load(path)
    # an extra (huge) array is never read, and is refused
    np.savez_compressed(path.with_suffix(".npz"), **good.values, extra=np.zeros((3, 3)))
    _edit_json(path, **{DIGEST_KEY: array_manifest(good.values)})
    with pytest.raises(ValueError, match=r"holds arrays the report does not record: \['extra'\]"):
        SafetyReport.load(path)
    np.savez_compressed(path.with_suffix(".npz"), **good.values)
    _edit_json(path, grid_lo=[good.grid_hi[0] + 1.0, good.grid_lo[1]])
    with pytest.raises(ValueError, match="consistency check 'grid bounds' failed"):
        SafetyReport.load(path)
    _edit_json(path, grid_lo=good.grid_lo)
    data = json.loads(path.read_text())
    del data[DIGEST_KEY]
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="records no digests"):
        SafetyReport.load(path)


def test_an_edited_safe_set_report_is_refused(tmp_path) -> None:
    from training.analytic import NominalModel
    from verifier.maximal_safe_set import SafeSetReport, safe_set

    env = gym.make("SafeLandNav-v0")
    rep = safe_set(env, NominalModel(env_id="SafeLandNav-v0"), (0.01, 0.01), grid=21, horizon=0.5)
    path = rep.save(tmp_path / "safe_set.json")
    assert SafeSetReport.load(path).s0_fraction == rep.s0_fraction
    _edit_json(path, s_star_fraction=min(1.0, rep.s_star_fraction + 0.1))
    with pytest.raises(ValueError, match=f"{path}: consistency check 's_star_fraction' failed"):
        SafeSetReport.load(path)


# ------------------------------------------------------------------------------------------ crashes
@pytest.mark.parametrize(("change", "error", "match"), [
    ({"cfl": 0}, ValueError, r"cfl must be a number in \(0, 1\]"),
    ({"cfl": float("nan")}, ValueError, "cfl must be"),
    ({"model": None}, TypeError, "model must be a dynamics model"),
    ({"error_bound": "abc"}, TypeError, "error_bound must be an ErrorBound .* got 'abc'"),
    ({"error_bound": [[0.1, 0.1]]}, ValueError, "error_bound must be one number or one per state dimension"),
    ({"max_seconds": -1}, ValueError, "max_seconds must be"),
])
def test_verify_names_a_bad_argument(change, error, match) -> None:
    from safe_nav_envs.geometry import LAND_GEOMETRY
    from verifier.verification import verify

    args = {"model": _Kinematic(), "policy": _east, "error_bound": (0.01, 0.01)} | change
    with pytest.raises(error, match=f"verify\\(\\): {match}"):
        verify(LAND_GEOMETRY, grid=21, horizon=0.5, **args)
