"""The verifier's subcommands end to end on a tiny run: ``safe-nav run`` and ``safe-nav verify``."""

from __future__ import annotations

import json

import pytest

from verifier.cli import main
from verifier.verify import SafetyReport


def test_run_then_verify_with_other_settings(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    small = ["--grid", "41", "--gt-starts", "60"]
    args = ["run", "SafeLandNav-v0", "--samples", "300", "--episodes", "5", "--out", str(run), *small]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "verdict (augmented learnt model)" in out and "false-safe rate" in out
    first = run / "verify_policy_ep5_grid41" / "report.json"
    assert first.is_file() and (run / "verify_policy_ep5_grid41" / "verification.png").is_file()
    report = SafetyReport.load(first)
    assert report.grid_shape == [41, 41] and report.ground_truth["starts"] == 60
    assert report.verdict in out

    # other settings write beside it, never over it
    assert main(["verify", "--run", str(run), "--policy", "policy_ep5.zip", "--bound", "conformal",
                 "--no-plots", *small]) == 0
    second = run / "verify_policy_ep5_conformal_grid41" / "report.json"
    assert json.loads(second.read_text())["bound_kind"] == "conformal"
    assert SafetyReport.load(first).bound_kind == "3sigma"


def test_verify_without_a_model_says_what_to_do(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="train a model first"):
        main(["verify", "--run", str(tmp_path), "--policy", "policy_ep600.zip"])
