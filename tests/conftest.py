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
