"""The modeling-error bound d per state dimension (paper §3.1), from validation residuals.

Residuals ``r = Δŝ - Δs`` of the learnt model on the held-out validation set give the box
``D = {e : |e_i| <= d_i}`` of the augmented dynamics ``f̂θ(s, a) + e``. Two bounds:

- ``three_sigma``: ``d_i = 3 · std(r_i)`` (sample std, ddof=1), the paper's choice (its Table 1 lists the
  std). It has no coverage guarantee; it assumes zero-mean, roughly Gaussian residuals.
- ``conformal``: split conformal, per dimension the ``k``-th smallest ``|r_i|`` with
  ``k = ceil((n + 1)(1 - alpha / n_dims))`` (Bonferroni over the ``n_dims`` dimensions). If the validation
  transitions and a fresh one are exchangeable, the fresh residual lies in the box with probability
  ``>= 1 - alpha`` (each dimension ``>= 1 - alpha / n_dims``). Needs ``k <= n`` (e.g. n >= 39 for
  alpha = 0.05 and two dimensions), else ``ValueError``.

Both go into one JSON file (``error_bound.json``); ``load(path, kind)`` picks one, default 3 sigma.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from training.io import atomic_write_json

KINDS = ("3sigma", "conformal")
BOUND_FORMAT = "safe-nav-error-bound"


@dataclass(frozen=True)
class ErrorBound:
    """A per-dimension bound ``d`` on the modeling error, with the statistics it came from."""

    kind: str
    d: tuple[float, ...]
    n: int
    alpha: float | None
    std: tuple[float, ...]
    mean: tuple[float, ...]
    max_abs: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if not all(math.isfinite(x) and x >= 0 for x in self.d):
            raise ValueError(f"bound must be finite and >= 0, got {self.d}")

    @property
    def array(self) -> np.ndarray:
        return np.asarray(self.d, dtype=np.float64)

    @property
    def dim(self) -> int:
        return len(self.d)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ErrorBound:
        return cls(
            kind=str(d["kind"]),
            d=tuple(float(x) for x in d["d"]),
            n=int(d["n"]),
            alpha=None if d.get("alpha") is None else float(d["alpha"]),
            std=tuple(float(x) for x in d["std"]),
            mean=tuple(float(x) for x in d["mean"]),
            max_abs=tuple(float(x) for x in d["max_abs"]),
        )


def _check(residuals: np.ndarray) -> np.ndarray:
    r = np.asarray(residuals, dtype=np.float64)
    if r.ndim == 1:
        r = r[:, None]
    if r.ndim != 2 or len(r) < 2:
        raise ValueError(f"residuals must be (n, dims) with n >= 2, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("residuals contain NaN or Inf")
    return r


def _stats(r: np.ndarray) -> dict[str, Any]:
    return {
        "n": len(r),
        "std": tuple(float(x) for x in r.std(axis=0, ddof=1)),
        "mean": tuple(float(x) for x in r.mean(axis=0)),
        "max_abs": tuple(float(x) for x in np.abs(r).max(axis=0)),
    }


def three_sigma(residuals: np.ndarray) -> ErrorBound:
    """``d_i = 3 · std(r_i)`` (ddof=1), the paper's bound."""
    r = _check(residuals)
    stats = _stats(r)
    return ErrorBound(kind="3sigma", d=tuple(3.0 * s for s in stats["std"]), alpha=None, **stats)


def conformal_rank(n: int, alpha: float) -> int:
    """``ceil((n + 1)(1 - alpha))`` (1-based rank), robust to float round-off; ValueError if > n."""
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    k = math.ceil((n + 1) * (1.0 - alpha) - 1e-9)
    if k > n:
        need = math.ceil(1.0 / alpha - 1.0 - 1e-9)
        raise ValueError(
            f"split conformal at level alpha={alpha:g} needs at least {need} calibration residuals, got {n}"
        )
    return max(k, 1)


def conformal(residuals: np.ndarray, alpha: float = 0.05) -> ErrorBound:
    """Split-conformal box: per dimension the ``ceil((n+1)(1 - alpha/dims))``-th smallest ``|r_i|``."""
    r = _check(residuals)
    n, dims = r.shape
    k = conformal_rank(n, alpha / dims)
    d = np.sort(np.abs(r), axis=0)[k - 1]
    return ErrorBound(kind="conformal", d=tuple(float(x) for x in d), alpha=float(alpha), **_stats(r))


def compute_bounds(residuals: np.ndarray, alpha: float = 0.05) -> dict[str, ErrorBound]:
    """Both bounds; the conformal one is left out (with no error) only if n is too small for it."""
    out = {"3sigma": three_sigma(residuals)}
    try:
        out["conformal"] = conformal(residuals, alpha)
    except ValueError:
        pass
    return out


def save(
    path: str | os.PathLike[str],
    bounds: dict[str, ErrorBound] | list[ErrorBound],
    env_id: str | None = None,
    state_names: tuple[str, ...] | None = None,
) -> Path:
    """Write the bounds (keyed by kind) to one JSON file, atomically."""
    items = bounds.values() if isinstance(bounds, dict) else bounds
    payload = {
        "format": BOUND_FORMAT,
        "env_id": env_id,
        "state_names": list(state_names) if state_names else None,
        "default": "3sigma",
        "bounds": {b.kind: b.to_dict() for b in items},
    }
    return atomic_write_json(path, payload)


def load(path: str | os.PathLike[str], kind: str = "3sigma", env_id: str | None = None) -> ErrorBound:
    """Read one bound from a file written by ``save``; ValueError if absent, corrupt or of another env."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"error-bound file not found: {path}")
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(payload, dict) or payload.get("format") != BOUND_FORMAT:
        raise ValueError(f"{path}: not a SafeNav error-bound file")
    if env_id is not None and payload.get("env_id") not in (None, env_id):
        raise ValueError(f"{path}: bound of {payload.get('env_id')!r}, not {env_id!r}")
    bounds = payload.get("bounds", {})
    if kind not in bounds:
        raise ValueError(f"{path}: no {kind!r} bound in the file (has {sorted(bounds)})")
    try:
        return ErrorBound.from_dict(bounds[kind])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: corrupt {kind!r} bound ({err})") from err
