"""SafeNav environments; importing this package registers them with Gymnasium.

>>> import gymnasium as gym, safe_nav_envs
>>> env = gym.make("SafeLandNav-v0")          # or "safe_nav_envs:SafeLandNav-v0"
>>> env = gym.make("SafeLandNav-v0", robot_radius=0.15, max_episode_steps=80)   # configured

Every geometry and dynamics parameter is a ``gym.make`` keyword (see the env docstrings and
:mod:`safe_nav_envs.config`); ``env.unwrapped.config`` is the dict that rebuilds the env.
"""

import gymnasium
from gymnasium.envs.registration import WrapperSpec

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

# id -> (entry point, geometry): every SafeNav environment, registered below.
ENV_IDS = {
    "SafeLandNav-v0": ("safe_nav_envs.land_nav:SafeLandNavEnv", LAND_GEOMETRY),
    "SafeAerialNav-v0": ("safe_nav_envs.aerial_nav:SafeAerialNavEnv", AERIAL_GEOMETRY),
    "SafeDubinsNav-v0": ("safe_nav_envs.dubins_nav:SafeDubinsNavEnv", DUBINS_GEOMETRY),
}


# Applied by gym.make after its TimeLimit: tells the env a max_episode_steps given to gym.make.
_SYNC_TIME_LIMIT = WrapperSpec("SafeNavSyncTimeLimit", "safe_nav_envs.base:sync_time_limit", {})


def _register_envs() -> None:
    for env_id, (entry_point, geometry) in ENV_IDS.items():
        if env_id in gymnasium.registry:  # re-import (e.g. importlib.reload): do not override
            continue
        gymnasium.register(
            id=env_id,
            entry_point=entry_point,
            max_episode_steps=geometry.max_episode_steps,
            additional_wrappers=(_SYNC_TIME_LIMIT,),
        )


_register_envs()

from safe_nav_envs.aerial_nav import AerialNavConfig, SafeAerialNavEnv  # noqa: E402
from safe_nav_envs.base import NavEnv  # noqa: E402
from safe_nav_envs.config import (  # noqa: E402
    NavConfig,
    check_env_config,
    config_hash,
    env_config,
    load_env_config,
    make_env,
    save_env_config,
)
from safe_nav_envs.dubins_nav import DubinsNavConfig, SafeDubinsNavEnv  # noqa: E402
from safe_nav_envs.land_nav import LandNavConfig, SafeLandNavEnv  # noqa: E402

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
