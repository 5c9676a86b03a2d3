"""What training needs to know about an environment id: its geometry, spaces and time limit.

The geometry (``safe_nav_envs.geometry``) is the contract with the environments; the spaces and the
time limit are read from ``gym.make(env_id)`` so that a learnt-model env matches the real one exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from safe_nav_envs.geometry import AERIAL_GEOMETRY, LAND_GEOMETRY, NavGeometry

KNOWN_GEOMETRIES: dict[str, NavGeometry] = {g.name: g for g in (LAND_GEOMETRY, AERIAL_GEOMETRY)}

# Action dimensions that are angles (the heading psi, the pitch phi): the learnt model feeds them to the
# network as (cos, sin) features, so that psi = -pi and psi = pi are the same input. Unknown envs: none.
ANGLE_ACTION_DIMS: dict[str, tuple[int, ...]] = {
    "SafeLandNav-v0": (1,),
    "SafeAerialNav-v0": (1, 2),
}


# Action dimensions of the SafeNav envs ([v, psi] and [v, psi, phi]), for checks without making an env.
KNOWN_ACTION_DIMS: dict[str, int] = {"SafeLandNav-v0": 2, "SafeAerialNav-v0": 3}


def make_env(env_id: str, **kwargs: object) -> gym.Env:
    """``gym.make`` after importing ``safe_nav_envs`` (which registers the SafeNav ids)."""
    import safe_nav_envs  # noqa: F401  (registration side effect)

    return gym.make(env_id, **kwargs)


@dataclass(frozen=True)
class EnvSpec:
    """The parts of a real env a learnt-model env must copy."""

    env_id: str
    geometry: NavGeometry
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box
    max_episode_steps: int

    @property
    def state_dim(self) -> int:
        return self.geometry.dim

    @property
    def action_dim(self) -> int:
        return int(np.prod(self.action_space.shape))


def env_spec(env_id: str) -> EnvSpec:
    """Read geometry, spaces and time limit from a freshly made env (closed again)."""
    env = make_env(env_id)
    try:
        geometry = getattr(env.unwrapped, "geometry", None)
        if not isinstance(geometry, NavGeometry):
            raise TypeError(f"{env_id}: env.unwrapped has no NavGeometry `geometry` attribute")
        steps = env.spec.max_episode_steps if env.spec is not None else None
        return EnvSpec(
            env_id=env_id,
            geometry=geometry,
            observation_space=env.observation_space,  # type: ignore[arg-type]
            action_space=env.action_space,  # type: ignore[arg-type]
            max_episode_steps=int(steps if steps is not None else geometry.max_episode_steps),
        )
    finally:
        env.close()


def angle_dims_for(env_id: str) -> tuple[int, ...]:
    return ANGLE_ACTION_DIMS.get(env_id, ())
