"""The verifier's subcommands end to end on a tiny run: ``safe-nav run`` and ``safe-nav verify``."""

from __future__ import annotations

import json

import pytest

from safe_nav.cli import main
from verifier.report import SafetyReport


@pytest.mark.expensive
def test_run_then_verify_with_other_settings(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    small = ["--grid", "41", "--gt-starts", "60"]
    args = ["run", "SafeLandNav-v0", "--samples", "300", "--episodes", "1,17", "--out", str(run), *small]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "verdict (learnt model's nominal paths)" in out and "false-safe rate" in out
    # the default bound: the trajectory bound of closed-loop episodes in the real env, the folder named
    # with the policy's fingerprint and the ground truth's size
    (folder,) = run.glob("verify_policy_ep17_*_trajectory_grid41_closedloop_gt60")
    first = folder / "report.json"
    assert first.is_file() and (folder / "verification.png").is_file()
    report = SafetyReport.load(first)
    fingerprint = report.fingerprints["policy"][:8]
    assert folder.name == f"verify_policy_ep17_{fingerprint}_trajectory_grid41_closedloop_gt60"
    assert report.bound["source"] == "closed-loop" and (run / "error_bound_policy_ep17.json").is_file()
    assert "bound" in out and "held-out coverage: " in out
    assert " of whole episodes come at most q closer to C than the model" in out
    assert report.grid_shape == [41, 41] and report.ground_truth["sampled_starts"] == 60
    label = "verdict (learnt model's nominal paths)"
    (row,) = [line for line in out.splitlines() if line.startswith(label)]
    assert row[len(label):].split()[0] == report.verdict  # the printed verdict is the report's
    assert report.verdict in ("safe", "unsafe", "inconclusive")

    # other settings write beside it, never over it: the paper's 3-sigma bound of the validation split
    assert main(["verify", "--run", str(run), "--policy", "policy_ep17.zip", "--bound", "3sigma",
                 "--calibration", "validation", "--no-plots", *small]) == 0
    (second,) = run.glob("verify_policy_ep17_*_grid41_gt60_noplots/report.json")
    assert json.loads(second.read_text())["bound_kind"] == "3sigma"
    assert SafetyReport.load(first).bound_kind == "trajectory"

    # a policy file of the same name from elsewhere (another checkpoint) never replaces this report, nor
    # the bound file calibrated for this one
    bound_bytes = (run / "error_bound_policy_ep17.json").read_bytes()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    # policy_ep1 is an earlier checkpoint than ep17: another file under the same name
    (elsewhere / "policy_ep17.zip").write_bytes((run / "policy_ep1.zip").read_bytes())
    assert main(["verify", "--run", str(run), "--policy", str(elsewhere / "policy_ep17.zip"), *small]) == 0
    assert len(list(run.glob("verify_policy_ep17_*_trajectory_grid41_closedloop_gt60"))) == 2
    assert (run / "error_bound_policy_ep17.json").read_bytes() == bound_bytes
    assert len(list(run.glob("error_bound_policy_ep17_*.json"))) == 1  # its own, named by its hash
    assert SafetyReport.load(first).fingerprints == report.fingerprints
    assert (folder / "verification.png").is_file()


def test_verify_without_a_model_says_what_to_do(tmp_path, cli_error) -> None:
    cli_error(["verify", "--run", str(tmp_path), "--policy", "policy_ep600.zip"], "train a model first")


def test_input_files_are_the_run_folders_first(tmp_path, monkeypatch) -> None:
    """--report, --model and --vecnormalize are resolved as --policy is: a relative name the run folder
    holds is the run's file, else the path as given (from the working directory); a missing file names
    both places looked in."""
    from pathlib import Path

    from safe_nav.runs import resolve_in_run, run_input

    run, cwd = tmp_path / "run", tmp_path / "cwd"
    (run / "verify_x").mkdir(parents=True)
    cwd.mkdir()
    (run / "verify_x" / "report.json").write_text("{}")
    (cwd / "mine.json").write_text("{}")
    monkeypatch.chdir(cwd)
    assert run_input(run, "verify_x/report.json", "--report") == run / "verify_x" / "report.json"
    assert run_input(run, "mine.json", "--report") == Path("mine.json")
    assert run_input(run, cwd / "mine.json", "--report") == cwd / "mine.json"  # an absolute path as is
    assert resolve_in_run(run, "policy_ep600.zip") == Path("policy_ep600.zip")
    with pytest.raises(FileNotFoundError, match=r"--report gone\.json: no such file in the run folder "
                       r"\(.*run/gone\.json\) nor in the working directory \(.*cwd/gone\.json\)"):
        run_input(run, "gone.json", "--report")
    with pytest.raises(FileNotFoundError, match=r"--model /nowhere/m\.pt: no such file$"):
        run_input(run, "/nowhere/m.pt", "--model")
