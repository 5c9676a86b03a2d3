"""The verifier's subcommands end to end on a tiny run: ``safe-nav run`` and ``safe-nav verify``."""

from __future__ import annotations

import json

from safe_nav.cli import main
from verifier.verification import SafetyReport


def test_run_then_verify_with_other_settings(tmp_path, capsys) -> None:
    run = tmp_path / "run"
    small = ["--grid", "41", "--gt-starts", "60"]
    args = ["run", "SafeLandNav-v0", "--samples", "300", "--episodes", "1,5", "--out", str(run), *small]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "verdict (augmented learnt model)" in out and "false-safe rate" in out
    (folder,) = run.glob("verify_policy_ep5_*_grid41")  # the name carries the policy's fingerprint
    first = folder / "report.json"
    assert first.is_file() and (folder / "verification.png").is_file()
    report = SafetyReport.load(first)
    assert folder.name == f"verify_policy_ep5_{report.fingerprints['policy'][:8]}_grid41"
    assert report.grid_shape == [41, 41] and report.ground_truth["sampled_starts"] == 60
    assert report.verdict in out and report.verdict in ("safe", "unsafe", "inconclusive")

    # other settings write beside it, never over it
    assert main(["verify", "--run", str(run), "--policy", "policy_ep5.zip", "--bound", "conformal",
                 "--no-plots", *small]) == 0
    (second,) = run.glob("verify_policy_ep5_*_conformal_grid41/report.json")
    assert json.loads(second.read_text())["bound_kind"] == "conformal"
    assert SafetyReport.load(first).bound_kind == "3sigma"

    # a policy file of the same name from elsewhere (another checkpoint) never replaces this report
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "policy_ep5.zip").write_bytes((run / "policy_ep1.zip").read_bytes())
    assert main(["verify", "--run", str(run), "--policy", str(elsewhere / "policy_ep5.zip"), *small]) == 0
    assert len(list(run.glob("verify_policy_ep5_*_grid41"))) == 2
    assert SafetyReport.load(first).fingerprints == report.fingerprints
    assert (folder / "verification.png").is_file()


def test_verify_without_a_model_says_what_to_do(tmp_path, cli_error) -> None:
    cli_error(["verify", "--run", str(tmp_path), "--policy", "policy_ep600.zip"], "train a model first")
