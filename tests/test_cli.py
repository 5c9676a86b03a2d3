"""The ``safe-nav`` CLI as its users meet it: help, version, errors, verbosity, files it leaves behind."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from safe_nav.cli import build_parser, main
from safe_nav_core.io import atomic_write_text, new_dir


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_help_loads_neither_torch_nor_numba() -> None:
    code = ("import sys\nfrom safe_nav.cli import main\ntry:\n    main(['--help'])\n"
            "except SystemExit:\n    pass\n"
            "print(sorted(m for m in ('torch', 'numba', 'stable_baselines3', 'ray') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_version(capsys) -> None:
    from safe_nav import __version__

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"safe-nav {__version__}"


def _choices(parser: argparse.ArgumentParser, option: str) -> tuple[str, ...] | None:
    action = next((a for a in parser._actions if option in a.option_strings), None)
    return None if action is None or action.choices is None else tuple(action.choices)


def test_the_cli_lists_the_registries_names() -> None:
    """Every --scheme and --bound choice comes from its registry: a new scheme or bound kind is added in
    the module that defines it (verifier.levelset.schemes, training.error_bound) and nowhere else."""
    from training import error_bound
    from verifier.levelset import schemes

    subs = _subparsers(build_parser())
    with_scheme = {name for name, sub in subs.items() if _choices(sub, "--scheme") is not None}
    assert {"verify", "run", "safe-set"} <= with_scheme
    for name in with_scheme:
        assert _choices(subs[name], "--scheme") == schemes.NAMES == tuple(schemes.SCHEMES), name
    assert _choices(subs["safe-set"], "--bound") == error_bound.KINDS == tuple(error_bound.BOUND_KINDS)
    for name in ("verify", "run"):
        assert _choices(subs[name], "--bound") == ("calibrated", *error_bound.KINDS,
                                                   error_bound.TRAJECTORY_KIND), name
    assert error_bound.FILE_KINDS == (*error_bound.KINDS, error_bound.TRAJECTORY_KIND)
    assert {m.NAME for m in schemes.SCHEMES.values()} == set(schemes.NAMES)


def test_every_option_has_help_and_shows_its_default() -> None:
    for name, sub in _subparsers(build_parser()).items():
        text = sub.format_help()
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, (name, action.dest)
            if action.help != argparse.SUPPRESS and isinstance(action.default, (int, float, str)) \
                    and not isinstance(action.default, bool) and action.option_strings \
                    and not isinstance(action, argparse._CountAction):
                assert f"(default: {action.default})" in " ".join(text.split()), (name, action.dest)


@pytest.mark.parametrize("command", [["run", "SafeLandNav-v0"], ["train-policy"], ["mbrl"]])
def test_episodes_is_validated_the_same_everywhere(command: list[str], capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main([*command, "--episodes", "100,x"])
    assert exc.value.code == 2
    assert "--episodes must be comma-separated integers, got '100,x'" in capsys.readouterr().err


def test_an_error_is_one_line_and_v_shows_the_traceback(tmp_path: Path, capsys, cli_error) -> None:
    cli_error(["verify", "--run", str(tmp_path / "nope")], "run folder .* not found")
    assert main(["-v", "verify", "--run", str(tmp_path / "nope")]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("safe-nav verify: error:")


def test_a_failed_command_leaves_no_empty_run_folder(tmp_path: Path, cli_error) -> None:
    out = tmp_path / "new-run"
    cli_error(["train-policy", "--model", str(tmp_path / "missing.pt"), "--out", str(out)],
              "model file not found")
    assert not out.exists()
    kept = tmp_path / "kept"  # a folder that was there before is never removed
    kept.mkdir()
    cli_error(["train-policy", "--model", str(tmp_path / "missing.pt"), "--out", str(kept)],
              "model file not found")
    assert kept.is_dir()


@pytest.mark.parametrize("mask, file_mode, dir_mode", [(0o022, 0o644, 0o755), (0o077, 0o600, 0o700)])
def test_artefacts_follow_the_umask(tmp_path: Path, mask: int, file_mode: int, dir_mode: int) -> None:
    old = os.umask(mask)
    try:
        path = atomic_write_text(tmp_path / "a.json", "{}")
        folder = new_dir(tmp_path, prefix="report.")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == file_mode
    assert folder.stat().st_mode & 0o777 == dir_mode
