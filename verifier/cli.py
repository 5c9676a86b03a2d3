"""The ``safe-nav`` command. It sits on top of all three packages; each package adds its own subcommands.

Each command module exposes ``add_commands(subparsers)`` that adds its subparsers and sets
``func`` (a callable taking the parsed ``argparse.Namespace`` and returning an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that contribute subcommands; each defines add_commands(subparsers).
COMMAND_MODULES = (
    "safe_nav_envs.commands",  # envs
    "training.commands",  # collect, train-model, train-policy
    "verifier.commands",  # verify, run, reproduce
    "verifier.safe_set_commands",  # safe-set
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="safe-nav",
        description="Safety verification of model-based RL controllers with HJ reachability.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name != name:  # a real missing dependency inside the module: report it
                raise
            continue
        module.add_commands(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
