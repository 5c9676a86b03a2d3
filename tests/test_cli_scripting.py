"""``safe-nav verify``/``run`` in scripts: ``--fail-on``, ``--json`` and progress lines without a terminal."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
from scipy.stats import beta

from safe_nav.cli import main
from safe_nav.commands.verify import EXIT_VERDICT, fails
from safe_nav_core.progress import ProgressLines, progress_bar


@pytest.mark.parametrize(("verdict", "fail_on", "expected"), [
    ("unsafe", "unsafe", True), ("inconclusive", "unsafe", False), ("safe", "unsafe", False),
    ("unsafe", "inconclusive", True), ("inconclusive", "inconclusive", True), ("safe", "inconclusive", False),
    ("unsafe", "never", False), ("inconclusive", "never", False), ("safe", "never", False),
])
def test_fail_on_is_at_or_below_the_level(verdict: str, fail_on: str, expected: bool) -> None:
    assert fails(verdict, fail_on) is expected
    with pytest.raises(ValueError):
        fails(verdict, "sometimes")


def test_fail_on_is_a_choice(cli_error, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["verify", "--run", "x", "--fail-on", "sometimes"])
    assert exit_.value.code == 2 and "invalid choice" in capsys.readouterr().err


@pytest.mark.expensive
def test_json_on_stdout_table_on_stderr_and_the_exit_code(small_run, capsys) -> None:
    run, run_out, _ = small_run
    assert "verdict (learnt model's nominal paths)" in run_out  # without --json the table is on stdout
    capsys.readouterr()
    small = ["--grid", "41", "--no-plots", "--json"]
    code = main(["verify", "--run", str(run), "--policy", "policy_ep5.zip", "--gt-starts", "20", *small,
                 "--fail-on", "inconclusive"])
    out, err = capsys.readouterr()
    assert len(out.strip().splitlines()) == 1  # one JSON object, nothing else
    summary = json.loads(out)
    for key in ("verdict", "route", "reasons", "safe_fraction", "report", "ground_truth", "counterexample"):
        assert key in summary, key
    assert summary["verdict"] in ("unsafe", "inconclusive", "safe")
    assert code == (EXIT_VERDICT if summary["verdict"] != "safe" else 0)
    assert Path(summary["report"]).is_file()
    report = json.loads(Path(summary["report"]).read_text())
    assert summary["verdict"] == report["verdict"] and summary["safe_fraction"] == report["safe_fraction"]
    gt = summary["ground_truth"]
    assert gt["sampled_starts"] == 20 and gt["starts"] == 20 + gt["known_starts"]
    assert gt["verdict"] == report["ground_truth"]["verdict"]
    assert "verdict (learnt model's nominal paths)" in err and "report: " in err  # the table: stderr
    # what holds for the real robot: k collisions in N i.i.d. real episodes, Clopper-Pearson at 95 %
    claim = summary["real_system"]
    assert claim == report["real_system"] and {"episodes", "collisions", "epsilon_95", "source"} <= set(claim)
    k, n = claim["collisions"], claim["episodes"]
    assert n == sum(p["episodes"] for p in claim["parts"]) and "ground truth" in claim["source"]
    assert claim["epsilon_95"] == pytest.approx(1.0 if k == n else beta.ppf(0.95, k + 1, n - k), rel=1e-12)
    assert summary["guarantee"]["kind"] == "probabilistic" and "real system" in err
    # without --gt-starts the ground-truth figures are null
    assert main(["verify", "--run", str(run), "--policy", "policy_ep1.zip", "--gt-starts", "0", *small,
                 "-q"]) == 0  # --fail-on never (the default): exit 0
    assert json.loads(capsys.readouterr().out)["ground_truth"] is None


@pytest.mark.expensive
def test_progress_lines_without_a_terminal(small_run) -> None:
    _, _, err = small_run  # the fixture's stderr is not a terminal
    for phase in ("SAC in the learnt model: done", "FRT learnt model (weno5): done",
                  "BRT obstacle 1, learnt model (weno5): done",
                  "BRT union of obstacles, learnt model (weno5)",
                  "counterexample search and self-checks (learnt model): done",
                  "FRT true dynamics (weno5): done", "ground truth (60 starts"):
        assert phase in err, phase
    assert "\r" not in err and "brt weno5" not in err  # no redrawn bars, no FRT labelled as a BRT


def test_progress_lines_come_at_tenths() -> None:
    lines: list[str] = []

    class Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            lines.append(record.getMessage())

    logger = logging.getLogger("test_progress_lines")
    logger.addHandler(Collect())
    logger.setLevel(logging.INFO)
    logger.propagate = False
    bar = ProgressLines(100, "solve", "step", min_seconds=0.0, logger=logger)
    for _ in range(100):
        bar.update(1)
    bar.close()
    assert lines[0].startswith("solve: 10/100 step (10%)") and len(lines) == 10  # 9 tenths, then the end
    assert lines[-1].startswith("solve: done, 100 step in")
    lines.clear()
    quick = ProgressLines(100, "quick", "step", logger=logger)  # a phase of under MIN_SECONDS: its end only
    quick.update(100)
    quick.close()
    assert len(lines) == 1 and lines[0].startswith("quick: done")
    assert progress_bar(5, "off", enabled=False).update(1) is None


def test_a_long_phase_says_where_it_is_at_least_every_interval(monkeypatch, capsys) -> None:
    """A phase without steps (the counterexample search, the self-checks) prints a line while it runs, so
    a long verification is never silent for longer than ``EVERY_SECONDS``."""
    import time as clock

    from safe_nav_core import progress

    monkeypatch.setattr(progress, "EVERY_SECONDS", 0.05)
    monkeypatch.setattr(progress, "interactive", lambda: False)
    with progress.phase("search"):
        clock.sleep(0.3)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "search: started" and lines[-1].startswith("search: done in")
    assert sum("search: still running" in line for line in lines) >= 3


def test_an_interrupted_solve_says_where_it_stopped_never_done(monkeypatch, capsys) -> None:
    """Ctrl-C in a solve: its progress line says it stopped (and at which step), not "done, 1 step"."""
    import numpy as np

    from safe_nav_core import progress
    from verifier.levelset import solver
    from verifier.levelset.grid import Grid

    monkeypatch.setattr(progress, "interactive", lambda: False)

    def interrupted(prob, threads):
        prob.bar.update(3)
        raise KeyboardInterrupt

    monkeypatch.setattr(solver, "_run_numba", interrupted)
    grid = Grid.from_bounds(lo=(-1.0, -1.0), hi=(1.0, 1.0), shape=(21, 21))
    field = np.zeros((*grid.shape, 2))
    field[..., 0] = 1.0
    with pytest.raises(KeyboardInterrupt):
        solver.brt(grid, field, np.linalg.norm(grid.points, axis=-1) - 0.5, 1.0, progress="BRT test")
    err = capsys.readouterr().err
    assert "BRT test (weno5): stopped by KeyboardInterrupt at 3/" in err and "done" not in err
    with pytest.raises(KeyboardInterrupt), progress.phase("search"):
        raise KeyboardInterrupt
    assert "search: stopped by KeyboardInterrupt" in capsys.readouterr().err

