"""SafeNav verifier: grids, the level-set solver and reachable tubes."""

from verifier.disturbance import Ball, Box
from verifier.grid import Grid
from verifier.solver import ReachResult, brt, frt

__all__ = ["Grid", "brt", "frt", "Box", "Ball", "ReachResult"]
