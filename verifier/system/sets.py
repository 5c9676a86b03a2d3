"""Sets of a user's problem as level-set functions, negative inside (design.md sec. 4 and 9).

Every set gives ``level(x)`` for states ``(M, n)`` -> ``(M,)``, negative inside and positive outside,
and ``lipschitz``: a bound L on |level(x) - level(y)| / |x - y|_2 (1 for a signed distance), which the
sampled-data solver uses for the path between sub-steps and the disturbance's effect.

- :class:`Box`: ``lo <= x <= hi`` per axis, +-inf for an unconstrained axis. Signed distance
      q_i = max(lo_i - x_i, x_i - hi_i),   sd(x) = |max(q, 0)|_2 + min(max_i q_i, 0),
  exact outside and inside (the distance to the nearest face).
- :class:`Union`: the union of sets, level = min_j level_j (exact signed distance outside; negative
  inside, and still 1-Lipschitz).
- :class:`Ball`: |x_D - c| - r over the axes D it names (a signed distance).
- :class:`Complement`: -level (the complement's interior is the set's exterior).
- :class:`LevelSet`: a user expression (an :class:`~verifier.system.expressions.Expression`), negative
  inside; its Lipschitz constant is not known in closed form and is estimated on the grid (the largest
  gradient norm of its values, :meth:`LevelSet.estimate_lipschitz`).

On a periodic axis of period P a coordinate is first wrapped into the period centred on the set (a box's
centre, a ball's centre), so that a box [-0.1, 0.1] on an angle also contains 2 pi - 0.05.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from verifier.system.expressions import Expression

__all__ = ["Box", "Union", "Ball", "Complement", "LevelSet", "Set", "wrap", "with_estimated_lipschitz"]


def wrap(x: np.ndarray, centre: np.ndarray, periods: np.ndarray) -> np.ndarray:
    """x with every periodic coordinate (``periods`` > 0, 0 elsewhere) moved into [c - P/2, c + P/2)."""
    per = periods > 0
    if not per.any():
        return x
    p = np.where(per, periods, 1.0)
    c = np.where(np.isfinite(centre), centre, 0.0)
    moved = c + np.mod(x - c + 0.5 * p, p) - 0.5 * p
    return np.where(per, moved, x)


@dataclass(frozen=True)
class Box:
    """The box lo <= x <= hi (float arrays (n,), +-inf where an axis is unconstrained)."""

    lo: np.ndarray
    hi: np.ndarray
    periods: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lipschitz: float = 1.0

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ValueError(f"box bounds must be two vectors of one length, got {lo.shape}, {hi.shape}")
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
            raise ValueError(f"box needs lo <= hi on every axis, got lo={lo.tolist()}, hi={hi.tolist()}")
        periods = np.asarray(self.periods, float)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "periods", np.zeros(len(lo)) if periods.size == 0 else periods)

    @property
    def ndim(self) -> int:
        return len(self.lo)

    @property
    def centre(self) -> np.ndarray:
        finite = np.isfinite(self.lo) & np.isfinite(self.hi)
        mid = 0.5 * (np.where(finite, self.lo, 0.0) + np.where(finite, self.hi, 0.0))
        return np.where(finite, mid, np.nan)

    @property
    def constrained(self) -> np.ndarray:
        """The axes with a finite bound."""
        return np.isfinite(self.lo) | np.isfinite(self.hi)

    def level(self, x: np.ndarray) -> np.ndarray:
        x = wrap(np.asarray(x, float), self.centre, self.periods)
        with np.errstate(invalid="ignore"):
            q = np.maximum(self.lo - x, x - self.hi)  # (M, n); -inf on unconstrained axes
        q = np.where(self.constrained, q, -np.inf)
        outside = np.sqrt(np.sum(np.maximum(q, 0.0) ** 2, axis=1))
        inside = np.minimum(np.max(q, axis=1), 0.0)
        return outside + inside

    def level_torch(self, x: Any) -> Any:
        import torch

        lo = torch.as_tensor(np.where(self.constrained, self.lo, -1e300), dtype=x.dtype)
        hi = torch.as_tensor(np.where(self.constrained, self.hi, 1e300), dtype=x.dtype)
        per = torch.as_tensor(self.periods, dtype=x.dtype)
        c = torch.as_tensor(np.nan_to_num(self.centre), dtype=x.dtype)
        p = torch.where(per > 0, per, torch.ones_like(per))
        x = torch.where(per > 0, c + torch.remainder(x - c + 0.5 * p, p) - 0.5 * p, x)
        q = torch.maximum(lo - x, x - hi)
        q = torch.where(torch.as_tensor(self.constrained), q, torch.full_like(q, -1e300))
        return torch.sqrt(torch.sum(torch.clamp(q, min=0.0) ** 2, dim=1) + 1e-300) + torch.clamp(
            q.max(dim=1).values, max=0.0)

    def contains(self, x: np.ndarray) -> np.ndarray:
        return self.level(x) <= 0.0

    def describe(self, names: list[str]) -> str:
        parts = [f"{n} in [{a:g}, {b:g}]" for n, a, b, c in zip(names, self.lo, self.hi, self.constrained,
                                                                    strict=True) if c]
        return "{" + ", ".join(parts) + "}" if parts else "the whole space"

    def boxes(self) -> list[Box]:
        return [self]


@dataclass(frozen=True)
class Union:
    """The union of ``parts`` (level = the minimum of theirs)."""

    parts: tuple[Any, ...]

    @property
    def lipschitz(self) -> float:
        return max(p.lipschitz for p in self.parts)

    def level(self, x: np.ndarray) -> np.ndarray:
        return np.min(np.stack([p.level(x) for p in self.parts]), axis=0)

    def level_torch(self, x: Any) -> Any:
        import torch

        return torch.stack([p.level_torch(x) for p in self.parts]).min(dim=0).values

    def contains(self, x: np.ndarray) -> np.ndarray:
        return self.level(x) <= 0.0

    def describe(self, names: list[str]) -> str:
        return " or ".join(p.describe(names) for p in self.parts)

    def boxes(self) -> list[Box]:
        return [b for p in self.parts for b in p.boxes()]


@dataclass(frozen=True)
class Ball:
    """|x_D - centre| - radius over the axes ``dims`` (a signed distance)."""

    centre: np.ndarray
    radius: float
    dims: tuple[int, ...]
    periods: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lipschitz: float = 1.0

    def _offset(self, x: np.ndarray) -> np.ndarray:
        d = list(self.dims)
        per = self.periods[d] if self.periods.size else np.zeros(len(d))
        return wrap(np.asarray(x, float)[:, d], np.asarray(self.centre, float), per) - self.centre

    def level(self, x: np.ndarray) -> np.ndarray:
        return np.sqrt(np.sum(self._offset(x) ** 2, axis=1)) - self.radius

    def level_torch(self, x: Any) -> Any:
        import torch

        c = torch.as_tensor(np.asarray(self.centre, float), dtype=x.dtype)
        return torch.sqrt(torch.sum((x[:, list(self.dims)] - c) ** 2, dim=1) + 1e-300) - self.radius

    def contains(self, x: np.ndarray) -> np.ndarray:
        return self.level(x) <= 0.0

    def describe(self, names: list[str]) -> str:
        axes = ", ".join(names[d] for d in self.dims)
        return f"ball |({axes}) - {np.round(self.centre, 6).tolist()}| <= {self.radius:g}"

    def boxes(self) -> list[Box]:
        return []


@dataclass(frozen=True)
class Complement:
    """The complement of ``inner`` (level = -inner.level)."""

    inner: Any

    @property
    def lipschitz(self) -> float:
        return self.inner.lipschitz

    def level(self, x: np.ndarray) -> np.ndarray:
        return -self.inner.level(x)

    def level_torch(self, x: Any) -> Any:
        return -self.inner.level_torch(x)

    def contains(self, x: np.ndarray) -> np.ndarray:
        return self.level(x) <= 0.0

    def describe(self, names: list[str]) -> str:
        return f"outside {self.inner.describe(names)}"

    def boxes(self) -> list[Box]:
        return []


@dataclass(frozen=True)
class LevelSet:
    """{x : expression(x) <= 0}; ``lipschitz`` is set by :meth:`estimate_lipschitz` (inf until then)."""

    expression: Expression
    lipschitz: float = float("inf")

    def level(self, x: np.ndarray) -> np.ndarray:
        return self.expression.numpy()(x)

    def level_torch(self, x: Any) -> Any:
        return self.expression.torch()(x)

    def contains(self, x: np.ndarray) -> np.ndarray:
        return self.level(x) <= 0.0

    def describe(self, names: list[str]) -> str:
        return f"{{{self.expression.text} <= 0}}"

    def boxes(self) -> list[Box]:
        return []

    def estimate_lipschitz(self, points: np.ndarray, spacing: np.ndarray, shape: tuple[int, ...]) -> LevelSet:
        """A copy whose ``lipschitz`` is 1.5 x the largest |grad level| of finite differences on the grid
        ``points`` (*shape, n): an estimate, not a bound (the 1.5 leaves room for the cells' interiors)."""
        v = self.level(points.reshape(-1, len(shape))).reshape(shape)
        grads = np.gradient(v, *spacing) if len(shape) > 1 else [np.gradient(v, spacing[0])]
        norm = np.sqrt(sum(g ** 2 for g in grads))
        return LevelSet(self.expression, float(1.5 * np.nanmax(norm)))


Set = Box | Union | Ball | Complement | LevelSet


def with_estimated_lipschitz(s: Set, points: np.ndarray, spacing: np.ndarray, shape: tuple[int, ...]) -> Set:
    """``s`` with every :class:`LevelSet` inside it given its grid estimate of the Lipschitz constant."""
    if isinstance(s, LevelSet):
        return s.estimate_lipschitz(points, spacing, shape)
    if isinstance(s, Union):
        return Union(tuple(with_estimated_lipschitz(p, points, spacing, shape) for p in s.parts))
    if isinstance(s, Complement):
        return Complement(with_estimated_lipschitz(s.inner, points, spacing, shape))
    return s
