"""The modeling-error bound d (paper §3.1): constant boxes and a locally adaptive conformal bound.

Residuals ``r = Δŝ - Δs`` of the learnt model on calibration transitions give the box
``D(s, a) = {e : |e_i| <= d_i(s, a)}`` of the augmented dynamics ``f̂θ(s, a) + e``. Four kinds:

- ``3sigma``: ``d_i = 3 · std(r_i)`` (sample std, ddof=1), the paper's choice (its Table 1 lists the
  std). It has no coverage guarantee; it assumes zero-mean, roughly Gaussian residuals.
- ``conformal``: split conformal, per dimension the ``k``-th smallest ``|r_i|`` with
  ``k = ceil((n + 1)(1 - alpha / n_dims))`` (Bonferroni over the ``n_dims`` dimensions). If the calibration
  transitions and a fresh one are exchangeable, the fresh residual lies in the box with probability
  ``>= 1 - alpha`` (each dimension ``>= 1 - alpha / n_dims``). Needs ``k <= n`` (e.g. n >= 39 for
  alpha = 0.05 and two dimensions), else ``ValueError``.
- ``local`` (locally adaptive, normalised split conformal): with a scale ``σ(s, a) > 0`` per dimension
  (the ensemble spread plus a floor, ``LearnedModel.sigma``), each calibration transition j gets one score
  ``R_j = max_i |r_ji| / σ_i(s_j, a_j)``; ``q = R_(k)``, the ``k = ceil((n + 1)(1 - alpha))``-th smallest
  score, and ``d(s, a) = q · σ(s, a)``. Exchangeable calibration and fresh transitions give
  ``P(|r_i| <= q σ_i(s, a) for every i) >= 1 - alpha``: all dimensions at once, no Bonferroni.
- ``local_episode``: the same with one score per episode, ``R_e = max over its steps t of R_t``, and q the
  ``ceil((m + 1)(1 - alpha))``-th smallest of the m episode scores: for i.i.d. episodes
  ``P(every step of a fresh episode is covered) >= 1 - alpha``. The step-level kinds are exact for a
  fresh transition drawn like the calibration ones; steps of one episode are not independent, so for
  closed-loop data only this kind is a guarantee about whole trajectories.

``ErrorBound.at(states, actions) -> (M, n)`` gives ``d`` at each pair for every kind (the constant kinds
broadcast ``d``). A local bound needs its model to compute σ: the bound file names the model file (relative
to the bound file) and the model's ``weights_hash()``; ``load(path, kind, model=None)`` loads that file (or
checks the model passed) and refuses a model whose hash differs. For the local kinds ``.d`` is the
envelope ``max_j q · σ(s_j, a_j)`` over the calibration points: a constant box for consumers that need one,
with no guarantee of its own (prefer ``conformal`` for a constant bound with a guarantee).

The file also records the configuration hash of the env (``env_config_hash``, ``safe_nav_envs.config_hash``)
the model was made for; ``load(..., env_config=env)`` refuses a bound of another configuration (a file
without one, of before configurations, is one of the default configuration).

One JSON file holds all kinds of one calibration (``error_bound.json`` from the validation split,
``error_bound_<policy>.json`` from a policy's closed-loop transitions, see ``training.calibration``).
Every file is checked on reading for its internal consistency (``training.bound_checks``: a digest of its
content, dimensions, ranges, what each kind's formula implies), and a closed-loop file is the bound of one
policy only: ``load(..., policy_file=...)`` refuses it for a policy file of another SHA-256.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from safe_nav_core.conformal import TooFewScores, conformal_rank
from safe_nav_core.io import atomic_write_json
from safe_nav_core.limits import MAX_JSON_BYTES, regular_file
from training import bound_checks

DEFAULT_KIND = "3sigma"  # the paper's
TRAJECTORY_KIND = "trajectory"  # a bound on whole episodes (``training.trajectory_bound``)
BOUND_FORMAT = "safe-nav-error-bound"
BOUND_VERSION = 3  # 3: bounds_sha256; 2: local kinds, model_file / model_hash, coverage; 1 (no "version")
READ_VERSIONS = (1, 2, BOUND_VERSION)


class ScaledModel(Protocol):
    """What a local bound needs of its model: the uncertainty scale and an identity."""

    def sigma(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray: ...

    def weights_hash(self) -> str: ...


@dataclass(frozen=True)
class ErrorBound:
    """A bound on the modeling error with the statistics it came from.

    Attributes:
        kind: one of ``KINDS`` (the names of ``BOUND_KINDS``).
        d: per-dimension constant bound (for the local kinds: the envelope over the calibration points).
        n: calibration transitions (steps); ``n_episodes``: calibration episodes when known.
        alpha: the conformal level (None for 3sigma).
        std, mean, max_abs: of the calibration residuals per dimension.
        source: "validation" (the model's validation split), "closed-loop" (a policy in the real env).
        q: the conformal quantile of the normalised scores (local kinds only).
        model_hash: ``weights_hash()`` of the model the bound was calibrated with (None: not recorded).
        coverage: measured on held-out transitions (``coverage()``), None when not measured.
        model: the model that computes σ for ``at`` (local kinds; not saved, attached by ``load``).
    """

    kind: str
    d: tuple[float, ...]
    n: int
    alpha: float | None
    std: tuple[float, ...]
    mean: tuple[float, ...]
    max_abs: tuple[float, ...]
    source: str = "validation"
    q: float | None = None
    n_episodes: int | None = None
    model_hash: str | None = None
    coverage: dict[str, Any] | None = None
    model: Any = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if not all(math.isfinite(x) and x >= 0 for x in self.d):
            raise ValueError(f"bound must be finite and >= 0, got {self.d}")
        if self.is_local and (self.q is None or not (math.isfinite(self.q) and self.q >= 0)):
            raise ValueError(f"a {self.kind!r} bound needs a finite quantile q >= 0, got {self.q}")

    @property
    def is_local(self) -> bool:
        return BOUND_KINDS[self.kind].local

    @property
    def array(self) -> np.ndarray:
        return np.asarray(self.d, dtype=np.float64)

    @property
    def dim(self) -> int:
        return len(self.d)

    def at(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The bound ``d(s, a)`` at each pair, ``(M, n)``: ``q · σ(s, a)`` (local) or ``d`` broadcast."""
        s = np.asarray(states, dtype=np.float64)
        if s.ndim != 2 or s.shape[1] != self.dim:
            raise ValueError(f"states must have shape (M, {self.dim}), got {s.shape}")
        if not self.is_local:
            return np.broadcast_to(self.array, s.shape).copy()
        if self.model is None:
            raise ValueError(
                f"this {self.kind!r} bound has no model to compute sigma(s, a): load it with "
                "training.error_bound.load(path, kind, model=...) or call bound.with_model(model)"
            )
        assert self.q is not None
        return self.q * np.asarray(self.model.sigma(s, actions), dtype=np.float64)

    def with_model(self, model: ScaledModel) -> ErrorBound:
        """This bound bound to ``model`` (for ``at``); ValueError if the recorded model hash differs."""
        check_model(self.model_hash, model, what=f"{self.kind!r} bound")
        return replace(self, model=model)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name == "model":
                continue
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ErrorBound:
        def opt(key: str, kind: type) -> Any:
            return None if d.get(key) is None else kind(d[key])

        return cls(
            kind=str(d["kind"]),
            d=tuple(float(x) for x in d["d"]),
            n=int(d["n"]),
            alpha=opt("alpha", float),
            std=tuple(float(x) for x in d["std"]),
            mean=tuple(float(x) for x in d["mean"]),
            max_abs=tuple(float(x) for x in d["max_abs"]),
            source=str(d.get("source", "validation")),
            q=opt("q", float),
            n_episodes=opt("n_episodes", int),
            model_hash=opt("model_hash", str),
            coverage=None if d.get("coverage") is None else {str(k): v for k, v in d["coverage"].items()},
        )


def check_model(expected_hash: str | None, model: Any, what: str = "bound") -> None:
    """ValueError unless ``model.weights_hash()`` is ``expected_hash`` (no check when None)."""
    if expected_hash is None:
        return
    hasher = getattr(model, "weights_hash", None)
    if hasher is None:
        raise ValueError(
            f"the {what} was calibrated for model {expected_hash[:12]}...; {model!r} has no weights_hash()"
        )
    got = hasher()
    if got != expected_hash:
        raise ValueError(
            f"the {what} was calibrated for model {expected_hash[:12]}..., not for this model "
            f"({got[:12]}...): recalibrate it for this model (safe-nav train-model / safe-nav calibrate) "
            "or pass the model it names"
        )


# -------------------------------------------------------------------- computing bounds
def _check(residuals: np.ndarray) -> np.ndarray:
    r = np.asarray(residuals, dtype=np.float64)
    if r.ndim == 1:
        r = r[:, None]
    if r.ndim != 2 or len(r) < 2:
        raise ValueError(f"residuals must be (n, dims) with n >= 2, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("residuals contain NaN or Inf")
    return r


def _check_sigma(sigma: np.ndarray, r: np.ndarray) -> np.ndarray:
    s = np.asarray(sigma, dtype=np.float64)
    if s.shape != r.shape:
        raise ValueError(f"sigma must have the residuals' shape {r.shape}, got {s.shape}")
    if not np.all(np.isfinite(s) & (s > 0)):
        raise ValueError("sigma must be finite and > 0 everywhere (the model's sigma has a floor)")
    return s


def _stats(r: np.ndarray) -> dict[str, Any]:
    return {
        "n": len(r),
        "std": tuple(float(x) for x in r.std(axis=0, ddof=1)),
        "mean": tuple(float(x) for x in r.mean(axis=0)),
        "max_abs": tuple(float(x) for x in np.abs(r).max(axis=0)),
    }


def three_sigma(residuals: np.ndarray, source: str = "validation") -> ErrorBound:
    """``d_i = 3 · std(r_i)`` (ddof=1), the paper's bound."""
    r = _check(residuals)
    stats = _stats(r)
    d = tuple(3.0 * s for s in stats["std"])
    return ErrorBound(kind="3sigma", d=d, alpha=None, source=source, **stats)


def conformal_quantile(scores: np.ndarray, alpha: float) -> float:
    """The split-conformal quantile: the ``ceil((n + 1)(1 - alpha))``-th smallest of ``n`` scores."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    k = conformal_rank(len(s), alpha)
    return float(np.partition(s, k - 1)[k - 1])


def conformal(residuals: np.ndarray, alpha: float = 0.05, source: str = "validation") -> ErrorBound:
    """Split-conformal box: per dimension the ``ceil((n+1)(1 - alpha/dims))``-th smallest ``|r_i|``."""
    r = _check(residuals)
    n, dims = r.shape
    k = conformal_rank(n, alpha / dims)
    d = np.sort(np.abs(r), axis=0)[k - 1]
    return ErrorBound(
        kind="conformal", d=tuple(float(x) for x in d), alpha=float(alpha), source=source, **_stats(r)
    )


def normalised_scores(residuals: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``R_j = max_i |r_ji| / σ_ji``, one score per transition, ``(n,)``."""
    r = _check(residuals)
    return np.max(np.abs(r) / _check_sigma(sigma, r), axis=1)


def episode_scores(step_scores: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """The max of ``step_scores`` over each episode id (ids in any order), ``(number of episodes,)``."""
    ids = np.asarray(episodes).reshape(-1)
    scores = np.asarray(step_scores, dtype=np.float64).reshape(-1)
    if ids.shape != scores.shape:
        raise ValueError(f"episodes must give one id per step: {ids.shape} ids for {scores.shape} scores")
    _, inverse = np.unique(ids, return_inverse=True)
    out = np.full(inverse.max() + 1, -np.inf)
    np.maximum.at(out, inverse, scores)
    return out


def local(
    residuals: np.ndarray,
    sigma: np.ndarray,
    alpha: float = 0.05,
    episodes: np.ndarray | None = None,
    source: str = "validation",
    model_hash: str | None = None,
) -> ErrorBound:
    """Locally adaptive conformal bound ``d(s, a) = q · σ(s, a)`` (see the module docstring).

    ``residuals`` and ``sigma`` (the model's σ at the calibration pairs) are ``(n, dims)``. With
    ``episodes`` (one id per transition) the kind is ``local_episode``: q over the episodes' max scores.
    """
    r = _check(residuals)
    s = _check_sigma(sigma, r)
    scores = normalised_scores(r, s)
    n_episodes = None
    if episodes is not None:
        scores = episode_scores(scores, episodes)
        n_episodes = len(scores)
    try:
        q = conformal_quantile(scores, alpha)
    except TooFewScores as err:
        what = "episodes" if episodes is not None else "transitions"
        raise TooFewScores(f"{err} ({what}); collect more calibration {what} or raise alpha") from err
    envelope = q * s.max(axis=0)
    return ErrorBound(
        kind="local" if episodes is None else "local_episode",
        d=tuple(float(x) for x in envelope),
        alpha=float(alpha),
        source=source,
        q=q,
        n_episodes=n_episodes,
        model_hash=model_hash,
        **_stats(r),
    )


# -------------------------------------------------------------------- the kinds: one registry
@dataclass(frozen=True)
class Calibration:
    """What a kind is computed from: the residuals ``(n, dims)``, the model's σ at the calibration pairs
    (None: not known), the conformal level, one episode id per transition (None: not known), where the
    data came from ("validation", "closed-loop") and the model's ``weights_hash()``."""

    residuals: np.ndarray
    sigma: np.ndarray | None = None
    alpha: float = 0.05
    episodes: np.ndarray | None = None
    source: str = "validation"
    model_hash: str | None = None


@dataclass(frozen=True)
class BoundKind:
    """One kind of per-step bound: everything the package knows of it, in one place.

    Attributes:
        name: its name in files, on the command line and in ``ErrorBound.kind``.
        label: its name in tables (``safe-nav reproduce``'s Table 1 has a column per constant kind).
        local: ``d(s, a) = q · σ(s, a)`` (needs the model's σ); a constant box otherwise.
        per_episode: calibrated on whole episodes (needs episode ids; its file records ``n_episodes``).
        uses_alpha: has a conformal level ``alpha`` (its file must record it).
        compute: the bound of a :class:`Calibration`; ``TooFewScores`` when the data are too few for alpha.
        formula: what its formula implies about a file's numbers (``training.bound_checks.Entry``);
            ValueError naming the contradiction.
    """

    name: str
    label: str
    local: bool
    per_episode: bool
    uses_alpha: bool
    compute: Callable[[Calibration], ErrorBound]
    formula: Callable[[bound_checks.Entry], None]


def _three_sigma_formula(e: bound_checks.Entry) -> None:
    if not all(bound_checks.close(x, 3.0 * s) for x, s in zip(e.d, e.std, strict=True)):
        raise ValueError(f"d {e.d} is not 3 std {[3 * s for s in e.std]}")


def _conformal_formula(e: bound_checks.Entry) -> None:
    if any(x > a and not bound_checks.close(x, a) for x, a in zip(e.d, e.max_abs, strict=True)):
        raise ValueError(f"d {e.d} exceeds the largest residual max_abs {e.max_abs}")
    bound_checks.enough_scores(e.n, (e.alpha or 0.0) / len(e.d), "transitions")


def _local_formula(e: bound_checks.Entry) -> None:
    bound_checks.check_quantile(e.q)
    bound_checks.enough_scores(e.n, e.alpha, "transitions")


def _local_episode_formula(e: bound_checks.Entry) -> None:
    bound_checks.check_quantile(e.q)
    bound_checks.enough_scores(e.n_episodes, e.alpha, "episodes")


def _sigma_of(c: Calibration, kind: str) -> np.ndarray:
    if c.sigma is None:
        raise ValueError(f"the {kind!r} bound needs the model's sigma at the calibration pairs")
    return c.sigma


def _episodes_of(c: Calibration, kind: str) -> np.ndarray:
    if c.episodes is None:
        raise ValueError(f"the {kind!r} bound needs the episode of every calibration transition")
    return c.episodes


# The per-step kinds, in the order files, tables and the CLI list them. A new kind is one entry here
# (with its function and its formula check above); everything else reads this registry.
BOUND_KINDS: dict[str, BoundKind] = {k.name: k for k in (
    BoundKind("3sigma", "3 sigma", local=False, per_episode=False, uses_alpha=False,
              compute=lambda c: replace(three_sigma(c.residuals, c.source), model_hash=c.model_hash),
              formula=_three_sigma_formula),
    BoundKind("conformal", "conformal", local=False, per_episode=False, uses_alpha=True,
              compute=lambda c: replace(conformal(c.residuals, c.alpha, c.source), model_hash=c.model_hash),
              formula=_conformal_formula),
    BoundKind("local", "local", local=True, per_episode=False, uses_alpha=True,
              compute=lambda c: local(c.residuals, _sigma_of(c, "local"), c.alpha, None, c.source,
                                      c.model_hash),
              formula=_local_formula),
    BoundKind("local_episode", "local per episode", local=True, per_episode=True, uses_alpha=True,
              compute=lambda c: local(c.residuals, _sigma_of(c, "local_episode"), c.alpha,
                                      _episodes_of(c, "local_episode"), c.source, c.model_hash),
              formula=_local_episode_formula),
)}
KINDS = tuple(BOUND_KINDS)  # the per-step kinds: a box D(s, a) on every step's error
CONSTANT_KINDS = tuple(k.name for k in BOUND_KINDS.values() if not k.local)
LOCAL_KINDS = tuple(k.name for k in BOUND_KINDS.values() if k.local)
FILE_KINDS = KINDS + (TRAJECTORY_KIND,)  # what a bound file may hold


def compute_bounds(
    residuals: np.ndarray,
    alpha: float = 0.05,
    sigma: np.ndarray | None = None,
    episodes: np.ndarray | None = None,
    source: str = "validation",
    model_hash: str | None = None,
    *,
    every_kind: bool = False,
) -> dict[str, ErrorBound]:
    """Every kind of ``BOUND_KINDS`` the data allow: a local kind needs ``sigma``, a per-episode kind
    ``episodes`` too, and a kind with too few scores for ``alpha`` is left out, with no error.
    ``every_kind``: every kind or a ValueError (what is missing, or too few scores for which kind)."""
    data = Calibration(np.asarray(residuals), sigma, alpha, episodes, source, model_hash)
    out: dict[str, ErrorBound] = {}
    for kind in BOUND_KINDS.values():
        if not every_kind and ((kind.local and sigma is None) or (kind.per_episode and episodes is None)):
            continue
        try:
            out[kind.name] = kind.compute(data)
        except TooFewScores:
            if every_kind:
                raise
    return out


def coverage(
    bound_values: np.ndarray, residuals: np.ndarray, episodes: np.ndarray | None = None
) -> dict[str, Any]:
    """How a bound covers held-out residuals: ``bound_values`` is ``d`` at each held-out pair (``.at``).

    Returns ``steps`` (count), ``step_coverage`` (share of transitions with ``|r_i| <= d_i`` for every i),
    ``max_ratio`` (the largest ``|r_i| / d_i``: > 1 where a step is not covered), ``mean_d`` (per dimension
    the mean of d over the pairs: how tight the bound is there), and with ``episodes``
    ``episodes`` (count) and ``episode_coverage`` (share of episodes with every step covered).
    """
    r = _check(residuals)
    d = np.asarray(bound_values, dtype=np.float64)
    if d.shape != r.shape:
        raise ValueError(f"bound values must have the residuals' shape {r.shape}, got {d.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(np.abs(r) == 0, 0.0, np.abs(r) / d).max(axis=1)
    ok = ratio <= 1.0
    out: dict[str, Any] = {
        "steps": int(len(r)),
        "step_coverage": float(ok.mean()),
        "max_ratio": float(ratio.max()),
        "mean_d": [float(x) for x in d.mean(axis=0)],
    }
    if episodes is not None:
        worst = episode_scores(ratio, episodes)
        out |= {"episodes": int(len(worst)), "episode_coverage": float(np.mean(worst <= 1.0))}
    return out


# -------------------------------------------------------------------- files
def policy_key(policy_path: str | os.PathLike[str]) -> str:
    """The policy file's full name, less SB3's own ``.zip`` (``policy_ep600.zip`` -> ``policy_ep600``,
    ``policy_ep600.onnx`` -> ``policy_ep600.onnx``): two policy files of one folder never share a key."""
    name = Path(policy_path).name
    return name[: -len(".zip")] if name.endswith(".zip") and len(name) > len(".zip") else name


def policy_bound_name(policy_path: str | os.PathLike[str]) -> str:
    """The closed-loop bound file of a policy in its run folder: ``error_bound_<policy_key>.json``."""
    return f"error_bound_{policy_key(policy_path)}.json"


def closed_loop_path(run: str | os.PathLike[str], policy_path: str | os.PathLike[str]) -> Path:
    """Where the closed-loop bound of ``policy_path`` lives in the run folder ``run``, the one rule of
    ``safe-nav calibrate`` and ``safe-nav verify``: ``error_bound_<policy_key>.json`` for a policy file of
    the folder, ``error_bound_<policy_key>_<sha256[:8]>.json`` for one from elsewhere (so that it never
    replaces the bound of the folder's policy of the same name)."""
    from safe_nav_core.io import file_sha256

    run, policy = Path(run), Path(policy_path)
    path = run / policy_bound_name(policy)
    if policy.is_file() and policy.resolve().parent != run.resolve():
        path = path.with_name(f"{path.stem}_{file_sha256(policy)[:8]}.json")
    return path


def path_for(run: str | os.PathLike[str], policy_path: str | os.PathLike[str] | None = None) -> Path:
    """The bound file to verify a policy with: its closed-loop file (``closed_loop_path``, from
    ``safe-nav calibrate``) when it exists, else ``run/error_bound.json`` (the validation split)."""
    run = Path(run)
    if policy_path is not None:
        closed_loop = closed_loop_path(run, policy_path)
        if closed_loop.is_file():
            return closed_loop
    return run / "error_bound.json"


def save(
    path: str | os.PathLike[str],
    bounds: dict[str, ErrorBound] | list[ErrorBound],
    env_id: str | None = None,
    state_names: tuple[str, ...] | None = None,
    model_file: str | None = None,
    model_hash: str | None = None,
    extra: dict[str, Any] | None = None,
    env_config_hash: str | None = None,
) -> Path:
    """Write the bounds (keyed by kind) to one JSON file, atomically.

    ``model_file``: the model's file name relative to the bound file's folder (``load`` of a local kind
    reads it); ``model_hash``: its ``weights_hash()``; ``extra``: further JSON-able facts (calibration
    source, policy, seeds, coverage of other bounds ...) stored under their keys; ``env_config_hash``:
    the fingerprint of the env configuration (``LearnedModel.env_config_hash``).
    """
    items = list(bounds.values() if isinstance(bounds, dict) else bounds)
    payload: dict[str, Any] = {
        "format": BOUND_FORMAT,
        "version": BOUND_VERSION,
        "env_id": env_id,
        "state_names": list(state_names) if state_names else None,
        "default": DEFAULT_KIND,
        "source": items[0].source if items else None,
        "model_file": model_file,
        "model_hash": model_hash,
        "env_config_hash": env_config_hash,
    }
    payload |= dict(extra or {})
    payload["bounds"] = {b.kind: b.to_dict() for b in items}
    payload = json.loads(json.dumps(payload))  # the digest is of what a reader gets back
    payload[bound_checks.DIGEST_KEY] = bound_checks.payload_digest(payload)
    return atomic_write_json(path, payload)


def read_file(
    path: str | os.PathLike[str], env_id: str | None = None, env_config: Any = None
) -> dict[str, Any]:
    """The raw JSON of a bound file, checked for format and env (and, with ``env_config``: an env, an
    ``EnvSpec`` or a configuration dict, for the env configuration) and for its internal consistency
    (``training.bound_checks``; the state dimension is the env's when ``env_config`` has a geometry)."""
    path = Path(path)
    if not regular_file(path, "error-bound file", MAX_JSON_BYTES):
        raise FileNotFoundError(f"error-bound file not found: {path}")
    payload = read_json(path, "error-bound file")
    if not isinstance(payload, dict) or payload.get("format") != BOUND_FORMAT:
        raise ValueError(f"{path}: not a SafeNav error-bound file")
    if payload.get("version", 1) not in READ_VERSIONS:
        version = payload.get("version")
        raise ValueError(f"{path}: error-bound file version {version}, expected {BOUND_VERSION}")
    bound_checks.check_digest(payload, path)
    bound_checks.check_bounds(payload, path, _state_dim(env_config), BOUND_KINDS, skip=(TRAJECTORY_KIND,))
    if env_id is not None and payload.get("env_id") not in (None, env_id):
        raise ValueError(f"{path}: bound of {payload.get('env_id')!r}, not {env_id!r}")
    if env_config is not None:
        from training.envs import check_config_hash, config_fingerprint, config_of

        file_env = payload.get("env_id") or env_id
        if file_env is not None:
            recorded = payload.get("env_config_hash") or config_fingerprint(str(file_env))
            expected = config_fingerprint(str(file_env), config_of(env_config))
            check_config_hash(recorded, expected, f"error bound {path}")
    return payload


def read_json(path: Path, what: str) -> Any:
    """A JSON file's content; ValueError naming the file when it is not JSON or nested too deeply."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from err
    except RecursionError:
        raise ValueError(f"{path}: the {what} is nested too deeply to be read (JSON arrays or objects "
                         "inside each other thousands of levels deep): not a SafeNav file") from None


def _state_dim(env_config: Any) -> int | None:
    """The state dimension of an env or ``EnvSpec`` (None for a configuration dict or nothing)."""
    unwrapped = getattr(env_config, "unwrapped", env_config)
    geometry = getattr(unwrapped, "geometry", None)
    return None if geometry is None else int(geometry.dim)


def load(
    path: str | os.PathLike[str],
    kind: str = DEFAULT_KIND,
    env_id: str | None = None,
    model: ScaledModel | None = None,
    env_config: Any = None,
    policy_file: str | os.PathLike[str] | None = None,
    policy_fingerprint: str | None = None,
) -> ErrorBound:
    """Read one bound from a file written by ``save``; ValueError if absent, corrupt or of another env
    (or, with ``env_config``: an env, an ``EnvSpec`` or a configuration dict, another env configuration).

    With ``policy_file`` (or ``policy_fingerprint``, for a controller without a file) the bound must be
    that policy's: a closed-loop file recording another policy's SHA-256, or none, is refused
    (``training.bound_checks.check_policy``); a bound of the validation split belongs to no policy.

    A local kind comes back with its model attached (``bound.at`` works): ``model`` when given, else the
    file's ``model_file`` loaded from beside the bound file. Either way the model's ``weights_hash()`` must
    be the one recorded (ValueError otherwise); a given ``model`` is checked for the constant kinds too.

    The ``"trajectory"`` entry of a closed-loop file is no per-step box: ``training.trajectory_bound.load``
    reads it.
    """
    if kind == TRAJECTORY_KIND:
        raise ValueError(f"the {kind!r} bound of {path} is not a per-step box: load it with "
                         "training.trajectory_bound.load(path, model=...)")
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    path = Path(path)
    payload = read_file(path, env_id, env_config)
    if policy_file is not None or policy_fingerprint is not None:
        bound_checks.check_policy(payload, path, policy_file, policy_fingerprint)
    bounds = payload.get("bounds", {})
    if not isinstance(bounds, dict) or kind not in bounds:
        has = sorted(bounds) if isinstance(bounds, dict) else []
        raise ValueError(f"{path}: no {kind!r} bound in the file (has {has})")
    try:
        bound = ErrorBound.from_dict(bounds[kind])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: corrupt {kind!r} bound ({err})") from err
    expected = bound.model_hash or payload.get("model_hash")
    if model is None and bound.is_local:
        name = payload.get("model_file")
        if not name:
            raise ValueError(f"{path}: the {kind!r} bound names no model file: pass model=...")
        from training.model import LearnedModel

        model = LearnedModel.load(path.parent / name, env_id=payload.get("env_id") or env_id)
    if model is None:
        return bound
    check_model(expected, model, what=f"{kind!r} bound in {path}")
    return replace(bound, model=model)
