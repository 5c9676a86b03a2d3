"""The learnt dynamics model f̂θ(s, a) = Δŝ (paper §3.1), its training, saving and loading.

Network (``DynamicsMLP``):

- features: the state, the non-angle actions, and ``(cos ψ, sin ψ)`` for every angle action (heading ψ,
  pitch φ; see ``training.envs.ANGLE_ACTION_DIMS``). The true step moves by about ``v·(cos ψ, sin ψ)·Δt``;
  an angle fed raw puts ψ = -π and ψ = π at opposite ends of the input range and the fit is much worse.
- every feature is normalised by the training set's mean and std (stored as buffers, saved with the
  weights), then ``tanh`` hidden layers, and a bounded output ``Δŝ = c · tanh(z)`` per state dimension,
  with ``c = out_margin · max|Δs|`` on the training data (Assumption 1 of the paper: Lipschitz and bounded).

Training (``train_model``): an 80/20 seeded train/validation split; Adam on the mean squared error (of
``Δs / c`` per dimension, so that every dimension counts alike); early stopping on the validation loss,
keeping the best weights. The validation residuals ``Δŝ - Δs`` are returned for the error bound.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from training.data import TransitionData
from training.envs import KNOWN_ACTION_DIMS, KNOWN_GEOMETRIES, angle_dims_for
from training.io import atomic_write

MODEL_FORMAT = "safe-nav-dynamics-model"
MODEL_VERSION = 1
_PREDICT_CHUNK = 65536


class DynamicsMLP(nn.Module):
    """``(s, a) -> Δŝ``: features, normalisation, tanh hidden layers, ``c·tanh`` output."""

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        angle_dims: tuple[int, ...] = (),
        hidden: tuple[int, ...] = (64, 64),
    ) -> None:
        super().__init__()
        if any(not 0 <= i < action_dim for i in angle_dims):
            raise ValueError(f"angle_dims {angle_dims} out of range for action_dim {action_dim}")
        self.state_dim = int(state_dim)
        self.action_dim = int(action_dim)
        self.angle_dims = tuple(int(i) for i in angle_dims)
        self.hidden = tuple(int(h) for h in hidden)
        self._plain_dims = [i for i in range(action_dim) if i not in self.angle_dims]
        n_features = state_dim + len(self._plain_dims) + 2 * len(self.angle_dims)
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
        """Raw (unnormalised) features: state, plain actions, (cos, sin) of each angle action."""
        parts = [states, actions[:, self._plain_dims]]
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


@dataclass(frozen=True)
class ModelConfig:
    """How the model is built and trained.

    ``angle_dims`` None: from the env id (``ANGLE_ACTION_DIMS``). ``batch_size`` None: full batch.
    ``patience``: epochs without a validation improvement (by a relative ``min_delta``) before stopping.
    ``optimizer``: "adam" (``lr`` decayed exponentially to ``lr_final`` over ``epochs``) or "lbfgs"
    (full batch, strong-Wolfe line search; one "epoch" is ``lbfgs_iter`` inner iterations, and
    ``lbfgs_patience`` replaces ``patience``): L-BFGS reaches a lower error on smooth small data sets in fewer
    seconds.
    """

    hidden: tuple[int, ...] = (64, 64)
    angle_dims: tuple[int, ...] | None = None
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
    val_residuals: np.ndarray = field(repr=False)
    val_indices: np.ndarray = field(repr=False)

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("val_residuals")
        d.pop("val_indices")
        return d


class LearnedModel:
    """A trained ``DynamicsMLP`` with its env id and time step; a ``DynamicsModel`` for the verifier."""

    def __init__(self, net: DynamicsMLP, env_id: str, dt: float, info: dict[str, Any] | None = None) -> None:
        self.net = net.eval()
        self.env_id = str(env_id)
        self.dt = float(dt)
        self.info: dict[str, Any] = dict(info or {})

    @property
    def state_dim(self) -> int:
        return self.net.state_dim

    @property
    def action_dim(self) -> int:
        return self.net.action_dim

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

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Δŝ for a batch, ``(M, n)`` float64 (computed in float32, in chunks)."""
        s, a = self._check(states, actions)
        out = np.empty(s.shape, dtype=np.float64)
        with torch.no_grad():
            for lo in range(0, len(s), _PREDICT_CHUNK):
                hi = lo + _PREDICT_CHUNK
                out[lo:hi] = self.net(torch.from_numpy(s[lo:hi]), torch.from_numpy(a[lo:hi])).numpy()
        return out

    def predict_torch(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Δŝ as a torch tensor (differentiable; float32)."""
        return self.net(states.to(torch.float32), actions.to(torch.float32))

    def __call__(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return self.predict(states, actions)

    # ---------------------------------------------------------------- files
    def save(self, path: str | os.PathLike[str]) -> Path:
        payload = {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "env_id": self.env_id,
            "dt": self.dt,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "angle_dims": list(self.net.angle_dims),
            "hidden": list(self.net.hidden),
            "info": _plain(self.info),
            "state_dict": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
        }
        return atomic_write(path, lambda tmp: torch.save(payload, tmp))

    @classmethod
    def load(cls, path: str | os.PathLike[str], env_id: str | None = None) -> LearnedModel:
        """Load a model saved by ``save``; ``env_id`` given: it must be the model's env.

        Raises FileNotFoundError for a missing file and ValueError for a corrupt file, another format,
        another env, or dimensions that do not match the env or the weights.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"model file not found: {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # corrupt zip, pickle refused by weights_only, truncated file ...
            raise ValueError(
                f"{path}: not a readable SafeNav model file ({type(err).__name__}: {err})"
            ) from err
        if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
            raise ValueError(f"{path}: not a SafeNav dynamics model (format tag missing or wrong)")
        if payload.get("version") != MODEL_VERSION:
            raise ValueError(
                f"{path}: model format version {payload.get('version')}, expected {MODEL_VERSION}"
            )
        try:
            model_env = str(payload["env_id"])
            state_dim, action_dim = int(payload["state_dim"]), int(payload["action_dim"])
            dt = float(payload["dt"])
            net = DynamicsMLP(state_dim, action_dim, tuple(payload["angle_dims"]), tuple(payload["hidden"]))
            state_dict = payload["state_dict"]
        except (KeyError, TypeError, ValueError) as err:
            raise ValueError(f"{path}: incomplete model file ({err})") from err
        if env_id is not None and env_id != model_env:
            raise ValueError(f"{path}: model was trained on {model_env!r}, not {env_id!r}")
        geometry = KNOWN_GEOMETRIES.get(model_env)
        if geometry is not None:
            if state_dim != geometry.dim:
                raise ValueError(f"{path}: state_dim {state_dim} but {model_env} has {geometry.dim} states")
            want = KNOWN_ACTION_DIMS.get(model_env, action_dim)
            if action_dim != want:
                raise ValueError(f"{path}: action_dim {action_dim} but {model_env} has {want} actions")
            if not math.isclose(dt, geometry.dt):
                raise ValueError(f"{path}: dt {dt} but {model_env} has dt {geometry.dt}")
        try:
            net.load_state_dict(state_dict, strict=True)
        except (RuntimeError, TypeError, AttributeError) as err:
            raise ValueError(f"{path}: weights do not match the declared dimensions ({err})") from err
        if not all(torch.isfinite(t).all() for t in net.state_dict().values()):
            raise ValueError(f"{path}: weights contain NaN or Inf")
        return cls(net, model_env, dt, info=payload.get("info") or {})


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


def train_model(
    data: TransitionData,
    config: ModelConfig | None = None,
    seed: int = 0,
    progress: bool = False,
    dt: float | None = None,
) -> tuple[LearnedModel, TrainReport]:
    """Fit a ``DynamicsMLP`` to ``data`` (see the module docstring); deterministic given ``seed``."""
    config = config or ModelConfig()
    start = time.perf_counter()
    if dt is None:
        geometry = KNOWN_GEOMETRIES.get(data.env_id)
        if geometry is None:
            raise ValueError(f"unknown env {data.env_id!r}: pass dt explicitly")
        dt = geometry.dt
    angle_dims = config.angle_dims if config.angle_dims is not None else angle_dims_for(data.env_id)
    train_idx, val_idx = split_indices(len(data), config.val_fraction, seed)

    s = torch.as_tensor(data.states, dtype=torch.float32)
    a = torch.as_tensor(data.actions, dtype=torch.float32)
    ds = torch.as_tensor(data.deltas, dtype=torch.float32)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = DynamicsMLP(data.state_dim, data.action_dim, angle_dims, config.hidden)
    ti, vi = torch.as_tensor(train_idx), torch.as_tensor(val_idx)
    with torch.no_grad():
        net.set_normalisation(net.features(s[ti], a[ti]), ds[ti], config.out_margin)
    scale = net.out_scale
    target = (ds / scale).clamp(-1.0, 1.0)
    s_tr, a_tr, y_tr = s[ti], a[ti], target[ti]
    s_va, a_va, y_va = s[vi], a[vi], target[vi]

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
    n_tr = len(train_idx)
    batch = n_tr if (config.batch_size is None or use_lbfgs) else min(config.batch_size, n_tr)
    best_val, best_epoch, best_state = math.inf, -1, None
    epochs_run = 0
    bar = _progress(config.epochs, progress, "train model")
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
            val = float(((net.forward_normalised(s_va, a_va) - y_va) ** 2).mean())
        if val < best_val * (1.0 - config.min_delta):
            best_val, best_epoch = val, epoch
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        if bar is not None:
            bar.update(1)
            if epoch % 50 == 0:
                bar.set_postfix(val=f"{val:.2e}")
        if not math.isfinite(val) or epoch - best_epoch >= patience:
            break
    if bar is not None:
        bar.close()
    assert best_state is not None
    net.load_state_dict(best_state)
    net.eval()
    model = LearnedModel(
        net, data.env_id, dt, info={"seed": seed, "n_samples": len(data), "config": asdict(config)}
    )
    pred_tr = model.predict(data.states[train_idx], data.actions[train_idx])
    pred_va = model.predict(data.states[val_idx], data.actions[val_idx])
    residuals = pred_va - data.deltas[val_idx]
    report = TrainReport(
        n_train=len(train_idx),
        n_val=len(val_idx),
        epochs_run=epochs_run,
        best_epoch=best_epoch + 1,
        train_mse=float(np.mean(np.sum((pred_tr - data.deltas[train_idx]) ** 2, axis=1))),
        val_mse=float(np.mean(np.sum(residuals**2, axis=1))),
        val_std=tuple(float(x) for x in residuals.std(axis=0, ddof=1 if len(residuals) > 1 else 0)),
        val_max_abs=tuple(float(x) for x in np.abs(residuals).max(axis=0)),
        seconds=time.perf_counter() - start,
        val_residuals=residuals,
        val_indices=val_idx,
    )
    model.info["train_report"] = report.summary()
    return model, report


def _progress(total: int, enabled: bool, desc: str):  # noqa: ANN202 (tqdm's type is private)
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="epoch", leave=False)
