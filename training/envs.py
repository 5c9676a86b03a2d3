"""What training needs to know about an env: its geometry, spaces, time limit and configuration.

Everything is read from the env itself (``gym.make(env_id, **config)``), never from a table of env ids:
the geometry (``env.unwrapped.geometry``, a ``safe_nav_envs.geometry.NavGeometry``: dimensions, periodic
state dimensions, hard state bounds, dt), the spaces, the time limit, the action facts
(``env.unwrapped.action_names`` and ``angle_action_dims``) and the configuration
(``env.unwrapped.config``, a JSON-safe dict; ``safe_nav_envs.config_hash`` fingerprints it).

A run folder records the configuration of the env it was made for in ``env_config.json``
(``safe_nav_envs.save_env_config``): :func:`record_run_env` writes it, or checks it against the env of a
command that reuses the folder (``ValueError`` on a mismatch), and :func:`load_run_env` rebuilds the env
(the default configuration for an old run folder without the file).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from safe_nav_core.limits import MAX_JSON_BYTES, regular_file
from safe_nav_envs.config import make_env  # the one make_env; training's modules import it from here
from safe_nav_envs.geometry import NavGeometry

RUN_ENV_CONFIG = "env_config.json"  # the run folder's record of its env (env id and full configuration)


def config_of(source: Any) -> dict[str, Any] | None:
    """The env configuration ``source`` stands for: an env (wrapped or not: its ``unwrapped.config``), an
    ``EnvSpec`` or a model with an ``env_config`` attribute, a dict (itself), or None (none given)."""
    if source is None:
        return None
    if isinstance(source, Mapping):
        return dict(source)
    unwrapped = getattr(source, "unwrapped", None)
    if unwrapped is not None and isinstance(getattr(unwrapped, "config", None), Mapping):
        return dict(unwrapped.config)
    if isinstance(source, EnvSpec):
        return None if source.config is None else dict(source.config)
    if hasattr(source, "env_config"):
        value = source.env_config
        if value is None or isinstance(value, Mapping):
            return None if value is None else dict(value)
    raise TypeError(f"not an env configuration, env, EnvSpec or model: {source!r}")


def config_fingerprint(env_id: str, config: Mapping[str, Any] | None = None) -> str | None:
    """``safe_nav_envs.config_hash(env_id, config)`` (None: the default configuration), or None for an env
    id that is not a configurable SafeNav env (an env registered by a user, a test's made-up id)."""
    from safe_nav_envs.config import config_class, config_hash

    try:
        config_class(env_id)
    except (ValueError, gym.error.Error):
        return None
    return config_hash(env_id, dict(config or {}))


def check_config_hash(recorded: str | None, expected: str | None, what: str) -> None:
    """``ValueError`` naming ``what`` unless the two fingerprints agree (no check where one is None)."""
    if recorded is not None and expected is not None and recorded != expected:
        raise ValueError(
            f"{what} was made for another env configuration (config hash {recorded}) than this env's "
            f"({expected}); retrain it for this configuration (--env-config) or use the matching env"
        )


def wrap_deltas(geometry: NavGeometry, deltas: np.ndarray) -> np.ndarray:
    """State changes with every periodic dimension wrapped into half a period either side of 0
    (``wrap_angle(theta' - theta)`` for a heading), as a new float64 array; the others unchanged."""
    d = np.array(deltas, dtype=np.float64)
    for i in geometry.periodic_dims:
        period = geometry.arena_hi[i] - geometry.arena_lo[i]
        t = np.mod(d[..., i] + period / 2, period) - period / 2
        d[..., i] = np.where(t >= period / 2, t - period, t)
    return d


def observe(geometry: NavGeometry, states: np.ndarray) -> np.ndarray:
    """``observation_from_state(geometry, states)``; without periodic dimensions (the observation is the
    state) as ``states.astype(float32)`` itself, in one contiguous allocation (SB3's float32 matmuls can
    differ in the last bit with the memory layout, so the layout is kept fixed)."""
    if not geometry.periodic_dims:
        return np.asarray(states).astype(np.float32)
    from safe_nav_envs.base import observation_from_state

    return observation_from_state(geometry, states)


@dataclass(frozen=True)
class EnvSpec:
    """The parts of a real env a learnt-model env (and a policy, a model) must copy.

    ``config``: the env's full configuration (None for an env without one); ``config_hash`` its
    fingerprint (``safe_nav_envs.config_hash``). ``action_names`` and ``angle_action_dims``: the env's
    names of the action dimensions and those that are angles (fed to a model as cos and sin).
    """

    env_id: str
    geometry: NavGeometry
    observation_space: gym.spaces.Box
    action_space: gym.spaces.Box
    max_episode_steps: int
    config: dict[str, Any] | None = field(default=None, compare=False)
    config_hash: str | None = None
    action_names: tuple[str, ...] = ()
    angle_action_dims: tuple[int, ...] = ()

    @property
    def state_dim(self) -> int:
        return self.geometry.dim

    @property
    def action_dim(self) -> int:
        return int(np.prod(self.action_space.shape))

    @property
    def periodic_dims(self) -> tuple[int, ...]:
        return tuple(self.geometry.periodic_dims)


def spec_of(env: gym.Env, env_id: str | None = None) -> EnvSpec:
    """The ``EnvSpec`` of a made env (not closed here)."""
    unwrapped = env.unwrapped
    geometry = getattr(unwrapped, "geometry", None)
    if not isinstance(geometry, NavGeometry):
        raise TypeError(f"{env_id or env}: env.unwrapped has no NavGeometry `geometry` attribute")
    env_id = env_id or (env.spec.id if env.spec is not None else geometry.name)
    steps = env.spec.max_episode_steps if env.spec is not None else None
    config = getattr(unwrapped, "config", None)
    config = dict(config) if isinstance(config, Mapping) else None
    action_dim = int(np.prod(env.action_space.shape))  # type: ignore[arg-type]
    return EnvSpec(
        env_id=env_id,
        geometry=geometry,
        observation_space=env.observation_space,  # type: ignore[arg-type]
        action_space=env.action_space,  # type: ignore[arg-type]
        max_episode_steps=int(steps if steps is not None else geometry.max_episode_steps),
        config=config,
        config_hash=config_fingerprint(env_id, config) if config is not None else None,
        action_names=tuple(getattr(unwrapped, "action_names", ()) or (f"a{i}" for i in range(action_dim))),
        angle_action_dims=tuple(int(i) for i in getattr(unwrapped, "angle_action_dims", ())),
    )


def env_spec(env_id: str, config: Mapping[str, Any] | None = None) -> EnvSpec:
    """Read geometry, spaces, time limit and configuration from a freshly made env (closed again)."""
    env = make_env(env_id, config)
    try:
        return spec_of(env, env_id)
    finally:
        env.close()


def angle_dims_for(env_id: str, config: Mapping[str, Any] | None = None) -> tuple[int, ...]:
    """The action dimensions of the env that are angles (``env.unwrapped.angle_action_dims``)."""
    return env_spec(env_id, config).angle_action_dims


# -------------------------------------------------------------------- run folders
def run_env_record(run_dir: str | os.PathLike[str]) -> dict[str, Any] | None:
    """``run_dir/env_config.json`` as ``{"env_id": ..., "config": {...}}``, or None when absent."""
    path = Path(run_dir) / RUN_ENV_CONFIG
    if not regular_file(path, "env configuration", MAX_JSON_BYTES):  # a FIFO or /dev/zero is an error
        return None
    from safe_nav_envs.config import load_env_config

    env_id, config = load_env_config(path)
    if env_id is None:
        raise ValueError(f"{path}: names no env id (expected {{'env_id': ..., 'config': {{...}}}})")
    return {"env_id": env_id, "config": config}


def record_run_env(run_dir: str | os.PathLike[str], env: gym.Env, env_id: str | None = None,
                   into: str | os.PathLike[str] | None = None) -> Path:
    """Write ``run_dir/env_config.json`` for ``env`` (``safe_nav_envs.save_env_config``, atomically); when
    the folder already records an env, check it instead: ``ValueError`` if the env id or any
    configuration field differs (a run folder holds the files of one env configuration only). An old
    folder without the record but with a data.npz or model.pt is checked against what those files
    record (the default configuration when they record none) before the record is written.

    ``into``: check ``run_dir`` the same way but put the record into this folder instead (the fresh
    folder a stage writes before it is moved into ``run_dir``): the existing record copied byte for byte,
    or a new one; returns the path written."""
    import shutil

    from safe_nav_core.io import atomic_write
    from safe_nav_envs.config import check_env_config, save_env_config

    run = Path(run_dir)
    path = run / RUN_ENV_CONFIG
    target = path if into is None else Path(into) / RUN_ENV_CONFIG
    env_id = env_id or spec_of(env).env_id
    recorded = run_env_record(run)
    if recorded is not None:
        if recorded["env_id"] != env_id:
            raise ValueError(f"run folder {run} holds a run of {recorded['env_id']!r}, not {env_id!r}")
        check_env_config(recorded, env, what=f"run folder {run} ({path.name})")
        if into is not None:
            atomic_write(target, lambda tmp: shutil.copyfile(path, tmp))
        return target
    config = config_of(env)
    for name, (file_env, file_hash) in _files_env(run).items():
        if file_env != env_id:
            raise ValueError(f"run folder {run}: its {name} is of {file_env!r}, not {env_id!r}")
        check_config_hash(
            file_hash or config_fingerprint(file_env), config_fingerprint(env_id, config), f"{run / name}"
        )
    return atomic_write(target, lambda tmp: save_env_config(tmp, env_id, config))


def _files_env(run: Path) -> dict[str, tuple[str, str | None]]:
    """``{file name: (env id, env config hash or None)}`` of the run folder's model.pt and data.npz, as they
    record them (files that cannot be read are left out: loading them reports the problem)."""
    out: dict[str, tuple[str, str | None]] = {}
    model = run / "model.pt"
    if model.is_file():
        import torch

        try:
            payload = torch.load(model, map_location="cpu", weights_only=True)
            out["model.pt"] = (str(payload["env_id"]), payload.get("env_config_hash"))
        except Exception:  # an unreadable model: LearnedModel.load says why
            pass
    data = run / "data.npz"
    if data.is_file():
        try:
            with np.load(data, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
            out["data.npz"] = (str(meta["env_id"]), meta.get("env_config_hash"))
        except Exception:  # TransitionData.load says why
            pass
    return out


def _run_env_id(run: Path) -> str | None:
    """The env id of an old run folder without env_config.json: from model.pt, else data.npz."""
    files = _files_env(run)
    for name in ("model.pt", "data.npz"):
        if name in files:
            return files[name][0]
    return None


def load_run_env(run_dir: str | os.PathLike[str], env_id: str | None = None, **kwargs: Any) -> gym.Env:
    """The env a run folder was made for, rebuilt from ``run_dir/env_config.json``; for an old run folder
    without that file, the default configuration of ``env_id`` (or of the env id its model.pt or data.npz
    names). ``kwargs`` go to ``gym.make`` (``render_mode``, ...).

    Raises:
        ValueError: ``env_id`` given and the folder records another env; no env id can be found.
    """
    run = Path(run_dir)
    recorded = run_env_record(run)
    if recorded is not None:
        if env_id is not None and env_id != recorded["env_id"]:
            raise ValueError(f"run folder {run} holds a run of {recorded['env_id']!r}, not {env_id!r}")
        return make_env(recorded["env_id"], recorded["config"], **kwargs)
    env_id = env_id or _run_env_id(run)
    if env_id is None:
        raise ValueError(f"{run}: no {RUN_ENV_CONFIG}, model.pt or data.npz says which env it was made for")
    return make_env(env_id, **kwargs)


__all__ = [
    "RUN_ENV_CONFIG",
    "EnvSpec",
    "angle_dims_for",
    "check_config_hash",
    "config_fingerprint",
    "config_of",
    "env_spec",
    "load_run_env",
    "observe",
    "record_run_env",
    "run_env_record",
    "spec_of",
    "wrap_deltas",
]
