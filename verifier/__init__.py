"""SafeNav verifier: grids, the level-set solver, reachable tubes, verdicts and the safe-start wrappers.

``verifier.levelset`` is the solver core (grids, disturbances, schemes, ``SolverSettings``, ``brt`` and
``frt`` with their numba and torch backends), which imports nothing else of the verifier; the modules
beside it build the verification (``problem``, ``verification``, ``verdict``, ``report``), the maximal
safe set and the wrappers on it.

The public names below are imported on first use (PEP 562), so that importing a submodule, or running
``safe-nav --help``, does not load numba, torch or Gymnasium.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

from safe_nav_core.lazy import lazy_exports

# public name -> the module that defines it
_EXPORTS = {
    "DisturbanceBall": "verifier.levelset.disturbance",
    "DisturbanceBox": "verifier.levelset.disturbance",
    "NodeBox": "verifier.levelset.disturbance",
    "Grid": "verifier.levelset.grid",
    "ReachResult": "verifier.levelset.solver",
    "SolverSettings": "verifier.levelset.settings",
    "brt": "verifier.levelset.solver",
    "frt": "verifier.levelset.solver",
    "SafetyReport": "verifier.report",
    "verify": "verifier.verification",
    "EmptySafeSetError": "verifier.wrapper",
    "UnprovenReportError": "verifier.wrapper",
    "UnprovenReportWarning": "verifier.wrapper",
    "VerifiedPolicy": "verifier.wrapper",
    "SafeSetReport": "verifier.maximal_safe_set",
    "safe_set": "verifier.maximal_safe_set",
    "SafetyShield": "verifier.shield",
    "counterexample_trajectories": "verifier.ground_truth",
    "write_report_figures": "verifier.plots",
}

__all__ = [
    "Grid", "brt", "frt", "SolverSettings", "DisturbanceBox", "DisturbanceBall", "NodeBox", "ReachResult",
    "verify", "SafetyReport", "VerifiedPolicy", "EmptySafeSetError", "UnprovenReportError",
    "UnprovenReportWarning",
    "safe_set", "SafeSetReport", "SafetyShield", "counterexample_trajectories", "write_report_figures",
]

if TYPE_CHECKING:  # for type checkers and IDEs: the eager imports
    from verifier.ground_truth import counterexample_trajectories
    from verifier.levelset.disturbance import DisturbanceBall, DisturbanceBox, NodeBox
    from verifier.levelset.grid import Grid
    from verifier.levelset.settings import SolverSettings
    from verifier.levelset.solver import ReachResult, brt, frt
    from verifier.maximal_safe_set import SafeSetReport, safe_set
    from verifier.plots import write_report_figures
    from verifier.report import SafetyReport
    from verifier.shield import SafetyShield
    from verifier.verification import verify
    from verifier.wrapper import EmptySafeSetError, UnprovenReportError, UnprovenReportWarning, VerifiedPolicy


_lazy_getattr, __dir__ = lazy_exports("verifier", _EXPORTS, globals())
# Renamed public names -> their new names (a DeprecationWarning on use): the disturbance sets were
# ``Box`` / ``Ball``, the names of safe_nav_envs' obstacle shapes.
_RENAMED = {"Box": "DisturbanceBox", "Ball": "DisturbanceBall"}


def __getattr__(name: str) -> Any:
    new = _RENAMED.get(name)
    if new is not None:
        warnings.warn(f"verifier.{name} is deprecated: use verifier.{new} (the disturbance set; "
                      f"safe_nav_envs.{name} is the obstacle shape)", DeprecationWarning, stacklevel=2)
        return _lazy_getattr(new)
    return _lazy_getattr(name)
