"""Consistency checks of a saved report: its claims must follow from its own arrays.

A report's JSON part states claims (the verdict, ``safe_fraction``, the grid) and its ``.npz`` holds the
evidence (the value functions). ``SafetyReport.load`` and ``SafeSetReport.load`` refuse, with the file and
the check named, a report whose parts do not hold together:

- ``array_digests``: the JSON records every array's shape, dtype and sha256 (``array_manifest``, part of
  ``to_dict``); the ``.npz`` is read member by member against that manifest, bounded by the expected
  shapes before anything is decompressed (``safe_nav_core.limits.read_npz``), and each array must match
  its digest. Members not in the manifest are never read.
- grid: ``grid_lo < grid_hi``, all finite.
- a safety report's verdict "safe" needs its evidence: no counterexample, no failed self-check (of the
  route that proved it, ``report.route``, and of no route), no reason against it, and an empty S_unsafe
  (every S0 node of the arrays in S_safe); ``safe_fraction`` must be the share of S0 nodes in S_safe
  (of the lattice's S0 nodes when the report has the trajectory route's lattice, ``verifier.s0_lattice``)
  recomputed from the arrays.
- a safe-set report's ``s_star_fraction``, ``s0_nodes``, ``s_star_s0_nodes`` and ``s0_fraction`` must be
  recomputed from ``v_star`` and ``l_initial``.

This is a consistency check, not an authentication: whoever can write the files can also rewrite the
digests and every claim coherently. It catches edits, truncation, mixed-up files and hand-made reports
that contradict themselves; a signature would be needed to know who wrote a report.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from safe_nav_core.limits import npz_members, read_npz

DIGEST_KEY = "array_digests"
MAX_ARRAYS = 256  # a report holds a dozen arrays (one BRT per obstacle)
_KINDS = {"f": "f", "i": "iu", "u": "iu", "b": "b"}
_TOL = 1e-9
# the self-checks each route to "safe" rests on (verifier.verdict): a "safe" by the BRT route may stand
# beside an unresolved FRT (its containment check failed), and the other way round
ROUTE_CHECKS = {"frt": ("frt_contains_rollouts",),
                "brt": ("brt_contains_colliding_starts", "brt_value_consistent")}


def _sha256(arr: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()


def array_manifest(values: dict[str, np.ndarray]) -> dict[str, dict[str, Any]]:
    """``{name: {"shape", "dtype", "sha256"}}`` of the arrays, for the report's JSON."""
    out: dict[str, dict[str, Any]] = {}
    for name in sorted(values):
        arr = np.asarray(values[name])
        out[name] = {"shape": [int(s) for s in arr.shape], "dtype": arr.dtype.str, "sha256": _sha256(arr)}
    return out


def _manifest(data: dict[str, Any], path: Path) -> dict[str, dict[str, Any]]:
    manifest = data.get(DIGEST_KEY)
    if manifest is None:
        raise ValueError(f"{path}: consistency check 'array digests' failed: the report records no digests "
                         f"of its arrays (written by an older SafeNav, or by hand): re-run the command that "
                         "wrote it")
    if not isinstance(manifest, dict) or not 0 < len(manifest) <= MAX_ARRAYS:
        raise ValueError(f"{path}: consistency check 'array digests' failed: {DIGEST_KEY} must map up to "
                         f"{MAX_ARRAYS} array names to their shape, dtype and sha256")
    for name, entry in manifest.items():
        shape = list(_array_shape(name, data, path))
        ok = (isinstance(entry, dict) and entry.get("shape") == shape and isinstance(entry.get("sha256"), str)
              and isinstance(entry.get("dtype"), str))
        if ok:
            try:
                ok = np.dtype(entry["dtype"]).kind in _KINDS and not np.dtype(entry["dtype"]).hasobject
            except TypeError:
                ok = False
        if not ok:
            raise ValueError(f"{path}: consistency check 'array digests' failed: the entry of array {name!r} "
                             f"is not a plain {shape} array record ({entry!r})")
    return manifest


def _array_shape(name: str, data: dict[str, Any], path: Path) -> tuple[int, ...]:
    """The shape the array ``name`` must have: the grid's, or for the trajectory route's S0 lattice
    (``verifier.s0_lattice``) the lattice's, at most ``MAX_NODES`` nodes (read before any decompression)."""
    from verifier.s0_lattice import LATTICE_ARRAY, MAX_NODES

    if name != LATTICE_ARRAY:
        return tuple(data["grid_shape"])
    spec = data.get("s_safe_lattice")
    shape = spec.get("shape") if isinstance(spec, dict) else None
    if not (isinstance(shape, list) and len(shape) == len(data["grid_shape"])
            and all(type(k) is int and k >= 3 for k in shape)
            and np.prod(shape, dtype=np.float64) <= MAX_NODES):
        raise ValueError(f"{path}: consistency check 'array digests' failed: the array {name!r} needs an "
                         f"s_safe_lattice of at most {MAX_NODES} nodes, with one size >= 3 per grid axis")
    return tuple(shape)


def read_report_arrays(data: dict[str, Any], path: Path) -> dict[str, np.ndarray]:
    """The arrays of the report ``path`` (JSON ``data``, already field-checked) from the ``.npz`` beside
    it: only those of the manifest, each bounded by the grid's size before it is decompressed, each
    checked against its digest."""
    npz = path.with_suffix(".npz")
    manifest = _manifest(data, path)
    expected = {name: (_array_shape(name, data, path), _KINDS[np.dtype(e["dtype"]).kind])
                for name, e in manifest.items()}
    try:
        values = read_npz(npz, expected, what="report array file")
    except ValueError as err:
        raise ValueError(f"cannot read the arrays of {path}: {err}") from err
    for name, entry in manifest.items():
        arr = values[name]
        if arr.dtype.str != entry["dtype"] or _sha256(arr) != entry["sha256"]:
            raise ValueError(f"{path}: consistency check 'array digests' failed: array {name!r} of {npz} "
                             "does not match the digest the report records (changed or mixed up)")
    extra = sorted(set(npz_members(npz)) - set(manifest))
    if extra:
        raise ValueError(f"{path}: consistency check 'array digests' failed: {npz} holds arrays the report "
                         f"does not record: {extra[:5]}")
    return values


def _check_grid(report: Any, path: Path) -> None:
    lo, hi = np.asarray(report.grid_lo, dtype=np.float64), np.asarray(report.grid_hi, dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ValueError(f"{path}: consistency check 'grid bounds' failed: grid_lo {report.grid_lo} must lie "
                         f"below grid_hi {report.grid_hi}, all finite")


def check_safety_report(report: Any, path: Path) -> None:
    """The checks of a ``SafetyReport`` (module docstring); ``ValueError`` naming the file and check."""
    _check_grid(report, path)
    in_s0 = report.values["l_initial"] <= 0
    n_s0 = int(in_s0.sum())
    if n_s0 == 0:
        raise ValueError(f"{path}: consistency check 'safe_fraction' failed: no grid node of l_initial lies "
                         "in S0")
    fraction = report.s_safe().fraction()
    if abs(fraction - float(report.safe_fraction)) > _TOL:
        where = f"{fraction:.6g} of the lattice's S0 nodes" if getattr(report, "s_safe_lattice", None) else \
            f"{int((report.safe_mask() & in_s0).sum())} of {n_s0} S0 nodes"
        raise ValueError(f"{path}: consistency check 'safe_fraction' failed: the report states "
                         f"{report.safe_fraction} but its arrays put {where} in S_safe ({fraction:.6g})")
    if report.verdict != "safe":
        return
    against = []
    if report.counterexample is not None:
        against.append("it holds a counterexample")
    failed = [c.get("name", "?") for c in report.self_checks
              if isinstance(c, dict) and not c.get("passed", True)]
    route = getattr(report, "route", None)
    if route in ROUTE_CHECKS:  # the proving route's own checks, and any check of no route, must pass
        other = {name for r, names in ROUTE_CHECKS.items() if r != route for name in names}
        failed = [name for name in failed if name not in other]
    if failed:
        against.append(f"self-checks failed: {failed}" + (f" (route {route})" if route else ""))
    if report.reasons:
        against.append(f"it gives reasons against it: {report.reasons[:2]}")
    safe_nodes = int((report.safe_mask() & in_s0).sum())
    if safe_nodes < n_s0:
        against.append(f"S_unsafe is not empty ({n_s0 - safe_nodes} of {n_s0} S0 nodes)")
    if against:
        raise ValueError(f"{path}: consistency check 'verdict' failed: the verdict is 'safe' but "
                         + "; ".join(against))


def check_safe_set_report(report: Any, path: Path) -> None:
    """The checks of a ``SafeSetReport`` (module docstring); ``ValueError`` naming the file and check."""
    _check_grid(report, path)
    s_star = report.values["v_star"] > 0
    in_s0 = report.values["l_initial"] <= 0
    n_s0, n_both = int(in_s0.sum()), int((in_s0 & s_star).sum())
    claims = {"s_star_fraction": (float(report.s_star_fraction), float(s_star.mean())),
              "s0_nodes": (report.s0_nodes, n_s0), "s_star_s0_nodes": (report.s_star_s0_nodes, n_both),
              "s0_fraction": (float(report.s0_fraction), n_both / n_s0 if n_s0 else 0.0)}
    for name, (stated, recomputed) in claims.items():
        if abs(stated - recomputed) > _TOL:
            raise ValueError(f"{path}: consistency check {name!r} failed: the report states {stated} but its "
                             f"arrays give {recomputed}")


__all__ = ["DIGEST_KEY", "array_manifest", "check_safe_set_report", "check_safety_report",
           "read_report_arrays"]
