"""The whole job of ``safe-nav verify`` from Python, as a user writes it: public names only (``safe_nav``,
``verifier``), each step apart, and the same table and JSON summary as the CLI."""

from __future__ import annotations

import json
import shutil

import pytest


@pytest.mark.expensive
def test_calibrate_verify_ground_truth_figures_and_table_from_python(small_run, tmp_path) -> None:
    from safe_nav import (
        calibrate_run,
        check_ground_truth,
        format_report,
        load_run,
        report_summary,
        verify_policy,
    )
    from verifier import SafetyReport, counterexample_trajectories, write_report_figures

    folder = shutil.copytree(small_run[0], tmp_path / "run")
    result, bound_file, policy_path, starts_from, env_id = calibrate_run(folder, "policy_ep5.zip",
                                                                         episodes=40)
    assert bound_file == folder / "error_bound_policy_ep5.json" and starts_from == "S0"
    assert policy_path == folder / "policy_ep5.zip" and env_id == "SafeLandNav-v0"
    assert "trajectory" in result.bounds

    figures_dir = tmp_path / "figures"
    figures_dir.mkdir()
    with load_run(folder) as run:
        policy = run.policy("policy_ep5.zip")
        bound = run.bound("trajectory", "policy_ep5.zip")  # the file calibrate_run wrote
        report = verify_policy(run, policy, bound, grid=41)
        truth = check_ground_truth(run, report, policy, bound, starts=60)
        env = run.env.unwrapped
        paths = counterexample_trajectories(report, env.geometry, policy, run.model, env.true_step,
                                            env.process_actions)
        figures = write_report_figures(report, env.geometry, figures_dir, truth.starts, truth.unsafe,
                                       trajectories=paths)
    assert report.ground_truth["sampled_starts"] == 60
    assert set(paths) == (set() if not report.counterexample else {"model", "true"})
    assert {p.name for p in figures} == {"verification.png", "s_safe.png"}
    assert all(p.is_file() for p in figures)

    table = format_report(report)
    assert table.splitlines()[0].split()[:5] == ["verdict", "(learnt", "model's", "nominal", "paths)"]
    assert report.verdict in table and "false-safe rate" in table
    summary = report_summary(report, tmp_path / "report.json")
    assert summary["verdict"] == report.verdict and summary["report"] == str(tmp_path / "report.json")
    assert summary["ground_truth"]["starts"] == report.ground_truth["starts"]
    json.dumps(summary, allow_nan=False)  # plain JSON: no NaN
    reloaded = SafetyReport.load(report.save(tmp_path / "report.json"))
    assert format_report(reloaded) == table  # the table is the saved report's too


def test_the_steps_have_public_documented_names() -> None:
    import inspect

    import safe_nav
    import verifier

    for package, names in ((safe_nav, ("calibrate_run", "check_ground_truth", "format_report", "load_run",
                                       "report_summary", "safe_set_run", "verify_policy")),
                           (verifier, ("counterexample_trajectories", "write_report_figures"))):
        for name in names:
            obj = getattr(package, name)
            assert name in package.__all__ and inspect.getdoc(obj), (package.__name__, name)
    for fn in (verifier.counterexample_trajectories, verifier.write_report_figures, safe_nav.format_report):
        assert "Args:" in inspect.getdoc(fn) and "Returns:" in inspect.getdoc(fn), fn.__name__
