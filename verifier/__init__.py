"""SafeNav verifier: grids, the level-set solver, reachable tubes, verdicts and the safe-start wrapper."""

from verifier.disturbance import Ball, Box
from verifier.grid import Grid
from verifier.solver import ReachResult, brt, frt
from verifier.verify import SafetyReport, verify
from verifier.wrapper import EmptySafeSetError, VerifiedPolicy

__all__ = [
    "Grid", "brt", "frt", "Box", "Ball", "ReachResult",
    "verify", "SafetyReport", "VerifiedPolicy", "EmptySafeSetError",
]
