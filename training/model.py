"""The learnt dynamics model f̂θ(s, a) = Δŝ (paper §3.1), its training, saving and loading.

Network (``DynamicsMLP``):

- features: the non-periodic state dimensions, ``(cos θ, sin θ)`` for every periodic state dimension
  (the heading θ of SafeDubinsNav-v0, ``geometry.periodic_dims``), the non-angle actions, and
  ``(cos ψ, sin ψ)`` for every angle action (heading ψ, pitch φ; the env's ``angle_action_dims``). The
  true step moves by about ``v·(cos ψ, sin ψ)·Δt``; an angle fed raw puts ψ = -π and ψ = π at opposite
  ends of the input range and the fit is much worse. The output for a periodic dimension is its wrapped
  change (``wrap_angle(θ' - θ)``, what ``training.data`` records), so θ = π - ε and θ = -π + ε, the same
  heading up to 2ε, get the same small predicted turn.
- every feature is normalised by the training set's mean and std (stored as buffers, saved with the
  weights), then ``tanh`` hidden layers, and a bounded output ``Δŝ = c · tanh(z)`` per state dimension,
  with ``c = out_margin · max|Δs|`` on the training data (Assumption 1 of the paper: Lipschitz and bounded).

Training (``train_model``): an 80/20 seeded train/validation split; Adam on the mean squared error (of
``Δs / c`` per dimension, so that every dimension counts alike); early stopping on the validation loss,
keeping the best weights. The validation residuals ``Δŝ - Δs`` are returned for the error bound.

Ensemble (``ModelConfig.ensemble = E > 1``, PETS/MBPO style): E members, each trained as above on its own
bootstrap resample of the training split (``bootstrap=True``) from its own initial weights, all sharing
the normalisation of the training split, each early-stopped on the common validation split. The model
the verifier uses is their mean, ``Δŝ = (1/E) Σ_k f̂_k(s, a)`` (still bounded by ``c``). The uncertainty
scale per state dimension is

    σ_i(s, a) = sqrt(spread_i(s, a)² + floor_i²),   spread_i = std_k f̂_k,i(s, a)  (over members, ddof=0)

with ``floor_i = sigma_floor · std_i`` (the training-split residual std of the mean model), so σ > 0
everywhere; for E = 1 the spread is 0 and σ is the constant floor (a single model).
One file (``model.pt``, ``torch.load(weights_only=True)``) holds all members, the periodic state
dimensions and the env configuration the data came from (``env_config`` and its ``env_config_hash``,
``safe_nav_envs.config_hash``): ``LearnedModel.load(path, env_config=env)`` refuses a model made for another
configuration of the env. Files of versions 1 and 2 (before configurations) load as models of the default
configuration.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from safe_nav_core.io import atomic_write
from safe_nav_core.limits import regular_file
from safe_nav_core.progress import progress_bar
from training.data import TransitionData
from training.envs import check_config_hash, config_fingerprint, config_of, env_spec

MODEL_FORMAT = "safe-nav-dynamics-model"
MODEL_VERSION = 3  # 3: periodic_state_dims, env_config(_hash); 2: an ensemble, sigma_floor; 1 and 2 load
_PREDICT_CHUNK = 65536


class DynamicsMLP(nn.Module):
    """``(s, a) -> Δŝ``: features, normalisation, tanh hidden layers, ``c·tanh`` output."""

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        angle_dims: tuple[int, ...] = (),
        hidden: tuple[int, ...] = (64, 64),
        periodic_state_dims: tuple[int, ...] = (),
    ) -> None:
        super().__init__()
        if any(not 0 <= i < action_dim for i in angle_dims):
            raise ValueError(f"angle_dims {angle_dims} out of range for action_dim {action_dim}")
        if any(not 0 <= i < state_dim for i in periodic_state_dims):
            raise ValueError(f"periodic_state_dims {periodic_state_dims} out of range for {state_dim} states")
        self.state_dim = int(state_dim)
        self.action_dim = int(action_dim)
        self.angle_dims = tuple(int(i) for i in angle_dims)
        self.hidden = tuple(int(h) for h in hidden)
        self.periodic_state_dims = tuple(sorted(int(i) for i in periodic_state_dims))
        self._plain_dims = [i for i in range(action_dim) if i not in self.angle_dims]
        self._plain_state_dims = [i for i in range(state_dim) if i not in self.periodic_state_dims]
        n_features = (
            len(self._plain_state_dims)
            + 2 * len(self.periodic_state_dims)
            + len(self._plain_dims)
            + 2 * len(self.angle_dims)
        )
        layers: list[nn.Module] = []
        width = n_features
        for h in self.hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, state_dim))
        self.net = nn.Sequential(*layers)
        self.register_buffer("feature_mean", torch.zeros(n_features))
        self.register_buffer("feature_std", torch.ones(n_features))
        self.register_buffer("out_scale", torch.ones(state_dim))

    @property
    def n_features(self) -> int:
        return int(self.feature_mean.shape[0])

    def features(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Raw (unnormalised) features: the plain state dimensions, (cos, sin) of each periodic state
        dimension, the plain actions, (cos, sin) of each angle action."""
        if self.periodic_state_dims:
            theta = states[:, list(self.periodic_state_dims)]
            parts = [states[:, self._plain_state_dims], torch.cos(theta), torch.sin(theta)]
        else:
            parts = [states]
        parts.append(actions[:, self._plain_dims])
        if self.angle_dims:
            angles = actions[:, list(self.angle_dims)]
            parts += [torch.cos(angles), torch.sin(angles)]
        return torch.cat(parts, dim=1)

    def set_normalisation(self, features: torch.Tensor, deltas: torch.Tensor, out_margin: float) -> None:
        self.feature_mean.copy_(features.mean(dim=0))
        self.feature_std.copy_(features.std(dim=0).clamp_min(1e-6) if len(features) > 1 else 1.0)
        self.out_scale.copy_((out_margin * deltas.abs().max(dim=0).values).clamp_min(1e-6))

    def forward_normalised(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``tanh(z)`` in [-1, 1]: the prediction divided by ``out_scale``."""
        x = (self.features(states, actions) - self.feature_mean) / self.feature_std
        return torch.tanh(self.net(x))

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.out_scale * self.forward_normalised(states, actions)


class EnsembleMean(nn.Module):
    """The mean of E ``DynamicsMLP`` members with a shared normalisation: ``(s, a) -> (1/E) Σ_k f̂_k``."""

    def __init__(self, members: Sequence[DynamicsMLP]) -> None:
        super().__init__()
        if len(members) < 1:
            raise ValueError("an ensemble needs at least one member")
        first = members[0]
        for m in members[1:]:
            if (m.state_dim, m.action_dim, m.angle_dims, m.hidden, m.periodic_state_dims) != (
                first.state_dim,
                first.action_dim,
                first.angle_dims,
                first.hidden,
                first.periodic_state_dims,
            ):
                raise ValueError("ensemble members must have the same dimensions and hidden layers")
        self.members = nn.ModuleList(members)
        self.state_dim, self.action_dim = first.state_dim, first.action_dim
        self.angle_dims, self.hidden = first.angle_dims, first.hidden
        self.periodic_state_dims = first.periodic_state_dims

    @property
    def out_scale(self) -> torch.Tensor:
        return self.members[0].out_scale

    def stacked(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Every member's prediction, ``(E, M, n)``."""
        return torch.stack([m(states, actions) for m in self.members])

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.stacked(states, actions).mean(dim=0)


@dataclass(frozen=True)
class ModelConfig:
    """How the model is built and trained.

    ``angle_dims`` None: the env's ``angle_action_dims``; ``periodic_state_dims`` None: the env geometry's
    ``periodic_dims`` (both fed to the network as cos and sin). ``batch_size`` None: full batch.
    ``patience``: epochs without a validation improvement (by a relative ``min_delta``) before stopping.
    ``optimizer``: "adam" (``lr`` decayed exponentially to ``lr_final`` over ``epochs``) or "lbfgs"
    (full batch, strong-Wolfe line search; one "epoch" is ``lbfgs_iter`` inner iterations, and
    ``lbfgs_patience`` replaces ``patience``): L-BFGS reaches a lower error on smooth small data sets in fewer
    seconds.
    ``ensemble``: number of members E (1: a single model, as in the paper). ``bootstrap``: with E > 1, each
    member trains on a bootstrap resample of the training split (else on the whole split, differing only
    in its initial weights). ``member_epochs``: with E > 1, at most this many epochs per member (None:
    ``epochs``), which bounds the cost to about E · member_epochs L-BFGS epochs. ``sigma_floor``: the
    floor of σ as a share of the training residual std (0.3: on SafeLandNav closed-loop data it gave a
    tighter per-episode local bound than 0.03 or 0.1 at the same held-out coverage).
    """

    hidden: tuple[int, ...] = (64, 64)
    angle_dims: tuple[int, ...] | None = None
    periodic_state_dims: tuple[int, ...] | None = None
    optimizer: str = "lbfgs"
    out_margin: float = 1.5
    lr: float = 3e-3
    lr_final: float = 3e-4
    epochs: int = 3000
    batch_size: int | None = None
    patience: int = 300
    min_delta: float = 1e-4
    val_fraction: float = 0.2
    weight_decay: float = 0.0
    lbfgs_iter: int = 20
    lbfgs_patience: int = 15
    ensemble: int = 1
    bootstrap: bool = True
    member_epochs: int | None = 60
    sigma_floor: float = 0.3


@dataclass
class TrainReport:
    """What ``train_model`` did; ``val_residuals`` (Δŝ - Δs on the validation set) feed the error bound."""

    n_train: int
    n_val: int
    epochs_run: int
    best_epoch: int
    train_mse: float
    val_mse: float
    val_std: tuple[float, ...]
    val_max_abs: tuple[float, ...]
    seconds: float
    cpu_seconds: float
    val_residuals: np.ndarray = field(repr=False)
    val_indices: np.ndarray = field(repr=False)
    ensemble: int = 1
    member_val_mse: tuple[float, ...] = ()
    sigma_floor: tuple[float, ...] = ()
    val_sigma: np.ndarray | None = field(default=None, repr=False)

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        for key in ("val_residuals", "val_indices", "val_sigma"):
            d.pop(key)
        return d


def _check_sizes(state_dim: int, action_dim: int, hidden: tuple, state_dicts: list) -> None:
    """The declared sizes must fit the weights the file holds: no width may exceed the largest dimension
    of any stored tensor (a metadata ``hidden`` of 10^10 would allocate before the weights are checked)."""
    sizes = [state_dim, action_dim, *hidden]
    if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in sizes):
        raise ValueError(f"state_dim, action_dim and hidden must be positive integers, got {sizes}")
    dims = [int(d) for sd in state_dicts if isinstance(sd, dict) for t in sd.values()
            if isinstance(t, torch.Tensor) for d in t.shape]
    widest = max(dims, default=0)
    if max(sizes) > widest:  # every width is a dimension of some weight matrix
        raise ValueError(f"the declared sizes (state_dim {state_dim}, action_dim {action_dim}, hidden "
                         f"{list(hidden)}) exceed the stored weights (widest dimension {widest}): the "
                         "metadata was edited")


class LearnedModel:
    """A trained ``DynamicsMLP`` or ensemble with its env id and time step; a ``DynamicsModel``.

    ``LearnedModel(net, env_id, dt)`` with one ``DynamicsMLP`` is a single model;
    ``LearnedModel([net_1, ..., net_E], env_id, dt, sigma_floor=...)`` an ensemble whose ``predict`` is the
    members' mean and whose ``sigma`` is their spread with a floor (see the module docstring).
    ``sigma_floor`` (one value per state dimension, > 0) defaults to ``1e-6 · out_scale``.
    ``env_config``: the configuration of the env the data came from (a dict, an env or an ``EnvSpec``;
    None: the default configuration); ``env_config_hash`` is its fingerprint (None for an env id that is
    not a configurable SafeNav env). ``periodic_state_dims`` are the members'.
    """

    def __init__(
        self,
        net: DynamicsMLP | Sequence[DynamicsMLP],
        env_id: str,
        dt: float,
        info: dict[str, Any] | None = None,
        sigma_floor: Sequence[float] | np.ndarray | None = None,
        env_config: Any = None,
    ) -> None:
        members = [net] if isinstance(net, DynamicsMLP) else list(net)
        if not members:
            raise ValueError("LearnedModel needs at least one DynamicsMLP")
        self.members: list[DynamicsMLP] = [m.eval() for m in members]
        # ``net`` computes the prediction: the member itself for E = 1, the mean module for E > 1
        self.net: nn.Module = self.members[0] if len(members) == 1 else EnsembleMean(self.members).eval()
        self.env_id = str(env_id)
        self.dt = float(dt)
        self.info: dict[str, Any] = dict(info or {})
        self.env_config: dict[str, Any] | None = config_of(env_config)
        self.env_config_hash: str | None = config_fingerprint(self.env_id, self.env_config)
        if sigma_floor is None:
            floor = 1e-6 * self.members[0].out_scale.detach().numpy().astype(np.float64)
        else:
            floor = np.asarray(sigma_floor, dtype=np.float64).reshape(-1)
        if floor.shape != (self.state_dim,) or not np.all(np.isfinite(floor) & (floor > 0)):
            raise ValueError(f"sigma_floor must be {self.state_dim} finite values > 0, got {floor}")
        self.sigma_floor: np.ndarray = floor
        # The last members' pass: (weights version, states, actions, predictions). A rollout asks for the
        # mean (the step) and for σ (a local bound) at the same batch, one after the other: one pass serves
        # both (the per-step σ of a local bound in the counterexample search costs nothing).
        self._last_pass: tuple[tuple[int, ...], np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def state_dim(self) -> int:
        return self.members[0].state_dim

    @property
    def action_dim(self) -> int:
        return self.members[0].action_dim

    @property
    def ensemble_size(self) -> int:
        return len(self.members)

    @property
    def periodic_state_dims(self) -> tuple[int, ...]:
        return self.members[0].periodic_state_dims

    def check_env(self, env_config: Any, what: str = "this model") -> None:
        """``ValueError`` unless ``env_config`` (an env, an ``EnvSpec`` or a configuration dict) is the
        configuration this model was trained for."""
        expected = config_fingerprint(self.env_id, config_of(env_config))
        check_config_hash(self.env_config_hash, expected, what)

    def _check(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = np.asarray(states, dtype=np.float32)
        a = np.asarray(actions, dtype=np.float32)
        if s.ndim != 2 or s.shape[1] != self.state_dim:
            raise ValueError(f"states must have shape (M, {self.state_dim}), got {s.shape}")
        if a.ndim != 2 or a.shape[1] != self.action_dim:
            raise ValueError(f"actions must have shape (M, {self.action_dim}), got {a.shape}")
        if len(s) != len(a):
            raise ValueError(f"{len(s)} states but {len(a)} actions")
        return s, a

    def _weights_version(self) -> tuple[int, ...]:
        """Where every member's parameters and buffers live and torch's in-place version counters of them:
        it changes whenever a weight is written (an optimiser step, ``load_state_dict``, ``copy_``) or
        replaced (``param.data = ...``, which keeps the counter)."""
        tensors = [t for m in self.members for t in (*m.parameters(), *m.buffers())]
        return (*(t.data_ptr() for t in tensors), sum(t._version for t in tensors))

    def predict_members(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Every member's Δŝ, ``(E, M, n)`` float64 (computed in float32, in chunks).

        The same batch (of at most ``_PREDICT_CHUNK`` pairs) asked again right after, with equal float32
        states and actions and unchanged weights, is answered from the last pass, bitwise the same."""
        s, a = self._check(states, actions)
        version = self._weights_version()
        last = self._last_pass
        if (last is not None and last[0] == version and last[1].shape == s.shape and last[2].shape == a.shape
                and np.array_equal(last[1], s) and np.array_equal(last[2], a)):
            return last[3].copy()
        out = self._members_pass(s, a)
        # kept for rollout-sized batches only: a grid's pass is asked once, and a copy would double it
        self._last_pass = (version, s.copy(), a.copy(), out.copy()) if len(s) <= _PREDICT_CHUNK else None
        return out

    def _members_pass(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        out = np.empty((len(self.members), *s.shape), dtype=np.float64)
        with torch.no_grad():
            for lo in range(0, len(s), _PREDICT_CHUNK):
                hi = lo + _PREDICT_CHUNK
                ts, ta = torch.from_numpy(s[lo:hi]), torch.from_numpy(a[lo:hi])
                for k, member in enumerate(self.members):
                    out[k, lo:hi] = member(ts, ta).numpy()
        return out

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Δŝ for a batch, ``(M, n)`` float64: the single model, or the members' mean."""
        if len(self.members) == 1:
            return self.predict_members(states, actions)[0]
        return self.predict_members(states, actions).mean(axis=0)

    def predict_with_sigma(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(Δŝ, σ)``, both ``(M, n)``, from one pass over the members."""
        preds = self.predict_members(states, actions)
        spread = preds.std(axis=0) if len(self.members) > 1 else np.zeros(preds.shape[1:])
        return preds.mean(axis=0), np.sqrt(spread**2 + self.sigma_floor**2)

    def sigma(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The uncertainty scale ``σ_i(s, a) = sqrt(std_k(f̂_k,i)² + floor_i²) > 0``, ``(M, n)``."""
        return self.predict_with_sigma(states, actions)[1]

    def predict_torch(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Δŝ as a torch tensor (differentiable; float32)."""
        return self.net(states.to(torch.float32), actions.to(torch.float32))

    def __call__(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return self.predict(states, actions)

    def weights_hash(self) -> str:
        """SHA-256 (hex) of env id, dt, every member's weights and buffers, and the σ floor; for a
        model of a non-default env configuration also the configuration's hash and the periodic state
        dimensions (a default-configuration model's hash leaves them out).

        A bound file records it: a bound is only valid for the model it was calibrated with.
        """
        h = hashlib.sha256(f"{self.env_id}|{self.dt!r}|{len(self.members)}".encode())
        if self.env_config_hash is not None and self.env_config_hash != config_fingerprint(self.env_id):
            h.update(f"|config {self.env_config_hash}".encode())
        if self.periodic_state_dims:
            h.update(f"|periodic {list(self.periodic_state_dims)}".encode())
        for member in self.members:
            for key, value in member.state_dict().items():
                h.update(key.encode())
                h.update(value.detach().to(torch.float64).contiguous().numpy().tobytes())
        h.update(self.sigma_floor.astype(np.float64).tobytes())
        return h.hexdigest()

    # ---------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        first = self.members[0]
        payload = {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "env_id": self.env_id,
            "dt": self.dt,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "angle_dims": list(first.angle_dims),
            "hidden": list(first.hidden),
            "periodic_state_dims": list(first.periodic_state_dims),
            "env_config": _plain(self.env_config),
            "env_config_hash": self.env_config_hash,
            "ensemble": len(self.members),
            "sigma_floor": [float(x) for x in self.sigma_floor],
            "info": _plain(self.info),
            "state_dicts": [
                {k: v.detach().clone() for k, v in m.state_dict().items()} for m in self.members
            ],
        }
        return atomic_write(path, lambda tmp: torch.save(payload, tmp))

    @classmethod
    def load(
        cls, path: str | os.PathLike[str], env_id: str | None = None, env_config: Any = None
    ) -> LearnedModel:
        """Load a model saved by ``save`` (format 1, 2 or 3); ``env_id`` given: it must be the model's env;
        ``env_config`` given (an env, an ``EnvSpec`` or a configuration dict): it must be the configuration
        the model was trained for (a file of version 1 or 2 is one of the default configuration).

        Raises FileNotFoundError for a missing file and ValueError for a corrupt file, another format,
        another env or env configuration, or dimensions that do not match the env or the weights.
        """
        path = Path(path)
        if not regular_file(path, "model file"):
            raise FileNotFoundError(f"model file not found: {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # corrupt zip, pickle refused by weights_only, truncated file ...
            raise ValueError(
                f"{path}: not a readable SafeNav model file ({type(err).__name__}: {err})"
            ) from err
        if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
            raise ValueError(f"{path}: not a SafeNav dynamics model (format tag missing or wrong)")
        version = payload.get("version")
        if version not in (1, 2, MODEL_VERSION):
            raise ValueError(f"{path}: model format version {version}, expected 1 to {MODEL_VERSION}")
        try:
            model_env = str(payload["env_id"])
            state_dim, action_dim = int(payload["state_dim"]), int(payload["action_dim"])
            dt = float(payload["dt"])
            angle_dims, hidden = tuple(payload["angle_dims"]), tuple(payload["hidden"])
            if version == 1:
                state_dicts, floor = [payload["state_dict"]], None
            else:
                state_dicts, floor = list(payload["state_dicts"]), payload.get("sigma_floor")
                if len(state_dicts) != int(payload["ensemble"]) or not state_dicts:
                    raise ValueError(f"{len(state_dicts)} members but ensemble {payload['ensemble']}")
            periodic = tuple(int(i) for i in payload.get("periodic_state_dims", ()))
            recorded_config = payload.get("env_config")
            if recorded_config is not None and not isinstance(recorded_config, dict):
                raise TypeError(f"env_config must be a dict, got {type(recorded_config).__name__}")
            recorded_hash = payload.get("env_config_hash")
            _check_sizes(state_dim, action_dim, hidden, state_dicts)  # before any net is allocated
            nets = [DynamicsMLP(state_dim, action_dim, angle_dims, hidden, periodic) for _ in state_dicts]
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: incomplete model file ({err})") from err
        if env_id is not None and env_id != model_env:
            raise ValueError(f"{path}: model was trained on {model_env!r}, not {env_id!r}")
        if config_fingerprint(model_env) is not None:  # a SafeNav env: its dimensions must be the model's
            try:
                spec = env_spec(model_env, recorded_config)
            except ValueError as err:
                raise ValueError(f"{path}: its env configuration does not build {model_env} ({err})") from err
            geometry = spec.geometry
            if state_dim != geometry.dim:
                raise ValueError(f"{path}: state_dim {state_dim} but {model_env} has {geometry.dim} states")
            if action_dim != spec.action_dim:
                want = spec.action_dim
                raise ValueError(f"{path}: action_dim {action_dim} but {model_env} has {want} actions")
            if not math.isclose(dt, geometry.dt):
                raise ValueError(f"{path}: dt {dt} but {model_env} has dt {geometry.dt}")
            if periodic != tuple(geometry.periodic_dims):
                raise ValueError(
                    f"{path}: periodic state dims {list(periodic)} but {model_env} has "
                    f"{list(geometry.periodic_dims)} (a file of before periodic states?)"
                )
        for net, state_dict in zip(nets, state_dicts, strict=True):
            try:
                net.load_state_dict(state_dict, strict=True)
            except (RuntimeError, TypeError, AttributeError) as err:
                raise ValueError(f"{path}: weights do not match the declared dimensions ({err})") from err
            if not all(torch.isfinite(t).all() for t in net.state_dict().values()):
                raise ValueError(f"{path}: weights contain NaN or Inf")
        try:
            model = cls(
                nets, model_env, dt, payload.get("info") or {}, sigma_floor=floor, env_config=recorded_config
            )
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from err
        if isinstance(recorded_hash, str):  # the fingerprint it was saved with identifies it
            if model.env_config_hash is not None and recorded_config is not None \
                    and model.env_config_hash != recorded_hash:
                raise ValueError(f"{path}: its env configuration does not match the fingerprint recorded "
                                 f"with it ({model.env_config_hash} != {recorded_hash}): the file was edited;"
                                 " retrain the model (safe-nav train-model)")
            model.env_config_hash = recorded_hash
        if env_config is not None:
            model.check_env(env_config, what=f"model {path}")
        return model


def _plain(obj: Any) -> Any:
    """Only what ``torch.load(weights_only=True)`` accepts: dicts, lists, str, int, float, bool, None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if obj is None or isinstance(obj, (str, int, float, bool)):
        return obj
    return str(obj)


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seeded train/validation split of ``range(n)``; at least one sample on each side."""
    if n < 2:
        raise ValueError(f"need at least 2 transitions to split, got {n}")
    perm = np.random.default_rng(seed).permutation(n)
    n_val = min(max(1, int(round(val_fraction * n))), n - 1)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def _member_seed(seed: int, k: int) -> int:
    """Seed of ensemble member ``k``: ``seed`` itself for member 0, an independent stream for the others."""
    return seed if k == 0 else int(np.random.SeedSequence([seed, k]).generate_state(1)[0])


def _fit_member(
    net: DynamicsMLP,
    train: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    val: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    config: ModelConfig,
    seed: int,
    progress: bool,
    desc: str,
) -> tuple[int, int]:
    """Train one member in place (best validation weights kept); returns (epochs run, best epoch)."""
    s_tr, a_tr, y_tr = train
    s_va, a_va, y_va = val
    if config.optimizer not in ("adam", "lbfgs"):
        raise ValueError(f"optimizer must be 'adam' or 'lbfgs', got {config.optimizer!r}")
    use_lbfgs = config.optimizer == "lbfgs"
    if use_lbfgs:
        optim: torch.optim.Optimizer = torch.optim.LBFGS(
            net.parameters(),
            lr=1.0,
            max_iter=config.lbfgs_iter,
            history_size=50,
            line_search_fn="strong_wolfe",
        )
    else:
        optim = torch.optim.Adam(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    gamma = (config.lr_final / config.lr) ** (1.0 / max(1, config.epochs))
    sched = torch.optim.lr_scheduler.ExponentialLR(optim, gamma=1.0 if use_lbfgs else gamma)
    gen = torch.Generator().manual_seed(seed)
    n_tr = len(s_tr)
    batch = n_tr if (config.batch_size is None or use_lbfgs) else min(config.batch_size, n_tr)
    best_val, best_epoch, best_state = math.inf, -1, None
    epochs_run = 0
    bar = progress_bar(config.epochs, desc, "epoch", enabled=progress, leave=False)
    patience = config.lbfgs_patience if use_lbfgs else config.patience

    def full_batch_loss() -> torch.Tensor:
        optim.zero_grad(set_to_none=True)
        loss = ((net.forward_normalised(s_tr, a_tr) - y_tr) ** 2).mean()
        if config.weight_decay and use_lbfgs:
            loss = loss + config.weight_decay * sum((p**2).sum() for p in net.parameters())
        loss.backward()
        return loss

    for epoch in range(config.epochs):
        net.train()
        if use_lbfgs:
            optim.step(full_batch_loss)  # type: ignore[arg-type]
        else:
            order = torch.randperm(n_tr, generator=gen) if batch < n_tr else None
            for lo in range(0, n_tr, batch):
                idx = order[lo : lo + batch] if order is not None else slice(None)
                loss = ((net.forward_normalised(s_tr[idx], a_tr[idx]) - y_tr[idx]) ** 2).mean()
                optim.zero_grad(set_to_none=True)
                loss.backward()
                optim.step()
        sched.step()
        epochs_run = epoch + 1
        net.eval()
        with torch.no_grad():
            val_loss = float(((net.forward_normalised(s_va, a_va) - y_va) ** 2).mean())
        if val_loss < best_val * (1.0 - config.min_delta):
            best_val, best_epoch = val_loss, epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        if bar is not None:
            bar.update(1)
            if epoch % 50 == 0:
                bar.set_postfix(val=f"{val_loss:.2e}")
        if not math.isfinite(val_loss) or epoch - best_epoch >= patience:
            break
    if bar is not None:
        bar.close()
    assert best_state is not None
    net.load_state_dict(best_state)
    net.eval()
    return epochs_run, best_epoch


def train_model(
    data: TransitionData,
    config: ModelConfig | None = None,
    seed: int = 0,
    progress: bool = False,
    dt: float | None = None,
) -> tuple[LearnedModel, TrainReport]:
    """Fit a ``DynamicsMLP`` (or ``config.ensemble`` of them) to ``data``; deterministic given ``seed``.

    Member ``k`` of an ensemble starts from its own seed (member 0 from ``seed``, so E = 1 is the single
    model of before) and, with ``config.bootstrap``, trains on a bootstrap resample of the training split
    (``n_train`` draws with replacement, seeded). ``TrainReport.epochs_run`` / ``best_epoch`` are sums over
    the members; the validation numbers are those of the mean.
    """
    config = config or ModelConfig()
    if config.ensemble < 1:
        raise ValueError(f"ensemble must be >= 1, got {config.ensemble}")
    if not config.sigma_floor > 0:
        raise ValueError(f"sigma_floor must be > 0, got {config.sigma_floor}")
    start, cpu_start = time.perf_counter(), time.process_time()
    spec = env_spec(data.env_id, data.env_config) if config_fingerprint(data.env_id) is not None else None
    if dt is None:
        if spec is None:
            raise ValueError(f"unknown env {data.env_id!r}: pass dt explicitly")
        dt = spec.geometry.dt
    angle_dims = config.angle_dims
    if angle_dims is None:
        angle_dims = spec.angle_action_dims if spec is not None else ()
    periodic = config.periodic_state_dims
    if periodic is None:
        periodic = tuple(spec.geometry.periodic_dims) if spec is not None else ()
    train_idx, val_idx = split_indices(len(data), config.val_fraction, seed)

    s = torch.as_tensor(data.states, dtype=torch.float32)
    a = torch.as_tensor(data.actions, dtype=torch.float32)
    ds = torch.as_tensor(data.deltas, dtype=torch.float32)
    ti, vi = torch.as_tensor(train_idx), torch.as_tensor(val_idx)
    if config.optimizer not in ("adam", "lbfgs"):
        raise ValueError(f"optimizer must be 'adam' or 'lbfgs', got {config.optimizer!r}")
    members: list[DynamicsMLP] = []
    for k in range(config.ensemble):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(_member_seed(seed, k))
            net = DynamicsMLP(data.state_dim, data.action_dim, angle_dims, config.hidden, periodic)
        with torch.no_grad():  # the same normalisation for every member: that of the training split
            net.set_normalisation(net.features(s[ti], a[ti]), ds[ti], config.out_margin)
        members.append(net)
    target = (ds / members[0].out_scale).clamp(-1.0, 1.0)
    epochs_run = best_epoch = 0
    n_tr = len(train_idx)
    for k, net in enumerate(members):
        rows, cfg = ti, config
        if config.ensemble > 1:
            if config.bootstrap:  # n_train draws with replacement from the training split
                draw = np.random.default_rng(np.random.SeedSequence([seed, k, 1])).integers(0, n_tr, n_tr)
                rows = ti[torch.as_tensor(draw)]
            if config.member_epochs is not None:
                cfg = replace(config, epochs=min(config.epochs, config.member_epochs))
        desc = "train model" if config.ensemble == 1 else f"train member {k + 1}/{config.ensemble}"
        train = (s[rows], a[rows], target[rows])
        val = (s[vi], a[vi], target[vi])
        run, best = _fit_member(net, train, val, cfg, _member_seed(seed, k), progress, desc)
        epochs_run, best_epoch = epochs_run + run, best_epoch + best + 1

    info = {"seed": seed, "n_samples": len(data), "config": asdict(config), "ensemble": config.ensemble}
    model = LearnedModel(members, data.env_id, dt, info=info, env_config=data.env_config)
    pred_tr = model.predict(data.states[train_idx], data.actions[train_idx])
    res_tr = pred_tr - data.deltas[train_idx]
    # σ floor: a share of the training residual std (not the validation split's, which may calibrate)
    tr_std = res_tr.std(axis=0, ddof=1) if len(res_tr) > 1 else np.abs(res_tr).max(axis=0)
    model.sigma_floor = np.maximum(config.sigma_floor * tr_std, 1e-9 * model.members[0].out_scale.numpy())
    pred_va, sigma_va = model.predict_with_sigma(data.states[val_idx], data.actions[val_idx])
    residuals = pred_va - data.deltas[val_idx]
    member_mse: tuple[float, ...] = ()
    if config.ensemble > 1:
        each = model.predict_members(data.states[val_idx], data.actions[val_idx]) - data.deltas[val_idx]
        member_mse = tuple(float(x) for x in np.mean(np.sum(each**2, axis=2), axis=1))
    report = TrainReport(
        n_train=len(train_idx),
        n_val=len(val_idx),
        epochs_run=epochs_run,
        best_epoch=best_epoch,
        train_mse=float(np.mean(np.sum(res_tr**2, axis=1))),
        val_mse=float(np.mean(np.sum(residuals**2, axis=1))),
        val_std=tuple(float(x) for x in residuals.std(axis=0, ddof=1 if len(residuals) > 1 else 0)),
        val_max_abs=tuple(float(x) for x in np.abs(residuals).max(axis=0)),
        seconds=time.perf_counter() - start,
        cpu_seconds=time.process_time() - cpu_start,
        val_residuals=residuals,
        val_indices=val_idx,
        ensemble=config.ensemble,
        member_val_mse=member_mse,
        sigma_floor=tuple(float(x) for x in model.sigma_floor),
        val_sigma=sigma_va,
    )
    model.info["train_report"] = report.summary()
    return model, report
