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
