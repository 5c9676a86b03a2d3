"""The ``safe-nav`` command: one parser over the subcommands of :mod:`safe_nav.commands`.

``-v`` / ``-q`` set the log level (INFO by default; ``-v`` DEBUG, and a failing command shows its
traceback; ``-q`` warnings and errors only, and no progress bars). An error after parsing prints one line
on stderr: what is wrong, and what to do about it; the exit code is 1 (130 for Ctrl-C). A run folder the
failed command had just created, and that holds nothing but its env record, is removed.

Nothing heavy is imported before a command runs: ``safe-nav --help`` loads neither torch nor numba.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import shutil
import sys
import traceback
from pathlib import Path

from safe_nav.options import HelpFormatter

# Modules that contribute subcommands; each defines add_commands(subparsers).
COMMAND_MODULES = (
    "safe_nav.commands.envs",  # envs
    "safe_nav.commands.training",  # collect, train-model, train-policy, calibrate, mbrl
    "safe_nav.commands.verify",  # verify, run
    "safe_nav.commands.safe_set",  # safe-set
    "safe_nav.commands.reproduce",  # reproduce, sweep
    "safe_nav.commands.verify_system",  # verify-system
)


def build_parser() -> argparse.ArgumentParser:
    from safe_nav import __version__

    parser = argparse.ArgumentParser(
        prog="safe-nav",
        description="Safety verification of model-based RL controllers with HJ reachability.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more output: -v debug messages and tracebacks of errors")
    parser.add_argument("-q", "--quiet", action="count", default=0,
                        help="less output: only warnings and errors, no progress bars")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).add_commands(subparsers)
    return parser


class _StderrHandler(logging.StreamHandler):
    """A handler that writes to whatever ``sys.stderr`` is when a message comes (not the stream of the
    moment it was made: a test harness or a notebook may swap it)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def configure_logging(verbosity: int) -> None:
    """Messages of the library and the commands on stderr, at INFO (0), DEBUG (>0) or WARNING (<0)."""
    level = logging.DEBUG if verbosity > 0 else logging.INFO if verbosity == 0 else logging.WARNING
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(message)s" if verbosity <= 0 else
                                           "%(asctime)s %(name)s %(levelname)s: %(message)s"))
    for name in ("safe_nav", "verifier", "training", "safe_nav_envs", "safe_nav_core"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(level)
        logger.propagate = False


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    missing = isinstance(err, (FileNotFoundError, PermissionError)) and err.filename
    if missing and str(err.filename) not in text:
        text += f": {err.filename}"
    return text


def _remove_new_empty_folders(args: argparse.Namespace) -> None:
    """Remove the run folders this command created that hold nothing but their env record."""
    for folder in reversed(getattr(args, "created_dirs", [])):
        folder = Path(folder)
        if folder.is_dir() and {p.name for p in folder.iterdir()} <= {"env_config.json"}:
            shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.verbosity = args.verbose - args.quiet
    configure_logging(args.verbosity)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    args.created_dirs = []
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        _remove_new_empty_folders(args)
        print(f"safe-nav {args.command}: interrupted", file=sys.stderr)
        return 130
    except SystemExit:
        _remove_new_empty_folders(args)
        raise
    except Exception as err:  # every error ends as one line; -v shows the traceback
        _remove_new_empty_folders(args)
        if args.verbosity > 0:
            traceback.print_exc()
        hint = "" if args.verbosity > 0 else " (run with -v for the traceback)"
        print(f"safe-nav {args.command}: error: {_one_line(err)}{hint}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
