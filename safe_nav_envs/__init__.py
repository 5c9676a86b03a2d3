"""SafeNav environments; importing this package registers them with Gymnasium.

>>> import gymnasium as gym, safe_nav_envs
>>> env = gym.make("SafeLandNav-v0")          # or "safe_nav_envs:SafeLandNav-v0"
>>> env = gym.make("SafeLandNav-v0", robot_radius=0.15, max_episode_steps=80)   # configured

Every geometry and dynamics parameter is a ``gym.make`` keyword (see the env docstrings and
:mod:`safe_nav_envs.config`); ``env.unwrapped.config`` is the dict that rebuilds the env.
"""

from safe_nav_envs.aerial_nav import AerialNavConfig, SafeAerialNavEnv
from safe_nav_envs.base import NavEnv
from safe_nav_envs.config import (
    NavConfig,
    check_env_config,
    config_hash,
    env_config,
    load_env_config,
    make_env,
    save_env_config,
)
from safe_nav_envs.dubins_nav import DubinsNavConfig, SafeDubinsNavEnv
from safe_nav_envs.geometry import (
    AERIAL_GEOMETRY,
    DUBINS_GEOMETRY,
    LAND_GEOMETRY,
    Ball,
    Box,
    Cylinder,
    NavGeometry,
    PoseSet,
)
from safe_nav_envs.land_nav import LandNavConfig, SafeLandNavEnv
from safe_nav_envs.registration import ENV_IDS, register_envs

register_envs()

__all__ = [
    "AERIAL_GEOMETRY",
    "DUBINS_GEOMETRY",
    "ENV_IDS",
    "LAND_GEOMETRY",
    "AerialNavConfig",
    "Ball",
    "Box",
    "Cylinder",
    "DubinsNavConfig",
    "LandNavConfig",
    "NavConfig",
    "NavEnv",
    "NavGeometry",
    "PoseSet",
    "SafeAerialNavEnv",
    "SafeDubinsNavEnv",
    "SafeLandNavEnv",
    "check_env_config",
    "config_hash",
    "env_config",
    "load_env_config",
    "make_env",
    "save_env_config",
]
