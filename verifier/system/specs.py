"""The specs of the field, each as "no allowed trajectory from X0 does the violation" (design.md sec. 9).

Every spec is a list of :class:`Component` s, each a violation set V (a level function, negative inside,
i.e. in the violation) and when it counts:

| spec                  | components (violation set, when)              | backward route                   |
|-----------------------|-----------------------------------------------|----------------------------------|
| avoid A always        | (A, t in [0, T])                               | tube of A                        |
| stay in B always      | (B^c, t in [0, T])                             | tube of B^c                      |
| in B on [t1, t2]      | (B^c, t in [t1, t2])                           | tube only in the window          |
| goal G at T           | (G^c, t = T)                                   | backward SET of G^c (no tube)    |
| reach-avoid (G, A)    | (G^c, t = T) and (A, t in [0, T])              | min of the two                   |

The robustness of a trajectory x(.) for a component is rho = min over its times of level_V(x(t)), and of
the spec the minimum over its components; the spec holds iff rho > 0, and it is violated iff rho < 0
(rho = 0 touches a boundary: neither is claimed). The forward route (the FRT and its sets inside the
complement of every V) is the same statement; this package computes the backward one
(:mod:`verifier.system.sampled_data`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from verifier.system.sets import Complement

__all__ = ["Component", "Spec", "SPEC_TYPES", "ROUTES"]

SPEC_TYPES = ("avoid", "stay_in", "in_box_on_window", "goal_at_end", "reach_avoid")

# spec type -> (backward route, forward route), as in design.md sec. 9
ROUTES = {
    "avoid": ("backward tube of the avoid set", "forward tube misses the avoid set"),
    "stay_in": ("backward tube of the box's complement", "forward tube inside the box"),
    "in_box_on_window": ("backward tube of the box's complement on the window only, transport elsewhere",
                         "forward sets on the window inside the box"),
    "goal_at_end": ("backward reachable set (not tube) of the goal's complement at T",
                    "forward set at T inside the goal"),
    "reach_avoid": ("min of the goal's backward set at T and the avoid set's tube",
                    "forward set at T inside the goal and forward tube missing the avoid set"),
}


@dataclass(frozen=True)
class Component:
    """One violation: the trajectory is in ``violation`` (level <= 0) at a time in [t1, t2]
    (``final``: at t = T only)."""

    violation: Any
    t1: float
    t2: float
    final: bool = False
    what: str = ""

    def active(self, t: np.ndarray) -> np.ndarray:
        """Whether the component counts at the times ``t``."""
        t = np.asarray(t, float)
        eps = 1e-12 * max(1.0, abs(self.t2))
        return (t >= self.t1 - eps) & (t <= self.t2 + eps)


@dataclass(frozen=True)
class Spec:
    """A spec: its ``type`` (one of :data:`SPEC_TYPES`), its sets and its window.

    ``set``: the avoid set (avoid), the box to stay in (stay_in, in_box_on_window) or the goal
    (goal_at_end); ``goal`` and ``avoid`` for reach_avoid; ``window`` (t1, t2) for in_box_on_window.
    """

    type: str
    set: Any = None
    goal: Any = None
    avoid: Any = None
    window: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.type not in SPEC_TYPES:
            raise ValueError(f"unknown spec type {self.type!r}; valid: {', '.join(SPEC_TYPES)}")
        need = {"reach_avoid": ("goal", "avoid")}.get(self.type, ("set",))
        for name in need:
            if getattr(self, name) is None:
                raise ValueError(f"a {self.type} spec needs its {name!r} set")
        if self.type == "in_box_on_window":
            if self.window is None or len(self.window) != 2 or not (0 <= self.window[0] <= self.window[1]):
                raise ValueError(f"in_box_on_window needs a window [t1, t2] with 0 <= t1 <= t2, got "
                                 f"{self.window!r}")

    def components(self, horizon: float) -> list[Component]:
        """The violations over the horizon T (see the module docstring)."""
        T = float(horizon)
        if self.type == "avoid":
            return [Component(self.set, 0.0, T, what="enters the avoid set")]
        if self.type == "stay_in":
            return [Component(Complement(self.set), 0.0, T, what="leaves the box")]
        if self.type == "in_box_on_window":
            t1, t2 = (float(w) for w in self.window)  # type: ignore[union-attr]
            return [Component(Complement(self.set), t1, t2, what=f"is outside the box on [{t1:g}, {t2:g}]")]
        if self.type == "goal_at_end":
            return [Component(Complement(self.set), T, T, final=True, what="is not in the goal at T")]
        return [Component(Complement(self.goal), T, T, final=True, what="is not in the goal at T"),
                Component(self.avoid, 0.0, T, what="enters the avoid set")]

    @property
    def routes(self) -> tuple[str, str]:
        """(backward route, forward route) of design.md sec. 9."""
        return ROUTES[self.type]

    @property
    def always(self) -> bool:
        """Whether some component is an "always" (tube) one, which must hold between the samples."""
        return self.type != "goal_at_end"
