"""SafeNav environments; importing this package registers them with Gymnasium.

>>> import gymnasium as gym, safe_nav_envs
>>> env = gym.make("SafeLandNav-v0")          # or "safe_nav_envs:SafeLandNav-v0"
"""

import gymnasium

from safe_nav_envs.geometry import AERIAL_GEOMETRY, LAND_GEOMETRY, Ball, Box, Cylinder, NavGeometry

# id -> (entry point, geometry): every SafeNav environment, registered below.
ENV_IDS = {
    "SafeLandNav-v0": ("safe_nav_envs.land_nav:SafeLandNavEnv", LAND_GEOMETRY),
    "SafeAerialNav-v0": ("safe_nav_envs.aerial_nav:SafeAerialNavEnv", AERIAL_GEOMETRY),
}


def _register_envs() -> None:
    for env_id, (entry_point, geometry) in ENV_IDS.items():
        if env_id in gymnasium.registry:  # re-import (e.g. importlib.reload): do not override
            continue
        gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=geometry.max_episode_steps)


_register_envs()

from safe_nav_envs.aerial_nav import SafeAerialNavEnv  # noqa: E402
from safe_nav_envs.base import NavEnv  # noqa: E402
from safe_nav_envs.land_nav import SafeLandNavEnv  # noqa: E402

__all__ = [
    "AERIAL_GEOMETRY",
    "ENV_IDS",
    "LAND_GEOMETRY",
    "Ball",
    "Box",
    "Cylinder",
    "NavEnv",
    "NavGeometry",
    "SafeAerialNavEnv",
    "SafeLandNavEnv",
]
