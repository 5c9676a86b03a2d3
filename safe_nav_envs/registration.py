"""The registration of every SafeNav env with Gymnasium (done when ``safe_nav_envs`` is imported, and by
whatever needs the registry before that, such as ``safe_nav_envs.config.config_class``)."""

from __future__ import annotations

import gymnasium
from gymnasium.envs.registration import WrapperSpec

from safe_nav_envs.geometry import AERIAL_GEOMETRY, DUBINS_GEOMETRY, LAND_GEOMETRY

__all__ = ["ENV_IDS", "register_envs"]

# id -> (entry point, geometry): every SafeNav environment.
ENV_IDS = {
    "SafeLandNav-v0": ("safe_nav_envs.land_nav:SafeLandNavEnv", LAND_GEOMETRY),
    "SafeAerialNav-v0": ("safe_nav_envs.aerial_nav:SafeAerialNavEnv", AERIAL_GEOMETRY),
    "SafeDubinsNav-v0": ("safe_nav_envs.dubins_nav:SafeDubinsNavEnv", DUBINS_GEOMETRY),
}

# Applied by gym.make after its TimeLimit: tells the env a max_episode_steps given to gym.make.
_SYNC_TIME_LIMIT = WrapperSpec("SafeNavSyncTimeLimit", "safe_nav_envs.base:sync_time_limit", {})


def register_envs() -> None:
    """Register the envs of ``ENV_IDS`` that the registry does not hold yet (a re-import, e.g.
    ``importlib.reload``, overrides nothing)."""
    for env_id, (entry_point, geometry) in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point=entry_point,
            max_episode_steps=geometry.max_episode_steps,
            additional_wrappers=(_SYNC_TIME_LIMIT,),
        )
