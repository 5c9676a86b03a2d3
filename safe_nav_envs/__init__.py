"""SafeNav environments; importing this package registers them with Gymnasium."""

from safe_nav_envs.geometry import AERIAL_GEOMETRY, LAND_GEOMETRY, Ball, Box, Cylinder, NavGeometry

__all__ = ["AERIAL_GEOMETRY", "LAND_GEOMETRY", "Ball", "Box", "Cylinder", "NavGeometry"]
