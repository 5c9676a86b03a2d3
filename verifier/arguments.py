"""Argument checks of :func:`verifier.verification.verify`, before any work: a wrong argument is a
``TypeError`` or ``ValueError`` that names it and says what it must be."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from safe_nav_core.interfaces import ErrorBound
from verifier.levelset.settings import SolverSettings


def _finite_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool) \
        and math.isfinite(float(value))


def check_verify_arguments(*, model: Any, policy: Any, error_bound: Any, solver: Any, search_starts: Any,
                           max_seconds: Any) -> None:
    """Raise on an argument ``verify`` cannot work with (the model, policy, bound, solver settings, search
    size or time cap), naming the argument."""
    if model is None or not callable(getattr(model, "predict", None)) or not hasattr(model, "dt"):
        raise TypeError(f"verify(): model must be a dynamics model with predict(states, actions) and dt (a "
                        f"LearnedModel), got {type(model).__name__}")
    if policy is None or not callable(policy):
        raise TypeError(f"verify(): policy must be a callable (M, n) -> (M, m), got {type(policy).__name__}")
    if not isinstance(solver, SolverSettings):
        raise TypeError(f"verify(): solver must be a SolverSettings, got {type(solver).__name__}")
    integer = isinstance(search_starts, (int, np.integer)) and not isinstance(search_starts, bool)
    if not integer or search_starts < 0:
        raise ValueError(f"verify(): search_starts must be an integer >= 0, got {search_starts!r}")
    if max_seconds is not None and (not _finite_number(max_seconds) or float(max_seconds) <= 0):
        raise ValueError(f"verify(): max_seconds must be a number > 0 or None, got {max_seconds!r}")
    if getattr(error_bound, "is_trajectory", False):  # training.trajectory_bound.TrajectoryBound
        return
    raw = error_bound.d if isinstance(error_bound, ErrorBound) else error_bound
    if isinstance(raw, (str, bytes)) or raw is None:
        raise TypeError(f"verify(): error_bound must be an ErrorBound (training.error_bound.load), a "
                        f"trajectory bound or the per-dimension bound d as numbers, got {raw!r}")
    try:
        d = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"verify(): error_bound must be an ErrorBound (training.error_bound.load) or the "
                        f"per-dimension bound d as numbers, got {raw!r} ({err})") from err
    if d.ndim > 1 or d.size == 0:
        raise ValueError(f"verify(): error_bound must be one number or one per state dimension, got shape "
                         f"{d.shape}")


__all__ = ["check_verify_arguments"]
