"""The CLI's options that several commands take: one parser and one validator for each.

Every subcommand is made by :func:`add_parser`, which shows each option's default in its help
(``argparse.ArgumentDefaultsHelpFormatter``); a validator raises ``argparse.ArgumentTypeError`` with a
message that names the option and the value, so a bad value is a one-line usage error.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from training import error_bound
from verifier.levelset import schemes as scheme_registry

if TYPE_CHECKING:
    from verifier import SolverSettings

DEFAULT_ENV = "SafeLandNav-v0"
# The lists of names come from their registries (a new scheme or bound kind is added there only):
SCHEMES = scheme_registry.NAMES  # verifier.levelset.schemes: the upwind schemes (numba is not imported)
BOUND_KINDS = error_bound.KINDS  # training.error_bound.BOUND_KINDS: the per-step boxes
DEFAULT_BOUND_KIND = error_bound.DEFAULT_KIND
TRAJECTORY_BOUND = error_bound.TRAJECTORY_KIND  # whole closed-loop episodes against the model's path
# verify / run: "trajectory" (the default) and "calibrated" (a per-step box) come from the policy's
# closed-loop episodes (safe_nav.runs.resolve_bound)
VERIFY_BOUNDS = ("calibrated", *BOUND_KINDS, TRAJECTORY_BOUND)
BOUND_COVERAGE_TARGET = 0.95  # the share of held-out closed-loop steps a bound should cover
DTYPES = ("float32", "float64")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults in the help (where there is one to show: not for flags, counters or a None default, whose
    help says what "none given" means), descriptions as written."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        hidden = action.default is None or action.default is False or action.default == argparse.SUPPRESS
        if hidden or isinstance(action, argparse._CountAction):
            return action.help
        return super()._get_help_string(action)


def add_parser(subparsers: argparse._SubParsersAction, name: str, help: str, **kwargs: Any
               ) -> argparse.ArgumentParser:
    """A subcommand parser with the CLI's help formatter."""
    kwargs.setdefault("description", help[:1].upper() + help[1:] + ".")
    parser = subparsers.add_parser(name, help=help, formatter_class=HelpFormatter, **kwargs)
    # -v / -q after the command too (SUPPRESS: not given here, the ones before the command stand)
    parser.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                        help="more output: debug messages and tracebacks of errors")
    parser.add_argument("-q", "--quiet", action="count", default=argparse.SUPPRESS,
                        help="less output: only warnings and errors, no progress bars")
    return parser


# ------------------------------------------------------------------------------------------ validators
def _integer(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be an integer, not {text!r}") from None


def positive_int(text: str) -> int:
    value = _integer(text, "the value")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    value = _integer(text, "the value")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected 0 or a positive integer, got {text!r}")
    return value


def episodes_list(text: str) -> tuple[int, ...]:
    """``100,300,600``: the policy checkpoints, positive episode counts."""
    try:
        values = tuple(int(x) for x in str(text).split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--episodes must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"--episodes must be positive integers, got {text!r}")
    return values


def probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), not {text!r}") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}")
    return value


def grid_nodes(text: str) -> int:
    """``--grid N``: nodes per dimension, at least 8."""
    value = _integer(text, "--grid (a number of nodes per dimension, or 'auto')")
    if value < 8:
        raise argparse.ArgumentTypeError(f"--grid needs at least 8 nodes per dimension, got {value}")
    return value


def grid_option(text: str) -> int | str:
    """``--grid N`` or ``--grid auto`` (refine until conclusive)."""
    return "auto" if text == "auto" else grid_nodes(text)


def device_option(text: str) -> str:
    """``cpu`` (numba), ``cuda`` or ``cuda:N`` (torch on that GPU)."""
    if text == "cpu" or text == "cuda" or (text.startswith("cuda:") and text[5:].isdigit()):
        return text
    raise argparse.ArgumentTypeError(f"--device must be cpu, cuda or cuda:N, not {text!r}")


# ------------------------------------------------------------------------------------------ options
def add_env_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("--env-config", dest="env_config_file", metavar="FILE.json", type=Path, default=None,
                   help="env configuration (gym.make keywords as JSON, or an env_config.json record); "
                   "none: the env's defaults")


def add_seed(p: argparse.ArgumentParser, help: str = "seed") -> None:
    p.add_argument("--seed", type=non_negative_int, default=0, help=help)


def add_threads(p: argparse.ArgumentParser) -> None:
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (1 is fastest on shared "
                   "cores)")


def add_episodes(p: argparse.ArgumentParser, default: tuple[int, ...] = (100, 300, 600)) -> None:
    p.add_argument("--episodes", type=episodes_list, default=default, metavar="N[,N...]",
                   help="policy checkpoints: episodes of SAC in the learnt model")


def add_solver(p: argparse.ArgumentParser) -> None:
    """How the level-set solver runs: upwind scheme, device and dtype (the CUDA path needs torch+CUDA)."""
    p.add_argument("--scheme", default=scheme_registry.DEFAULT, choices=SCHEMES,
                   help="upwind scheme of the solver")
    p.add_argument("--device", type=device_option, default="cpu",
                   help="cpu (numba kernels) or cuda[:N] (torch kernels on a GPU)")
    p.add_argument("--dtype", choices=DTYPES, default="float32", help="floating point type of the solve")


def solver_settings(args: argparse.Namespace) -> SolverSettings:
    """The ``SolverSettings`` of the options :func:`add_solver` added."""
    from verifier import SolverSettings

    return SolverSettings(scheme=args.scheme, device=args.device, dtype=args.dtype)


def add_progress(p: argparse.ArgumentParser) -> None:
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress: bars in a terminal, else a log line at every tenth of a long phase "
                   "(none given: on unless -q)")


def progress_of(args: argparse.Namespace) -> bool:
    """``--progress`` / ``--no-progress`` as given, else on unless ``-q``: bars when stderr is a terminal,
    progress lines in the log otherwise (``safe_nav_core.progress``)."""
    if getattr(args, "progress", None) is not None:
        return bool(args.progress)
    return getattr(args, "verbosity", 0) >= 0


def resolve_env(args: argparse.Namespace) -> None:
    """Set ``args.env`` (``--env``, else the env id of the ``--env-config`` file, else the default) and
    ``args.env_config`` (the full configuration from ``--env-config``, or None: the defaults)."""
    from safe_nav_envs.config import env_config, load_env_config

    path = getattr(args, "env_config_file", None)
    config = None
    if path:
        file_env, config = load_env_config(path, getattr(args, "env", None))
        args.env = getattr(args, "env", None) or file_env or DEFAULT_ENV
        try:
            config = env_config(args.env, config)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from err
    elif getattr(args, "env", None) is None:
        args.env = DEFAULT_ENV
    args.env_config = config


def add_ensemble(p: argparse.ArgumentParser, default: int, help: str | None = None) -> None:
    """``--ensemble E``: the learnt model's members."""
    p.add_argument("--ensemble", type=positive_int, default=default,
                   help=help or "ensemble members; their spread scales the local bound (1: one model)")
