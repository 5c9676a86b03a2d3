"""SB3 controllers as the verifier sees them: a deterministic, batched function of the state.

``SB3StatePolicy(model)`` wraps any SB3 algorithm (SAC, TD3, DDPG, PPO, A2C, ...) or its policy
network: the observation is built from the state exactly as the SafeNav envs build it
(``safe_nav_envs.base.observation_from_state(geometry, states)``: the positions as float32, then cos and sin
of each periodic state dimension, ``[x, y, cos theta, sin theta]`` for SafeDubinsNav-v0) and the actions
come from SB3's public ``BasePolicy.predict(obs, deterministic=True)`` (batched, ``no_grad``,
``unscale_action`` for squashed policies, clipping otherwise), so
``policy(states) == model.predict(observation_from_state(geometry, states), deterministic=True)[0]``. The
geometry is the env's (``env_id`` with ``env_config``, or ``geometry=``, or the algorithm's own learnt-model
env); without one the observation is the state itself (the land and aerial tasks).

Loading a controller never runs code from its file unless the caller says it trusts the file. An SB3 zip
holds ``data`` (a JSON whose entries marked ``":serialized:"`` are base64 cloudpickle, which runs
arbitrary code when unpickled), ``policy.pth`` (the policy's state dict) and optimizer states. By default
``load_policy`` reads the zip itself and unpickles nothing:

- the algorithm is read from the plain text of ``data``: the policy class's module and ``__init__`` name
  (``SACPolicy``, ``TD3Policy``, ``ActorCriticPolicy``: only SB3's own ``MlpPolicy`` of SAC, TD3, DDPG,
  PPO and A2C) and, where two algorithms share a policy class, plain hyper-parameters (PPO has
  ``n_epochs``; DDPG is TD3 with ``policy_delay`` 1 and the target noise clipped to 0);
- the policy is rebuilt from SB3's own class with ``policy_kwargs`` taken from plain data only (net
  sizes, flags, numbers; activation, optimizer and features-extractor classes only from a short list of
  torch/SB3 classes matched by name);
- the spaces are the env's (``env_id``); the plain copy of the recorded spaces is only compared with them
  (or, without ``env_id``, used when it parses exactly);
- the weights are ``torch.load(weights_only=True)`` of ``policy.pth`` into that network, exactly.

A file that cannot be loaded that way is refused with ``PolicyLoadRefused`` (a ``ValueError``) saying
why. ``trusted=True`` opts into SB3's full ``Algorithm.load`` (which unpickles ``data``): only for files
whose origin you trust.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from safe_nav_core.limits import regular_file
from training.archive_limits import read_member, state_dict_limit

ALGORITHMS = ("SAC", "PPO", "TD3", "A2C", "DDPG")

TRUST_HINT = (
    "If you trust where the file comes from, load it with load_policy(..., trusted=True) "
    "(safe-nav: --trust-policy-file), which runs SB3's full load and the code stored in the file."
)
MAX_DATA_BYTES = 64 * 2**20  # the JSON "data" of an SB3 zip is a few kB
MAX_POLICY_PARAMETERS = 100_000_000  # a net_arch larger than this is not a controller but a memory bomb


class PolicyLoadRefused(ValueError):
    """The policy file cannot be loaded without running code stored in it (or is not an SB3 policy)."""


class SB3StatePolicy:
    """A ``StatePolicy``: ``(M, n)`` states -> ``(M, m)`` actions, deterministic.

    ``model`` is an SB3 algorithm (``SAC(...)``, ``PPO.load(...)``) or its ``BasePolicy`` (what the safe
    ``load_policy`` builds); ``algorithm`` names the algorithm when ``model`` is a bare policy.
    ``geometry``: the env's ``NavGeometry``, which maps states to observations; None: that of ``env_id``
    with ``env_config`` (an env, an ``EnvSpec`` or a configuration dict), else the one of the env the
    algorithm was trained in when it has one, else none (the observation is the state).
    ``state_dim`` is ``geometry.dim`` (the observation space's size without a geometry).
    """

    def __init__(
        self,
        model: Any,
        env_id: str | None = None,
        chunk: int = 65536,
        algorithm: str | None = None,
        *,
        geometry: Any = None,
        env_config: Any = None,
    ) -> None:
        from stable_baselines3.common.policies import BasePolicy

        self.model = model
        self.policy: BasePolicy = model if isinstance(model, BasePolicy) else model.policy
        self.env_id = env_id
        self.chunk = int(chunk)
        if self.chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk}")
        self._algorithm = algorithm
        self.observation_space: spaces.Box = self.policy.observation_space  # type: ignore[assignment]
        self.action_space: spaces.Box = self.policy.action_space  # type: ignore[assignment]
        if not isinstance(self.action_space, spaces.Box) or not isinstance(
            self.observation_space, spaces.Box
        ):
            raise TypeError("SB3StatePolicy needs Box observation and action spaces")
        if geometry is None and env_id is not None:
            from training.envs import config_of, env_spec

            geometry = env_spec(env_id, config_of(env_config)).geometry
        if geometry is None:
            geometry = _training_geometry(model)
        self.geometry = geometry
        obs_size = int(np.prod(self.observation_space.shape))
        if geometry is not None:
            want = len(geometry.position_dims) + 2 * len(geometry.periodic_dims)
            if want != obs_size:
                raise ValueError(
                    f"the policy observes {obs_size} numbers but {geometry.name}'s observation of its "
                    f"{geometry.dim} states has {want}"
                )
        self.state_dim = int(geometry.dim) if geometry is not None else obs_size
        self.action_dim = int(np.prod(self.action_space.shape))

    @property
    def algorithm(self) -> str:
        return self._algorithm or type(self.model).__name__

    def __call__(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states)
        if s.ndim != 2 or s.shape[1] != self.state_dim:
            raise ValueError(f"states must have shape (M, {self.state_dim}), got {s.shape}")
        if not np.all(np.isfinite(s)):
            bad = s[~np.isfinite(s).all(axis=1)][:3].tolist()
            raise ValueError(f"the policy's states must be finite (no NaN or inf), got {bad}")
        if self.geometry is not None:  # the env's observation of the states
            from training.envs import observe

            obs = observe(self.geometry, s).reshape(len(s), *self.observation_space.shape)
        else:
            obs = s.astype(np.float32).reshape(len(s), *self.observation_space.shape)
        if len(obs) == 0:
            return np.empty((0, self.action_dim), dtype=self.action_space.dtype)
        chunks = [
            self.policy.predict(obs[lo : lo + self.chunk], deterministic=True)[0].reshape(-1, self.action_dim)
            for lo in range(0, len(obs), self.chunk)
        ]
        return chunks[0] if len(chunks) == 1 else np.concatenate(chunks)

    def torch_actions(self, states: torch.Tensor) -> torch.Tensor:
        """``pi(states)`` as a differentiable torch function, ``(M, n) -> (M, m)`` float32: the same
        observation, network and unscaling (squashed policies) or clipping (others) as ``__call__``, so a
        verifier can back-propagate through the controller (its gradient attack)."""
        s = states.to(torch.float32)
        if self.geometry is not None and self.geometry.periodic_dims:  # observation_from_state, in torch
            g = self.geometry
            parts = [s[:, list(g.position_dims)]]
            parts += [torch.stack([torch.cos(s[:, i]), torch.sin(s[:, i])], dim=1) for i in g.periodic_dims]
            s = torch.cat(parts, dim=1)
        actions = self.policy._predict(s.reshape(len(s), *self.observation_space.shape), deterministic=True)
        actions = actions.reshape(len(s), self.action_dim)
        low = torch.as_tensor(self.action_space.low, dtype=torch.float32)
        high = torch.as_tensor(self.action_space.high, dtype=torch.float32)
        if self.policy.squash_output:
            return low + 0.5 * (actions + 1.0) * (high - low)
        return torch.clamp(actions, low, high)


def _training_geometry(model: Any) -> Any:
    """The ``NavGeometry`` of the env an SB3 algorithm holds (a learnt-model or SafeNav env), else None."""
    from safe_nav_envs.geometry import NavGeometry

    get_env = getattr(model, "get_env", None)
    env = get_env() if callable(get_env) else None
    if env is None:
        return None
    try:
        geometry = env.get_attr("geometry", [0])[0]
    except (AttributeError, IndexError, ValueError):
        return None
    return geometry if isinstance(geometry, NavGeometry) else None


# -------------------------------------------------------------------- reading an SB3 zip (no unpickling)
def _read_data(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The zip's ``data`` JSON, parsed as plain JSON (``":serialized:"`` values stay base64 text)."""
    try:
        with zipfile.ZipFile(path) as zf:
            info = zf.getinfo("data")
            text = zf.read(info) if info.file_size <= MAX_DATA_BYTES else None
        data = json.loads(text.decode("utf-8")) if text is not None else None
    except (zipfile.BadZipFile, KeyError, OSError, UnicodeError, ValueError, RecursionError) as err:
        raise ValueError(f"{path}: not an SB3 model zip ({type(err).__name__}: {err})") from err
    if text is None:
        raise ValueError(f"{path}: not an SB3 model zip (its 'data' entry is {info.file_size} bytes)")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not an SB3 model zip (its 'data' is not a JSON object)")
    return data


def _read_state_dict(path: str | os.PathLike[str], max_bytes: int) -> dict[str, torch.Tensor]:
    """``policy.pth`` with ``torch.load(weights_only=True)``: tensors and plain containers only, and no
    larger than ``max_bytes`` (checked on the zip's header before anything is decompressed)."""
    from torch.torch_version import TorchVersion

    if TorchVersion(torch.__version__) < (2, 6):  # CVE-2025-32434: weights_only could still run code
        raise PolicyLoadRefused(
            f"{path}: torch {torch.__version__} cannot read weights safely (torch.load(weights_only=True) "
            f"is safe from torch 2.6 on): upgrade torch. {TRUST_HINT}"
        )
    raw = read_member(path, "policy.pth", max_bytes, "SB3 model zip")
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 (weights_only refusing a pickle, a corrupt file, ...)
        raise PolicyLoadRefused(
            f"{path}: its policy.pth is not plain tensor data: torch.load(weights_only=True) refused it "
            f"({type(err).__name__}: {err}). {TRUST_HINT}"
        ) from err
    if not isinstance(state, Mapping) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise PolicyLoadRefused(f"{path}: its policy.pth is not a state dict of named tensors")
    return dict(state)


def _plain_fields(entry: Any) -> dict[str, Any] | None:
    """The human-readable copy SB3 stores next to a serialized object (never the pickle itself)."""
    if not isinstance(entry, dict):
        return None
    return {k: v for k, v in entry.items() if k != ":serialized:"}


_INIT_NAME = re.compile(r"^<function (\w+)\.__init__ at ")


def _algorithm_name(data: dict[str, Any], path: str | os.PathLike[str]) -> str:
    """SAC, PPO, TD3, A2C or DDPG, from the plain text of ``data`` only."""
    fields = _plain_fields(data.get("policy_class")) or {}
    module = fields.get("__module__")
    init = fields.get("__init__")
    match = _INIT_NAME.match(init) if isinstance(init, str) else None
    cls = match.group(1) if match else None
    if module == "stable_baselines3.sac.policies" and cls == "SACPolicy":
        return "SAC"
    if module == "stable_baselines3.td3.policies" and cls == "TD3Policy":
        # SB3's DDPG is TD3 with policy_delay 1 and the target policy noise clipped to 0
        ddpg = data.get("policy_delay") == 1 and data.get("target_noise_clip") == 0.0
        return "DDPG" if ddpg else "TD3"
    if module == "stable_baselines3.common.policies" and cls == "ActorCriticPolicy":
        return "PPO" if "n_epochs" in data or "clip_range" in data else "A2C"
    raise PolicyLoadRefused(
        f"{path}: its policy class ({module or '?'}.{cls or '?'}) is not the MlpPolicy of one of "
        f"{', '.join(ALGORITHMS)}, so it cannot be rebuilt without running code from the file. {TRUST_HINT}"
    )


def detect_algorithm(path: str | os.PathLike[str], *, trusted: bool = False) -> type:
    """The SB3 class that saved ``path``, read from the plain text of the zip's ``data``.

    Nothing is unpickled. With ``trusted=True`` a file whose policy class is not recognised is tried with
    each algorithm's full SB3 ``load`` in turn (which runs code stored in the file).
    """
    import stable_baselines3 as sb3

    data = _read_data(path)
    try:
        return getattr(sb3, _algorithm_name(data, path))
    except PolicyLoadRefused:
        if not trusted:
            raise
    for name in ALGORITHMS:  # trusted: e.g. a custom policy class; the first algorithm that loads it
        cls = getattr(sb3, name)
        try:
            cls.load(path, device="cpu")
            return cls
        except Exception:  # noqa: BLE001, S112 (trying the candidates)
            continue
    raise ValueError(f"{path}: no SB3 algorithm of {ALGORITHMS} can load it")


# -------------------------------------------------------------------- policy_kwargs from plain data
def _known_classes() -> dict[str, dict[str, type]]:
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from torch import nn, optim

    def by_repr(*classes: type) -> dict[str, type]:
        return {str(c): c for c in classes}  # "<class 'torch.nn.modules.activation.ReLU'>", as SB3 writes it

    return {
        "activation_fn": by_repr(
            nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU, nn.SiLU, nn.GELU, nn.Sigmoid, nn.Softplus, nn.Identity
        ),
        "optimizer_class": by_repr(optim.Adam, optim.AdamW, optim.RMSprop, optim.SGD),
        "features_extractor_class": by_repr(FlattenExtractor),
    }


_BOOL_KWARGS = (
    "use_sde",
    "use_expln",
    "normalize_images",
    "share_features_extractor",
    "ortho_init",
    "full_std",
    "squash_output",
)
_FLOAT_KWARGS = ("log_std_init", "clip_mean")


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _layer_sizes(value: Any) -> list[int] | None:
    if isinstance(value, list) and all(_is_int(w) and w > 0 for w in value):
        return list(value)
    return None


def _net_arch(value: Any) -> list[int] | dict[str, list[int]] | None:
    if isinstance(value, list) and value and isinstance(value[0], dict):  # SB3 < 1.8 format: [dict(...)]
        value = value[0]
    if isinstance(value, dict):
        if not set(value) <= {"pi", "vf", "qf"}:
            return None
        arch = {k: _layer_sizes(v) for k, v in value.items()}
        if any(v is None for v in arch.values()):
            return None
        nets: list[list[int]] = list(arch.values())  # type: ignore[arg-type]
        out: list[int] | dict[str, list[int]] = arch  # type: ignore[assignment]
    else:
        sizes = _layer_sizes(value)
        if sizes is None:
            return None
        nets, out = [sizes], sizes
    if sum(sum(a * b for a, b in zip([1, *n], n, strict=False)) for n in nets) > MAX_POLICY_PARAMETERS:
        return None
    return out


def _optimizer_kwargs(value: Any) -> dict[str, Any] | None:
    if not isinstance(value, dict):
        return None
    out: dict[str, Any] = {}
    for k, v in value.items():
        if isinstance(v, bool) or v is None or _is_number(v):
            out[k] = v
        elif isinstance(v, list) and all(_is_number(x) for x in v):
            out[k] = tuple(v)  # e.g. Adam's betas, a tuple that JSON stored as a list
        else:
            return None
    return out


def _policy_kwargs(data: dict[str, Any], path: str | os.PathLike[str]) -> dict[str, Any]:
    """``policy_kwargs`` rebuilt from plain data; refuses any entry that only the pickle could restore."""
    raw = data.get("policy_kwargs", {})
    if isinstance(raw, dict) and ":serialized:" in raw:
        if raw.get(":type:") != "<class 'dict'>":
            raise PolicyLoadRefused(
                f"{path}: its policy_kwargs is a pickled {raw.get(':type:')}. {TRUST_HINT}"
            )
        raw = {k: v for k, v in raw.items() if k not in (":type:", ":serialized:")}
    if not isinstance(raw, dict):
        raise PolicyLoadRefused(f"{path}: its policy_kwargs is not a dict ({raw!r})")
    classes = _known_classes()
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key == "device":  # SB3 drops it too: the device is the loader's choice
            continue
        if key == "net_arch":
            ok: Any = value is None or _net_arch(value) is not None
            converted: Any = None if value is None else _net_arch(value)
        elif key in _BOOL_KWARGS:
            ok, converted = isinstance(value, bool), value
        elif key in _FLOAT_KWARGS:
            ok, converted = _is_number(value), value
        elif key == "n_critics":
            ok = _is_int(value) and 1 <= value <= 100
            converted = value
        elif key in classes:
            converted = classes[key].get(value) if isinstance(value, str) else None
            ok = converted is not None
        elif key == "optimizer_kwargs":
            converted = None if value is None else _optimizer_kwargs(value)
            ok = value is None or converted is not None
        elif key == "features_extractor_kwargs":
            ok, converted = value in (None, {}), None
        else:
            ok, converted = False, None
        if not ok:
            raise PolicyLoadRefused(
                f"{path}: policy_kwargs[{key!r}] = {value!r} cannot be rebuilt from plain data (supported: "
                f"net_arch of layer sizes, flags and numbers, and the torch/SB3 classes "
                f"{sorted(c.__name__ for m in classes.values() for c in m.values())}). {TRUST_HINT}"
            )
        out[key] = converted
    return out


# -------------------------------------------------------------------- spaces
_BOX_TYPES = ("<class 'gymnasium.spaces.box.Box'>", "<class 'gym.spaces.box.Box'>")
_DTYPES = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8")


def _parse_array(text: Any, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray | None:
    """An array from numpy's ``str`` (``"[ 0. -3.1415927]"``); ``None`` if abridged (``...``) or odd."""
    if not isinstance(text, str) or "..." in text:
        return None
    tokens = text.replace("[", " ").replace("]", " ").replace(",", " ").split()
    try:
        values = np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        return None
    if values.size != int(np.prod(shape)):
        return None
    return values.astype(dtype).reshape(shape)


def _recorded_shape(entry: Any) -> tuple[int, ...] | None:
    fields = _plain_fields(entry) or {}
    shape = fields.get("_shape")
    if isinstance(shape, list) and all(_is_int(d) and d >= 0 for d in shape):
        return tuple(shape)
    return None


def _recorded_box(entry: Any) -> spaces.Box | None:
    """The Box SB3 recorded, from its plain-text copy; ``None`` where that copy is not exact enough."""
    fields = _plain_fields(entry) or {}
    shape = _recorded_shape(entry)
    if fields.get(":type:") not in _BOX_TYPES or shape is None or fields.get("dtype") not in _DTYPES:
        return None
    dtype = np.dtype(fields["dtype"])
    low = _parse_array(fields.get("low"), shape, dtype)
    high = _parse_array(fields.get("high"), shape, dtype)
    if low is None or high is None or np.any(low > high):
        return None
    return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)  # type: ignore[arg-type]


def _check_spaces(
    path: Path, env_id: str, recorded: dict[str, Any], spec_spaces: dict[str, spaces.Space]
) -> None:
    """The file's spaces (objects from a trusted load, or plain-data entries) must be the env's."""
    for what in ("observation", "action"):
        got = recorded.get(f"{what}_space")
        want = spec_spaces[what]
        if isinstance(got, dict):  # plain data of a zip: compare what parses, refuse what is not a Box
            if got.get(":type:") is not None and got.get(":type:") not in _BOX_TYPES:
                raise ValueError(f"{path}: {what} space {got.get(':type:')} does not match {env_id}'s {want}")
            box = _recorded_box(got)
            if box is None:
                shape = _recorded_shape(got)
                if shape is not None and shape != want.shape:
                    raise ValueError(
                        f"{path}: {what} space of shape {shape} does not match {env_id}'s {want}"
                    )
                continue
            got = box
        if got is None:
            continue
        if (
            not isinstance(got, spaces.Box)
            or not isinstance(want, spaces.Box)
            or got.shape != want.shape
            or not (np.allclose(got.low, want.low) and np.allclose(got.high, want.high))
        ):
            raise ValueError(f"{path}: {what} space {got} does not match {env_id}'s {want}")


# -------------------------------------------------------------------- loading
def _constant(value: float) -> Callable[[float], float]:
    return lambda _progress_remaining: value


def _load_safe(path: Path, env_id: str | None, env_config: Any = None) -> SB3StatePolicy:
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    data = _read_data(path)
    name = _algorithm_name(data, path)
    kwargs = _policy_kwargs(data, path)
    geometry = None
    if env_id is not None:
        from training.envs import config_of, env_spec

        spec = env_spec(env_id, config_of(env_config))
        _check_spaces(
            path, env_id, data, {"observation": spec.observation_space, "action": spec.action_space}
        )
        obs_space, act_space, geometry = spec.observation_space, spec.action_space, spec.geometry
    else:
        obs_space, act_space = (
            _recorded_box(data.get("observation_space")),
            _recorded_box(data.get("action_space")),
        )
        if obs_space is None or act_space is None:
            raise PolicyLoadRefused(
                f"{path}: its spaces are stored only as pickles (no exact plain-text Box): pass env_id "
                f"(the env the controller runs in) to take the spaces from the env. {TRUST_HINT}"
            )
    policy_class = {"SAC": SACPolicy, "TD3": TD3Policy, "DDPG": TD3Policy}.get(name, ActorCriticPolicy)
    if policy_class is ActorCriticPolicy:  # on-policy algorithms pass use_sde to the policy themselves
        use_sde = data.get("use_sde", False)
        if not isinstance(use_sde, bool):
            raise PolicyLoadRefused(f"{path}: its use_sde is {use_sde!r}, not a flag")
        kwargs["use_sde"] = use_sde
    lr = data.get("learning_rate")
    lr_schedule = _constant(float(lr) if _is_number(lr) else 0.0)  # only the (unused) optimizer sees it
    try:
        with torch.random.fork_rng(devices=[]):  # building the net draws initial weights: keep torch's RNG
            policy = policy_class(obs_space, act_space, lr_schedule, **kwargs)
    except Exception as err:  # noqa: BLE001 (bad kwargs for this policy class, odd spaces)
        raise PolicyLoadRefused(
            f"{path}: cannot rebuild the {name} policy from its policy_kwargs {kwargs} "
            f"({type(err).__name__}: {err}). {TRUST_HINT}"
        ) from err
    state = _read_state_dict(path, state_dict_limit(policy.state_dict()))  # bounded by the rebuilt net
    bad = [k for k, t in state.items() if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if bad:
        raise PolicyLoadRefused(f"{path}: its weights hold NaN or inf ({', '.join(bad[:3])}): the training "
                                "diverged before it was saved; use an earlier checkpoint or retrain")
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise PolicyLoadRefused(
            f"{path}: its weights do not fit the {name} policy rebuilt from its policy_kwargs and the "
            f"spaces of {env_id or 'the file'} ({err}). {TRUST_HINT}"
        ) from err
    policy = policy.to("cpu")
    policy.set_training_mode(False)
    return SB3StatePolicy(policy, env_id=env_id, algorithm=name, geometry=geometry)


def _load_trusted(path: Path, env_id: str | None, env_config: Any = None) -> SB3StatePolicy:
    cls = detect_algorithm(path, trusted=True)
    try:
        model = cls.load(path, device="cpu")
    except Exception as err:
        raise ValueError(f"{path}: {cls.__name__} could not load it ({type(err).__name__}: {err})") from err
    if env_id is None:
        return SB3StatePolicy(model)
    from training.envs import config_of, env_spec

    spec = env_spec(env_id, config_of(env_config))
    _check_spaces(
        path,
        env_id,
        {"observation_space": model.observation_space, "action_space": model.action_space},
        {"observation": spec.observation_space, "action": spec.action_space},
    )
    return SB3StatePolicy(model, env_id=env_id, geometry=spec.geometry)


def load_policy(
    path: str | os.PathLike[str], env_id: str | None = None, *, trusted: bool = False, env_config: Any = None
) -> SB3StatePolicy:
    """Load an SB3 zip as a ``SB3StatePolicy``; with ``env_id``, its spaces must be the env's (the env with
    the configuration ``env_config``: an env, an ``EnvSpec`` or a configuration dict; None: the defaults),
    and the policy maps states to observations with that env's geometry.

    By default nothing in the file is unpickled (see the module docstring): the policy network is rebuilt
    from SB3's own class and plain data, the weights are read with ``torch.load(weights_only=True)``, and
    a file that needs its pickles is refused with ``PolicyLoadRefused``. ``env_id`` gives the spaces
    (without it they are parsed from the plain copy the zip holds). ``trusted=True`` runs SB3's full
    ``load`` instead, which executes code stored in the file: only for files you trust.
    """
    path = Path(path)
    if not regular_file(path, "policy file"):
        raise FileNotFoundError(f"policy file not found: {path}")
    return _load_trusted(path, env_id, env_config) if trusted else _load_safe(path, env_id, env_config)


__all__ = [
    "ALGORITHMS",
    "PolicyLoadRefused",
    "SB3StatePolicy",
    "detect_algorithm",
    "load_policy",
]
