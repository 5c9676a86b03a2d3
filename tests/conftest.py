"""Test-session settings: one torch thread (the CI cores are shared), a headless matplotlib."""

import matplotlib
import pytest

matplotlib.use("Agg")


@pytest.fixture(autouse=True, scope="session")
def _single_thread_torch():
    import torch

    torch.set_num_threads(1)
    yield


@pytest.fixture
def cli_error(capsys):
    """``cli_error(argv, match)``: run ``safe-nav argv``, expect it to fail with one error line on stderr
    that matches ``match`` (a regex) and exit code 1; returns that line."""
    import re

    from safe_nav.cli import main

    def run(argv: list[str], match: str) -> str:
        capsys.readouterr()
        code = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 1, (code, err)
        assert len(err) >= 1 and "error:" in err[-1], err
        assert re.search(match, err[-1]), (match, err[-1])
        assert "Traceback" not in "\n".join(err)
        return err[-1]

    return run


@pytest.fixture(scope="session")
def small_run(tmp_path_factory):
    """A small run folder made once per session by ``safe-nav run`` (300 samples, checkpoints after 1 and
    5 SAC episodes, a 41x41 grid, 60 ground-truth starts, no figures), and what that command wrote on
    stdout and stderr: ``(folder, stdout, stderr)``. Its training files are
    shared: verify into it, but change nothing else (copy it first)."""
    import contextlib
    import io

    from safe_nav.cli import main

    run = tmp_path_factory.mktemp("small_run") / "run"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["run", "SafeLandNav-v0", "--samples", "300", "--episodes", "1,5", "--out", str(run),
                     "--grid", "41", "--gt-starts", "60", "--no-plots"])
    assert code == 0, err.getvalue()
    return run, out.getvalue(), err.getvalue()
