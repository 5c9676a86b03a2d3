"""What the real episodes say about the real system, beside any verdict about the learnt model.

A verdict is about the learnt model, augmented by a bound; the real robot is only seen in real episodes.
``k`` collisions in ``N`` i.i.d. real episodes from S0 give the one-sided Clopper-Pearson bound

    P(collision) <= eps_95 = BetaInv(0.95; k + 1, N - k)      (eps_95 = 1 when k = N),

which holds with probability at least 95 % over the episodes drawn. Two sources of such episodes exist:
the calibration's held-out episodes (i.i.d. starts from S0, never used to calibrate) and the ground truth's
i.i.d. starts (its lattice starts and the report's own known-dangerous starts are not a random sample and
are left out). Independent samples of the same start distribution pool: ``N = N_1 + N_2``, ``k = k_1 + k_2``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

CONFIDENCE = 0.95


def clopper_pearson_upper(collisions: int, episodes: int, confidence: float = CONFIDENCE) -> float:
    """The one-sided upper confidence bound on P(collision) from ``collisions`` in ``episodes`` i.i.d.
    episodes (module docstring); ``ValueError`` on counts that do not make sense."""
    from scipy.stats import beta

    k, n = int(collisions), int(episodes)
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= collisions <= episodes and episodes >= 1, got {k} of {n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    return 1.0 if k == n else float(beta.ppf(confidence, k + 1, n - k))


def part(source: str, episodes: int, collisions: int) -> dict[str, Any]:
    """One source of i.i.d. real episodes with its own bound."""
    return {"source": source, "episodes": int(episodes), "collisions": int(collisions),
            "epsilon_95": clopper_pearson_upper(collisions, episodes)}


def statement(parts: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The pooled statement of ``parts`` (:func:`part`): ``episodes``, ``collisions``, ``epsilon_95``,
    ``source`` (the parts' names joined), ``parts`` and ``text``; None without any episode."""
    parts = [p for p in parts if p["episodes"] > 0]
    if not parts:
        return None
    n = sum(p["episodes"] for p in parts)
    k = sum(p["collisions"] for p in parts)
    eps = clopper_pearson_upper(k, n)
    source = " + ".join(f"{p['source']} ({p['episodes']})" for p in parts)
    return {"episodes": n, "collisions": k, "epsilon_95": eps, "confidence": CONFIDENCE, "source": source,
            "parts": list(parts),
            "text": f"{k} collisions in {n} real episodes from S0: P(collision) <= {eps:.4f} with 95 % "
                    "confidence (one-sided Clopper-Pearson)"}


def from_bound(bound: dict[str, Any]) -> list[dict[str, Any]]:
    """The calibration hold-out's part, from a report's ``bound`` summary (its coverage's ``holdout``:
    episodes, collisions and where their starts came from), when its starts were i.i.d. from all of S0."""
    hold = (bound.get("coverage") or {}).get("holdout") or {}
    if not hold or hold.get("starts", "S0") != "S0":
        return []
    return [part("calibration hold-out", hold["episodes"], hold["collisions"])]
