"""Consistency checks of a saved bound file: its numbers must hold together, and it must be the bound of
the policy it is used for.

``training.error_bound.read_file`` refuses, with the file, the bound and the field named, a bound file
whose parts contradict each other (as ``verifier.report_checks`` does for reports):

- ``bounds_sha256``: a digest of everything else in the file (version-3 files; older files have none and
  get the other checks only). An edit that does not rewrite the digest is caught.
- dimensions: ``d``, ``std``, ``mean``, ``max_abs`` and the coverage's ``mean_d`` have one value per
  state dimension (the file's ``state_names``, the env's state); a 1-value ``d`` is never broadcast.
- ranges: ``n >= 2``, ``1 <= n_episodes <= n`` (required for a kind calibrated on episodes), ``alpha``
  in (0, 1) (required for a kind with a conformal level), the statistics finite with
  ``|mean| <= max_abs``, coverages shares in [0, 1], ``steps`` and ``episodes`` counts >= 1,
  ``max_ratio >= 0``.
- what each kind's formula implies (its ``formula`` in ``training.error_bound.BOUND_KINDS``, e.g. 3sigma's
  ``d = 3 std``); a constant kind's coverage ``mean_d`` is its ``d``; a ``max_ratio <= 1`` means every
  step was covered.

``check_policy`` binds a closed-loop bound (one calibrated on a policy's own episodes) to that policy:
the policy file's SHA-256 the file records must be the file's being verified (or, for a controller in
code, its behavioural fingerprint); a closed-loop file that records neither is refused.

This is a consistency check, not an authentication: whoever can write the file can rewrite the digest.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from safe_nav_core.conformal import conformal_rank

DIGEST_KEY = "bounds_sha256"
_REL = 1e-9


def payload_digest(payload: dict[str, Any]) -> str:
    """SHA-256 of the file's JSON without its digest (sorted keys, the form ``save`` writes)."""
    body = {k: v for k, v in payload.items() if k != DIGEST_KEY}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def _fail(path: Path, kind: str, text: str) -> ValueError:
    return ValueError(f"{path}: consistency check of the {kind!r} bound failed: {text} (the file was edited "
                      "or damaged: recalibrate it with safe-nav calibrate or safe-nav train-model)")


def check_digest(payload: dict[str, Any], path: Path) -> None:
    """The recorded digest must match the file's content (a file of before digests has none)."""
    recorded = payload.get(DIGEST_KEY)
    if recorded is None:
        if int(payload.get("version", 1)) >= 3:
            raise ValueError(f"{path}: the bound file records no {DIGEST_KEY} (a version-3 file must): it "
                             "was edited or damaged; recalibrate it")
        return
    if recorded != payload_digest(payload):
        raise ValueError(f"{path}: consistency check 'bounds_sha256' failed: the file's content does not "
                         "match the digest it records (edited or damaged): recalibrate it with safe-nav "
                         "calibrate or safe-nav train-model")


def _vector(entry: dict[str, Any], key: str, dim: int, path: Path, kind: str) -> list[float]:
    values = entry.get(key)
    if not isinstance(values, list) or not all(isinstance(x, (int, float)) for x in values):
        raise _fail(path, kind, f"{key} must be a list of numbers, got {values!r}")
    if len(values) != dim:
        raise _fail(path, kind, f"{key} has {len(values)} value(s), the state has {dim} dimension(s)")
    if not all(math.isfinite(x) for x in values):
        raise _fail(path, kind, f"{key} must be finite, got {values}")
    return [float(x) for x in values]


def close(a: float, b: float) -> bool:
    """Whether two numbers of a file agree to the round-off of their JSON text (a formula check's test)."""
    return abs(a - b) <= _REL * max(abs(a), abs(b)) + 1e-300


def _count(entry: dict[str, Any], key: str, low: int, path: Path, kind: str, optional: bool) -> int | None:
    value = entry.get(key)
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise _fail(path, kind, f"{key} must be a whole number >= {low}, got {value!r}")
    return value


def enough_scores(n: int | None, alpha: float | None, what: str) -> None:
    """ValueError unless ``n`` scores suffice for split conformal at level ``alpha`` (``what``: of what)."""
    try:
        conformal_rank(int(n or 0), float(alpha or 0.0))
    except ValueError as err:
        raise ValueError(f"{err} ({what})") from None


@dataclass(frozen=True)
class Entry:
    """One bound of a file, its numbers read and range-checked: what a kind's formula check reads."""

    d: list[float]
    std: list[float]
    mean: list[float]
    max_abs: list[float]
    n: int
    n_episodes: int | None
    alpha: float | None
    q: Any


class KindRules(Protocol):
    """What the checks need to know of a per-step kind (``training.error_bound.BoundKind``)."""

    name: str
    local: bool  # d(s, a) = q sigma(s, a); a constant box otherwise
    per_episode: bool  # calibrated on episodes: n_episodes required
    uses_alpha: bool  # a conformal level: alpha required

    def formula(self, entry: Entry) -> None:
        """ValueError naming what in ``entry`` contradicts the kind's formula."""
        ...


def check_entry(entry: Any, kind: str, dim: int, path: Path, rules: KindRules | None = None) -> None:
    """One bound of the file (its ``bounds[kind]`` dict) against the module's checks; ``rules``: the
    kind's (None for a kind this version does not know: the checks of every kind only)."""
    if not isinstance(entry, dict):
        raise _fail(path, kind, f"the entry must be a JSON object, got {type(entry).__name__}")
    if entry.get("kind") != kind:
        raise _fail(path, kind, f"it is filed under {kind!r} but says kind {entry.get('kind')!r}")
    d, std = _vector(entry, "d", dim, path, kind), _vector(entry, "std", dim, path, kind)
    mean, max_abs = _vector(entry, "mean", dim, path, kind), _vector(entry, "max_abs", dim, path, kind)
    if min(d + std + max_abs) < 0:
        raise _fail(path, kind, "d, std and max_abs must be >= 0")
    if any(abs(m) > a * (1 + _REL) for m, a in zip(mean, max_abs, strict=True)):
        raise _fail(path, kind, f"|mean| {mean} exceeds max_abs {max_abs}")
    n = _count(entry, "n", 2, path, kind, optional=False)
    episodes = _count(entry, "n_episodes", 1, path, kind, optional=not (rules and rules.per_episode))
    if episodes is not None and episodes > n:
        raise _fail(path, kind, f"n_episodes {episodes} exceeds the n = {n} transitions")
    alpha = entry.get("alpha")
    if alpha is not None or (rules is not None and rules.uses_alpha):
        if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not 0.0 < alpha < 1.0:
            raise _fail(path, kind, f"alpha must be a level in (0, 1), got {alpha!r}")
    if rules is not None:
        assert n is not None
        try:
            rules.formula(Entry(d, std, mean, max_abs, n, episodes, alpha, entry.get("q")))
        except ValueError as err:
            raise _fail(path, kind, str(err)) from None
    _check_coverage(entry.get("coverage"), kind, d, dim, path, constant=rules is not None and not rules.local)


def check_quantile(q: Any) -> None:
    """ValueError unless ``q`` (a local kind's quantile) is a finite number >= 0."""
    if isinstance(q, bool) or not isinstance(q, (int, float)) or not (math.isfinite(q) and q >= 0):
        raise ValueError(f"q must be a finite quantile >= 0, got {q!r}")


def _share(cov: dict[str, Any], key: str, path: Path, kind: str) -> float | None:
    value = cov.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise _fail(path, kind, f"coverage {key} must be a share in [0, 1], got {value!r}")
    return float(value)


def _check_coverage(cov: Any, kind: str, d: list[float], dim: int, path: Path, constant: bool) -> None:
    if cov is None:
        return
    if not isinstance(cov, dict):
        raise _fail(path, kind, f"coverage must be a JSON object, got {type(cov).__name__}")
    _count(cov, "steps", 1, path, kind, optional=False)
    _count(cov, "episodes", 1, path, kind, optional=True)
    steps, episodes = _share(cov, "step_coverage", path, kind), _share(cov, "episode_coverage", path, kind)
    if steps is None:
        raise _fail(path, kind, "coverage records no step_coverage")
    ratio = cov.get("max_ratio")
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not (math.isfinite(ratio)
                                                                               and ratio >= 0):
        raise _fail(path, kind, f"coverage max_ratio must be finite and >= 0, got {ratio!r}")
    if ratio <= 1.0 and (steps < 1.0 or (episodes is not None and episodes < 1.0)):
        raise _fail(path, kind, f"max_ratio {ratio} <= 1 means every held-out step was covered, but "
                    f"step_coverage is {steps} and episode_coverage {episodes}")
    if ratio > 1.0 and steps == 1.0:
        raise _fail(path, kind, f"max_ratio {ratio} > 1 means a held-out step was not covered, but "
                    "step_coverage is 1")
    mean_d = _vector(cov, "mean_d", dim, path, kind) if "mean_d" in cov else None
    if mean_d is not None and constant and not all(
            abs(m - x) <= 1e-6 * max(abs(x), 1e-300) for m, x in zip(mean_d, d, strict=True)):
        raise _fail(path, kind, f"a constant bound's coverage mean_d {mean_d} must be its d {d}")


def file_dim(payload: dict[str, Any], path: Path, dim: int | None) -> int:
    """The state dimension the file's bounds must have: ``dim`` (the env's) or its ``state_names``."""
    names = payload.get("state_names")
    if names is not None and (not isinstance(names, list) or (dim is not None and len(names) != dim)):
        raise ValueError(f"{path}: the bound file names {names!r} as its state, the env's state has {dim} "
                         "dimension(s)")
    if dim is not None:
        return dim
    if names is not None:
        return len(names)
    first = next(iter(payload.get("bounds", {}).values()), {})
    return len(first.get("d", [])) if isinstance(first, dict) else 0


def check_bounds(payload: dict[str, Any], path: Path, dim: int | None = None,
                 kinds: Mapping[str, KindRules] | None = None, skip: Collection[str] = ()) -> None:
    """Every bound of a file read by ``read_file`` (module docstring); ``dim``: the env's state dimension;
    ``kinds``: the rules of each per-step kind (``training.error_bound.BOUND_KINDS``); ``skip``: the
    entries that are no per-step box, checked by their own loader (the trajectory bound)."""
    bounds = payload.get("bounds")
    if not isinstance(bounds, dict):
        raise ValueError(f"{path}: the bound file has no 'bounds' object")
    n_dims = file_dim(payload, path, dim)
    for kind, entry in bounds.items():
        if kind in skip:
            continue
        check_entry(entry, str(kind), n_dims, path, (kinds or {}).get(str(kind)))


def is_closed_loop(payload: dict[str, Any]) -> bool:
    """Whether the file holds bounds calibrated on a policy's closed loop (it is that policy's bound)."""
    bounds = payload.get("bounds") if isinstance(payload.get("bounds"), dict) else {}
    sources = {payload.get("source")} | {b.get("source") for b in bounds.values() if isinstance(b, dict)}
    return "closed-loop" in sources or payload.get("policy_file") is not None


def check_policy(payload: dict[str, Any], path: Path, policy_file: str | os.PathLike[str] | None = None,
                 policy_fingerprint: str | None = None) -> None:
    """Refuse a closed-loop bound file used for a policy it was not calibrated for.

    ``policy_file``: the policy file being verified (its SHA-256 must be the one recorded);
    ``policy_fingerprint``: for a controller without a file, its behavioural fingerprint
    (``verifier.fingerprint.policy_fingerprint``), which must be recorded. A bound of the validation split
    belongs to no policy and passes."""
    from safe_nav_core.io import file_sha256

    if not is_closed_loop(payload):
        return
    named = payload.get("policy_file") or "?"
    again = "calibrate the bound for this policy (safe-nav calibrate --policy ...)"
    if policy_file is not None and Path(policy_file).is_file():
        recorded, actual = payload.get("policy_sha256"), file_sha256(policy_file)
        if recorded is None:
            raise ValueError(f"{path}: a closed-loop bound (of {named}) that records no policy_sha256, so it "
                             f"cannot be shown to be the bound of {policy_file}: {again}")
        if recorded != actual:
            raise ValueError(f"{path}: the bound was calibrated on the closed loop of another policy file "
                             f"({named}, sha256 {recorded[:12]}...), not of {policy_file} (sha256 "
                             f"{actual[:12]}...): {again}")
        return
    if policy_fingerprint is not None:
        recorded = payload.get("policy_fingerprint")
        if recorded != policy_fingerprint:
            raise ValueError(f"{path}: the bound was calibrated on the closed loop of {named} (fingerprint "
                             f"{recorded}), not of this controller ({policy_fingerprint}): {again}")
        return
    raise ValueError(f"{path}: a closed-loop bound (of {named}) used without naming the policy it is for: "
                     "name the policy (its hash is checked), or use the validation split's error_bound.json")


__all__ = ["DIGEST_KEY", "Entry", "KindRules", "check_bounds", "check_digest", "check_entry", "check_policy",
           "check_quantile", "close", "enough_scores", "is_closed_loop", "payload_digest"]
