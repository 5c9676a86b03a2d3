"""The ``safe-nav`` command: one parser over the subcommands of :mod:`safe_nav.commands`.

``-v`` / ``-q`` set the log level (INFO by default; ``-v`` DEBUG, and a failing command shows its
traceback; ``-q`` warnings and errors only, and no progress bars). An error after parsing prints one line
on stderr: what is wrong, and what to do about it; the exit code is 1 (130 for Ctrl-C). A run folder the
failed command had just created, and that holds nothing but its env record, is removed. SIGTERM ends a
command as Ctrl-C does (every file being written is removed, nothing is left half-written), with a line
on stderr and the shell's code for it, 143.

Nothing heavy is imported before a command runs: ``safe-nav --help`` loads neither torch nor numba.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import shutil
import signal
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


EXIT_SIGTERM = 128 + signal.SIGTERM  # 143, what a shell reports for a process ended by SIGTERM


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM: the writers clean up on it as on Ctrl-C."""


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated(f"signal {signum}")


def _on_sigterm() -> object:
    """Make SIGTERM raise :class:`Terminated` (the main thread only); returns the previous handler."""
    try:
        return signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread (an embedding application): leave its handler alone
        return None


# options whose value may start with "-" (``--action-rescale -1,1``): argparse would take it for an option
NEGATIVE_VALUE_OPTIONS = ("--action-rescale",)


def join_negative_values(argv: list[str]) -> list[str]:
    """``--action-rescale -1,1`` as ``--action-rescale=-1,1``, which argparse reads as the value."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        value = argv[i + 1] if i + 1 < len(argv) else ""
        if argv[i] in NEGATIVE_VALUE_OPTIONS and value[:1] == "-" and value[1:2] not in ("", "-"):
            out.append(f"{argv[i]}={value}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else list(argv)))
    args.verbosity = args.verbose - args.quiet
    configure_logging(args.verbosity)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    args.created_dirs = []
    previous = _on_sigterm()
    try:
        return int(args.func(args) or 0)
    except Terminated:
        _remove_new_empty_folders(args)
        print(f"safe-nav {args.command}: terminated (SIGTERM); the files being written were removed, the "
              "previous ones are unchanged", file=sys.stderr)
        return EXIT_SIGTERM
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
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
