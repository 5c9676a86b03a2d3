"""Transition data D = {(s, a, Δs)} (paper §3.1): collection from an env, and ``.npz`` files.

``collect_random`` starts short random-action episodes from states drawn uniformly over the free arena
(outside the inflated obstacles), not only from S0: the verifier queries the model on a grid over the
whole arena, so that is where the model must have seen data. ``collect_policy`` runs a controller from
the env's own start distribution (S0), for the model-based loop of Algorithm 1.

States are the env's own (``env.unwrapped.state``, ``geometry.dim`` numbers: ``(x, y, theta)`` for
SafeDubinsNav-v0), not its observations; the change of a periodic state dimension is recorded wrapped
(``wrap_angle(theta' - theta)``: a small turn across the ±π seam is a small delta). Both collectors take the
env's configuration (``config``, the keywords of ``gym.make``); the data records it (``env_config``, with
its ``config_hash`` in the file) and ``load(..., env_config=)`` / ``append`` refuse data of another one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav_core.io import atomic_write
from safe_nav_core.limits import regular_file
from safe_nav_core.progress import progress_bar
from training.envs import check_config_hash, config_fingerprint, config_of, make_env, wrap_deltas

DATA_FORMAT = "safe-nav-transitions"
DATA_VERSION = 1
_COUNT_KEYS = ("samples", "episodes", "collisions", "successes", "out_of_arena", "truncations")


@dataclass
class TransitionData:
    """Transitions of one env: ``states`` (N, n), ``actions`` (N, m), ``deltas`` = s' - s (N, n).

    ``counts``: samples, episodes, collisions, successes, out_of_arena, truncations; ``source``:
    "random", "policy" or "+"-joined for appended sets. ``env_config``: the configuration of the env the
    transitions come from (a full dict; None: the default configuration, as in files of before
    configurations); ``config_hash`` its fingerprint.
    """

    states: np.ndarray
    actions: np.ndarray
    deltas: np.ndarray
    env_id: str
    seed: int
    counts: dict[str, int] = field(default_factory=dict)
    source: str = "random"
    env_config: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        self.env_config = config_of(self.env_config)
        self.states = np.asarray(self.states, dtype=np.float64)
        self.actions = np.asarray(self.actions, dtype=np.float64)
        self.deltas = np.asarray(self.deltas, dtype=np.float64)
        self.validate()
        self.counts = {k: int(self.counts.get(k, 0)) for k in _COUNT_KEYS} | {"samples": len(self.states)}

    def validate(self) -> None:
        s, a, d = self.states, self.actions, self.deltas
        if s.ndim != 2 or a.ndim != 2 or d.ndim != 2:
            raise ValueError(f"states/actions/deltas must be 2-D, got {s.shape}, {a.shape}, {d.shape}")
        if not (len(s) == len(a) == len(d)):
            raise ValueError(f"length mismatch: {len(s)} states, {len(a)} actions, {len(d)} deltas")
        if s.shape[1] != d.shape[1]:
            raise ValueError(f"states have {s.shape[1]} dims but deltas {d.shape[1]}")
        for name, arr in (("states", s), ("actions", a), ("deltas", d)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} contain NaN or Inf")

    def __len__(self) -> int:
        return len(self.states)

    @property
    def state_dim(self) -> int:
        return int(self.states.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def next_states(self) -> np.ndarray:
        """``states + deltas`` (a periodic dimension not wrapped back into its period)."""
        return self.states + self.deltas

    @property
    def config_hash(self) -> str | None:
        """The env configuration's fingerprint (``safe_nav_envs.config_hash``; None for an env id that
        is not a configurable SafeNav env)."""
        return config_fingerprint(self.env_id, self.env_config)

    def subset(self, count: int) -> TransitionData:
        """The first ``count`` transitions (collection order), counts rescaled only in ``samples``."""
        return TransitionData(
            self.states[:count],
            self.actions[:count],
            self.deltas[:count],
            self.env_id,
            self.seed,
            dict(self.counts),
            self.source,
            self.env_config,
        )

    def append(self, other: TransitionData) -> TransitionData:
        """D ∪ other (Algorithm 1); both must be of the same env and dimensions."""
        if other.env_id != self.env_id:
            raise ValueError(f"cannot append {other.env_id!r} data to {self.env_id!r} data")
        if (other.state_dim, other.action_dim) != (self.state_dim, self.action_dim):
            raise ValueError("cannot append data of other dimensions")
        check_config_hash(other.config_hash, self.config_hash, "the appended data")
        counts = {k: self.counts.get(k, 0) + other.counts.get(k, 0) for k in _COUNT_KEYS}
        return TransitionData(
            np.concatenate([self.states, other.states]),
            np.concatenate([self.actions, other.actions]),
            np.concatenate([self.deltas, other.deltas]),
            self.env_id,
            self.seed,
            counts,
            f"{self.source}+{other.source}",
            self.env_config,
        )

    # ---------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        meta = {
            "format": DATA_FORMAT,
            "version": DATA_VERSION,
            "env_id": self.env_id,
            "seed": self.seed,
            "counts": self.counts,
            "source": self.source,
            "env_config": self.env_config,
            "env_config_hash": self.config_hash,
        }

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:  # a file object: np.savez then does not append ".npz"
                np.savez(
                    fh,
                    states=self.states,
                    actions=self.actions,
                    deltas=self.deltas,
                    meta=np.array(json.dumps(meta)),
                )

        return atomic_write(path, write)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        env_id: str | None = None,
        state_dim: int | None = None,
        action_dim: int | None = None,
        env_config: Any = None,
    ) -> TransitionData:
        """Load a file written by ``save``; ValueError on a corrupt file, wrong env or dimensions, or (with
        ``env_config``: an env, an ``EnvSpec`` or a configuration dict) data of another env configuration
        (a file without a recorded configuration is one of the default configuration)."""
        path = Path(path)
        if not regular_file(path, "data file"):
            raise FileNotFoundError(f"data file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in ("states", "actions", "deltas", "meta")}
        except KeyError as err:
            raise ValueError(f"{path}: not a SafeNav transition file (missing array {err})") from err
        except Exception as err:
            raise ValueError(f"{path}: not a readable .npz file ({type(err).__name__}: {err})") from err
        try:
            meta = json.loads(str(arrays["meta"]))
        except (json.JSONDecodeError, TypeError) as err:
            raise ValueError(f"{path}: corrupt metadata ({err})") from err
        if not isinstance(meta, dict) or meta.get("format") != DATA_FORMAT:
            raise ValueError(f"{path}: not a SafeNav transition file (format tag missing or wrong)")
        for name in ("states", "actions", "deltas"):
            if arrays[name].dtype.kind != "f":
                raise ValueError(f"{path}: {name} has dtype {arrays[name].dtype}, expected floating point")
        if env_id is not None and meta.get("env_id") != env_id:
            raise ValueError(f"{path}: data of {meta.get('env_id')!r}, not {env_id!r}")
        recorded = meta.get("env_config")
        if recorded is not None and not isinstance(recorded, dict):
            raise ValueError(f"{path}: corrupt metadata (env_config is not a dict)")
        try:
            data = cls(
                arrays["states"],
                arrays["actions"],
                arrays["deltas"],
                str(meta["env_id"]),
                int(meta["seed"]),
                dict(meta.get("counts", {})),
                str(meta.get("source", "random")),
                recorded,
            )
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from err
        if env_config is not None:
            expected = config_fingerprint(data.env_id, config_of(env_config))
            check_config_hash(meta.get("env_config_hash") or data.config_hash, expected, f"data {path}")
        if state_dim is not None and data.state_dim != state_dim:
            raise ValueError(f"{path}: states have {data.state_dim} dims, expected {state_dim}")
        if action_dim is not None and data.action_dim != action_dim:
            raise ValueError(f"{path}: actions have {data.action_dim} dims, expected {action_dim}")
        return data


# -------------------------------------------------------------------- collection
def sample_free_states(
    geometry: Any, rng: np.random.Generator, count: int, margin: float = 0.0
) -> np.ndarray:
    """``count`` states uniform over the arena with ``sdf_unsafe > margin`` (rejection sampling)."""
    lo, hi = np.asarray(geometry.arena_lo, float), np.asarray(geometry.arena_hi, float)
    out: list[np.ndarray] = []
    have = 0
    while have < count:
        cand = rng.uniform(lo, hi, size=(2 * (count - have) + 8, len(lo)))
        cand = cand[geometry.sdf_unsafe(cand) > margin]
        out.append(cand)
        have += len(cand)
    return np.concatenate(out)[:count]


def _env_state(env: Any, obs: np.ndarray) -> np.ndarray:
    """The env's exact (float64) state (``env.unwrapped.state``, ``geometry.dim`` numbers) when it exposes
    one, else the observation (an env without a separate state)."""
    state = getattr(env.unwrapped, "state", None)
    geometry = getattr(env.unwrapped, "geometry", None)
    if state is not None:
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape == ((geometry.dim,) if geometry is not None else np.shape(obs)):
            return state.copy()
    return np.asarray(obs, dtype=np.float64).reshape(-1).copy()


def _run_episodes(
    env: Any,
    env_id: str,
    samples: int,
    seed: int,
    choose: Callable[[np.ndarray, np.random.Generator], np.ndarray],
    start: Callable[[np.random.Generator], np.ndarray | None],
    episode_steps: int | None,
    source: str,
    progress: bool,
) -> TransitionData:
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    rng = np.random.default_rng(seed)
    geometry = getattr(env.unwrapped, "geometry", None)
    low, high = env.action_space.low, env.action_space.high  # type: ignore[attr-defined]
    states, actions, deltas = [], [], []
    counts = dict.fromkeys(_COUNT_KEYS, 0)
    bar = progress_bar(samples, f"collect {source}", "sample", enabled=progress, leave=False)
    try:
        episode = 0
        while len(states) < samples:
            s0 = start(rng)
            options = {"initial_state": s0} if s0 is not None else None
            obs, _ = env.reset(seed=seed + episode if episode == 0 else None, options=options)
            if episode == 0:
                env.action_space.seed(seed)
            episode += 1
            counts["episodes"] += 1
            s = _env_state(env, obs)
            for t in range(episode_steps or 10**9):
                a = np.clip(np.asarray(choose(s, rng), dtype=np.float64).reshape(low.shape), low, high)
                obs, _, terminated, truncated, info = env.step(a.astype(env.action_space.dtype))  # type: ignore[union-attr]
                s_next = _env_state(env, obs)
                states.append(s)
                actions.append(a)
                deltas.append(s_next - s if geometry is None else wrap_deltas(geometry, s_next - s))
                if bar is not None:
                    bar.update(1)
                s = s_next
                done = terminated or truncated
                if done or len(states) >= samples or (episode_steps and t + 1 >= episode_steps):
                    counts["collisions"] += int(bool(info.get("collision", False)))
                    counts["successes"] += int(bool(info.get("is_success", False)))
                    counts["out_of_arena"] += int(bool(info.get("out_of_arena", False)))
                    counts["truncations"] += int(bool(truncated and not terminated))
                    break
    finally:
        env.close()
        if bar is not None:
            bar.close()
    config = getattr(env.unwrapped, "config", None)
    return TransitionData(
        np.array(states), np.array(actions), np.array(deltas), env_id, seed, counts, source, config
    )


def collect_random(
    env_id: str,
    samples: int,
    seed: int,
    episode_steps: int = 10,
    margin: float = 0.0,
    progress: bool = False,
    config: Any = None,
) -> TransitionData:
    """``samples`` transitions of uniformly random actions, in episodes of at most ``episode_steps``
    steps started uniformly over the free arena (``sdf_unsafe > margin``) of the env ``env_id`` with
    the configuration ``config`` (None: the defaults)."""
    env = make_env(env_id, config_of(config))
    geometry = env.unwrapped.geometry
    low = np.asarray(env.action_space.low, float)  # type: ignore[attr-defined]
    high = np.asarray(env.action_space.high, float)  # type: ignore[attr-defined]

    def choose(_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(low, high)

    def start(rng: np.random.Generator) -> np.ndarray:
        return sample_free_states(geometry, rng, 1, margin)[0]

    return _run_episodes(env, env_id, samples, seed, choose, start, episode_steps, "random", progress)


def collect_policy(
    env_id: str,
    policy: Callable[[np.ndarray], np.ndarray],
    samples: int,
    seed: int,
    noise_std: float = 0.0,
    progress: bool = False,
    config: Any = None,
) -> TransitionData:
    """``samples`` transitions of ``policy`` (a ``StatePolicy`` of the env's state) in full episodes from
    the S0 of the env ``env_id`` with the configuration ``config`` (None: the defaults).

    ``noise_std`` > 0 adds Gaussian exploration noise, scaled by the half-width of the action box.
    """
    env = make_env(env_id, config_of(config))
    half = (np.asarray(env.action_space.high, float) - np.asarray(env.action_space.low, float)) / 2  # type: ignore[attr-defined]

    def choose(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        a = np.asarray(policy(s[None, :]), dtype=np.float64).reshape(-1)
        if noise_std > 0:
            a = a + noise_std * half * rng.standard_normal(a.shape)
        return a

    return _run_episodes(env, env_id, samples, seed, choose, lambda _rng: None, None, "policy", progress)
