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
from training.policy_io import ActionRescale, PolicyLoadRefused, observations, torch_observations
from training.vecnormalize import ObsNormalization, load_vecnormalize, recorded_normalization

ALGORITHMS = ("SAC", "PPO", "TD3", "A2C", "DDPG")

TRUST_HINT = (
    "If you trust where the file comes from, load it with load_policy(..., trusted=True) "
    "(safe-nav: --trust-policy-file), which runs SB3's full load and the code stored in the file."
)
MAX_DATA_BYTES = 64 * 2**20  # the JSON "data" of an SB3 zip is a few kB
MAX_POLICY_PARAMETERS = 100_000_000  # a net_arch larger than this is not a controller but a memory bomb
# trusted loads (SB3's own loader reads every member): float32 weights of the largest net, its optimiser's
# two moments and a copy (target networks), and the data; a zip that inflates beyond it is refused unread
MAX_TRUSTED_ZIP_BYTES = 4 * 4 * MAX_POLICY_PARAMETERS + MAX_DATA_BYTES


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
        obs_normalization: ObsNormalization | None = None,
        action_rescale: ActionRescale | None = None,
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
        if obs_normalization is not None:
            obs_normalization.check(self.observation_space.shape, obs_normalization.source)
        self.obs_normalization = obs_normalization
        if action_rescale is not None:
            action_rescale.check(self.action_space)
        self.action_rescale = action_rescale

    @property
    def algorithm(self) -> str:
        return self._algorithm or type(self.model).__name__

    def __call__(self, states: np.ndarray) -> np.ndarray:
        obs = observations(self.geometry, states, self.state_dim, self.observation_space.shape)
        if self.obs_normalization is not None:  # VecNormalize.normalize_obs, as deployed
            obs = self.obs_normalization(obs)
        if len(obs) == 0:
            return np.empty((0, self.action_dim), dtype=self.action_space.dtype)
        chunks = [
            self.policy.predict(obs[lo : lo + self.chunk], deterministic=True)[0].reshape(-1, self.action_dim)
            for lo in range(0, len(obs), self.chunk)
        ]
        actions = chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
        return actions if self.action_rescale is None else self.action_rescale(actions)

    def torch_actions(self, states: torch.Tensor) -> torch.Tensor:
        """``pi(states)`` as a differentiable torch function, ``(M, n) -> (M, m)`` float32: the same
        observation, network and unscaling (squashed policies) or clipping (others) as ``__call__``, so a
        verifier can back-propagate through the controller (its gradient attack)."""
        s = torch_observations(self.geometry, states)
        if self.obs_normalization is not None:
            s = self.obs_normalization.torch(s)
        actions = self.policy._predict(s.reshape(len(s), *self.observation_space.shape), deterministic=True)
        actions = actions.reshape(len(s), self.action_dim)
        low = torch.as_tensor(self.action_space.low, dtype=torch.float32)
        high = torch.as_tensor(self.action_space.high, dtype=torch.float32)
        if self.policy.squash_output:
            actions = low + 0.5 * (actions + 1.0) * (high - low)
        else:
            actions = torch.clamp(actions, low, high)
        return actions if self.action_rescale is None else self.action_rescale.torch(actions)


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
    except Exception as err:  # weights_only refusing a pickle, a corrupt file, ...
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
        except Exception:  # trying the candidates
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
            raise ValueError(f"{path}: {what} space {got} does not match {env_id}'s {want}"
                             + (_rescale_hint(got, want) if what == "action" else ""))


def _rescale_hint(got: Any, want: Any) -> str:
    """What to pass when a policy's actions are a rescaled copy of the env's (gymnasium RescaleAction)."""
    if not (isinstance(got, spaces.Box) and isinstance(want, spaces.Box) and got.shape == want.shape
            and np.all(np.isfinite(got.low)) and np.all(np.isfinite(got.high))):
        return ""
    lo, hi = np.unique(got.low), np.unique(got.high)
    text = (f"{lo[0]:g}, {hi[0]:g}" if len(lo) == 1 and len(hi) == 1
            else f"{got.low.tolist()}, {got.high.tolist()}")
    return (f": if the controller was trained under an action wrapper such as gymnasium's RescaleAction "
            f"(its actions in [{text}]), pass action_rescale=({text}) (safe-nav: --action-rescale "
            f"{text.replace(' ', '')}) so its actions are mapped onto the env's")


# -------------------------------------------------------------------- loading
def _constant(value: float) -> Callable[[float], float]:
    return lambda _progress_remaining: value


def _load_safe(path: Path, env_id: str | None, env_config: Any = None,
               obs_norm: ObsNormalization | None = None,
               rescale: tuple[Any, Any] | None = None) -> SB3StatePolicy:
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    data = _read_data(path)
    name = _algorithm_name(data, path)
    kwargs = _policy_kwargs(data, path)
    if obs_norm is None and recorded_normalization(data, name):
        raise PolicyLoadRefused(
            f"{path}: this {name} controller was trained under VecNormalize (the zip records the "
            "unnormalised observation), so it acts on normalised observations: pass the statistics, "
            "load_policy(..., vecnormalize='vecnormalize.pkl' or an .npz) (safe-nav: --vecnormalize PATH)")
    geometry = None
    rescaled: ActionRescale | None = None
    if env_id is not None:
        from training.envs import config_of, env_spec

        spec = env_spec(env_id, config_of(env_config))
        act_space = spec.action_space
        if rescale is not None:
            rescaled = ActionRescale(rescale[0], rescale[1], spec.action_space)
            act_space = rescaled.space
        _check_spaces(path, env_id, data, {"observation": spec.observation_space, "action": act_space})
        obs_space, geometry = spec.observation_space, spec.geometry
    else:
        if rescale is not None:
            raise ValueError(f"{path}: action_rescale maps the policy's actions onto an env's action space: "
                             "pass env_id too")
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
    except Exception as err:  # bad kwargs for this policy class, odd spaces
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
    return SB3StatePolicy(policy, env_id=env_id, algorithm=name, geometry=geometry,
                          obs_normalization=obs_norm, action_rescale=rescaled)


def _check_inflated_size(path: Path) -> None:
    """Refuse, before SB3's loader inflates anything, a zip whose members would together inflate to more
    than ``MAX_TRUSTED_ZIP_BYTES`` (sizes from the central directory, which ``zipfile`` never reads past).
    Trusting a file's code is not trusting it to fit in memory."""
    from safe_nav_core.limits import open_zip

    with open_zip(path, "SB3 model zip") as zf:
        total = sum(info.file_size for info in zf.infolist())
    if total > MAX_TRUSTED_ZIP_BYTES:
        raise ValueError(f"{path}: the SB3 model zip would inflate to {total / 2**30:.1f} GiB, more than the "
                         f"{MAX_TRUSTED_ZIP_BYTES / 2**30:.1f} GiB that the weights of a net of "
                         f"{MAX_POLICY_PARAMETERS:,} parameters, their optimiser and the data need: refused "
                         "before decompressing it, even with trusted=True")


def _load_trusted(path: Path, env_id: str | None, env_config: Any = None,
                  obs_norm: ObsNormalization | None = None,
                  rescale: tuple[Any, Any] | None = None) -> SB3StatePolicy:
    cls = detect_algorithm(path, trusted=True)
    _check_inflated_size(path)
    try:
        model = cls.load(path, device="cpu")
    except Exception as err:
        raise ValueError(f"{path}: {cls.__name__} could not load it ({type(err).__name__}: {err})") from err
    if env_id is None:
        if rescale is not None:
            raise ValueError(f"{path}: action_rescale maps the policy's actions onto an env's action space: "
                             "pass env_id too")
        return SB3StatePolicy(model, obs_normalization=obs_norm)
    from training.envs import config_of, env_spec

    spec = env_spec(env_id, config_of(env_config))
    rescaled = None if rescale is None else ActionRescale(rescale[0], rescale[1], spec.action_space)
    _check_spaces(
        path,
        env_id,
        {"observation_space": model.observation_space, "action_space": model.action_space},
        {"observation": spec.observation_space, "action": spec.action_space if rescaled is None
         else rescaled.space},
    )
    return SB3StatePolicy(model, env_id=env_id, geometry=spec.geometry, obs_normalization=obs_norm,
                          action_rescale=rescaled)


def load_policy(
    path: str | os.PathLike[str],
    env_id: str | None = None,
    *,
    trusted: bool = False,
    env_config: Any = None,
    vecnormalize: str | os.PathLike[str] | ObsNormalization | None = None,
    action_rescale: tuple[Any, Any] | None = None,
) -> Any:
    """Load a controller as a ``StatePolicy``: an SB3 zip as a ``SB3StatePolicy``, a ``.onnx`` graph as an
    ``OnnxStatePolicy`` (``training.onnx_policy``: onnxruntime, standard operators only).

    With ``env_id``, its spaces must be the env's (the env with the configuration ``env_config``: an env,
    an ``EnvSpec`` or a configuration dict; None: the defaults), and the policy maps states to
    observations with that env's geometry.

    By default nothing in the file is unpickled (see the module docstring): the policy network is rebuilt
    from SB3's own class and plain data, the weights are read with ``torch.load(weights_only=True)``, and
    a file that needs its pickles is refused with ``PolicyLoadRefused``. ``env_id`` gives the spaces
    (without it they are parsed from the plain copy the zip holds). ``trusted=True`` runs SB3's full
    ``load`` instead, which executes code stored in the file: only for files you trust.

    ``vecnormalize``: the ``VecNormalize`` statistics the controller was trained with (a ``.pkl`` of
    ``VecNormalize.save``, read with a restricted unpickler, or an ``.npz``; ``training.vecnormalize``):
    observations are normalised as SB3's ``normalize_obs`` does before the policy sees them. A PPO or
    A2C zip that records training under ``VecNormalize`` is refused without it.
    ``action_rescale=(low, high)``: the controller was trained under gymnasium's ``RescaleAction(env,
    low, high)``; its actions in ``[low, high]`` are mapped onto the env's action box and clipped to it,
    as the env executes them (needs ``env_id``).
    """
    path = Path(path)
    if not regular_file(path, "policy file"):
        raise FileNotFoundError(f"policy file not found: {path}")
    obs_norm = vecnormalize if isinstance(vecnormalize, ObsNormalization) or vecnormalize is None \
        else load_vecnormalize(vecnormalize)
    if path.suffix.lower() == ".onnx":
        from training.onnx_policy import load_onnx_policy

        return load_onnx_policy(path, env_id, env_config=env_config, vecnormalize=obs_norm,
                                action_rescale=action_rescale)
    load = _load_trusted if trusted else _load_safe
    return load(path, env_id, env_config, obs_norm, action_rescale)


__all__ = [
    "ALGORITHMS",
    "ActionRescale",
    "PolicyLoadRefused",
    "SB3StatePolicy",
    "detect_algorithm",
    "load_policy",
]
