"""A user's plant: state and control names, the domain the grid covers, periodic axes, a disturbance box,
and its dynamics as a vectorised function.

Continuous time (``time="continuous"``): dx/dt = f(x, u) + d, d in the disturbance box [d_lo, d_hi].
Discrete time (``time="discrete"``): x_{k+1} = f(x_k, u_k) + d_k (a learnt one-step model is of this
kind). ``f`` maps states (M, n) and controls (M, m) to (M, n); a plant given by expressions
(:meth:`Plant.from_expressions`) also has the same function in torch (``f_torch``) for gradients and the
Jacobian bound that the disturbance's Groenwall bound needs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from verifier.system.expressions import Expression, parse_expression
from verifier.system.sets import Box

__all__ = ["Plant", "TIMES"]

TIMES = ("continuous", "discrete")


@dataclass(frozen=True)
class Plant:
    """The plant of a :class:`~verifier.system.verify_system.VerificationProblem`.

    Attributes:
        states, controls: the names (n states, m controls).
        f: (M, n) states, (M, m) controls -> (M, n): dx/dt (continuous) or the next state (discrete).
        domain: the :class:`Box` the grid covers (finite on every axis).
        time: "continuous" or "discrete".
        periodic: indices of periodic states (their period is the domain's width on that axis).
        disturbance_lo, disturbance_hi: (n,) the box d is drawn from (zeros: none).
        f_torch: the same function on torch tensors (None if the plant was given as numpy code).
        expressions: the dynamics' expressions, one per state, when given as text.
    """

    states: tuple[str, ...]
    controls: tuple[str, ...]
    f: Callable[[np.ndarray, np.ndarray], np.ndarray]
    domain: Box
    time: str = "continuous"
    periodic: tuple[int, ...] = ()
    disturbance_lo: np.ndarray = field(default_factory=lambda: np.zeros(0))
    disturbance_hi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    f_torch: Callable[[Any, Any], Any] | None = None
    expressions: tuple[Expression, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.states)
        if self.time not in TIMES:
            raise ValueError(f"time must be one of {TIMES}, got {self.time!r}")
        if len(set(self.states) | set(self.controls)) != n + len(self.controls):
            raise ValueError(f"state and control names must be distinct: {self.states}, {self.controls}")
        if self.domain.ndim != n or not np.all(np.isfinite(self.domain.lo) & np.isfinite(self.domain.hi)):
            raise ValueError(f"the domain must be a finite box over the {n} states")
        lo = np.zeros(n) if np.size(self.disturbance_lo) == 0 else np.asarray(self.disturbance_lo, float)
        hi = np.zeros(n) if np.size(self.disturbance_hi) == 0 else np.asarray(self.disturbance_hi, float)
        if lo.shape != (n,) or hi.shape != (n,) or np.any(lo > hi) or not np.all(np.isfinite(lo + hi)):
            raise ValueError(f"the disturbance box must be finite with lo <= hi on the {n} states")
        object.__setattr__(self, "disturbance_lo", lo)
        object.__setattr__(self, "disturbance_hi", hi)
        object.__setattr__(self, "periodic", tuple(sorted(int(p) for p in self.periodic)))

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return len(self.controls)

    @property
    def periods(self) -> np.ndarray:
        """(n,) the period of each periodic axis (the domain's width), 0 elsewhere."""
        p = np.zeros(self.n)
        for d in self.periodic:
            p[d] = self.domain.hi[d] - self.domain.lo[d]
        return p

    @property
    def disturbance_centre(self) -> np.ndarray:
        return 0.5 * (self.disturbance_lo + self.disturbance_hi)

    @property
    def disturbance_radius(self) -> np.ndarray:
        """(n,) half-widths of the disturbance box about its centre."""
        return 0.5 * (self.disturbance_hi - self.disturbance_lo)

    @property
    def disturbed(self) -> bool:
        return bool(np.any(self.disturbance_radius > 0))

    def rhs(self, x: np.ndarray, u: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
        """f(x, u) + d, with d the disturbance box's centre when None (float64 (M, n))."""
        out = np.asarray(self.f(np.asarray(x, float), np.asarray(u, float)), dtype=np.float64)
        return out + (self.disturbance_centre if d is None else d)

    def jacobian_bound(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(n, n) the largest |d f_i / d x_j| over the states ``x`` (M, n) with their controls ``u``,
        by torch autograd (an estimate over these points, not a bound between them)."""
        if self.f_torch is None:
            raise ValueError("the Jacobian needs the dynamics in torch (a plant given by expressions)")
        import torch

        out = np.zeros((self.n, self.n))
        for lo in range(0, len(x), 65536):
            xt = torch.tensor(x[lo: lo + 65536], dtype=torch.float64, requires_grad=True)
            ut = torch.tensor(u[lo: lo + 65536], dtype=torch.float64)
            fx = self.f_torch(xt, ut)
            for i in range(self.n):
                (g,) = torch.autograd.grad(fx[:, i].sum(), xt, retain_graph=i < self.n - 1, allow_unused=True)
                if g is not None:
                    out[i] = np.maximum(out[i], g.abs().max(dim=0).values.numpy())
        return out

    @classmethod
    def from_expressions(cls, states: Sequence[str], controls: Sequence[str], dynamics: Sequence[str],
                         domain: Box, **kwargs: Any) -> Plant:
        """A plant whose i-th state's dx/dt (or next value) is the expression ``dynamics[i]`` in the state
        and control names (see :mod:`verifier.system.expressions`)."""
        names = (*states, *controls)
        exprs = tuple(e if isinstance(e, Expression) else parse_expression(e, names) for e in dynamics)
        if len(exprs) != len(states):
            raise ValueError(f"{len(states)} states need as many dynamics expressions, got {len(exprs)}")
        f_np = [e.numpy() for e in exprs]
        f_t = [e.torch() for e in exprs]

        def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
            xu = np.concatenate([x, u], axis=1)
            return np.stack([g(xu) for g in f_np], axis=1)

        def f_torch(x: Any, u: Any) -> Any:
            import torch

            xu = torch.cat([x, u.to(x.dtype)], dim=1)
            return torch.stack([g(xu) for g in f_t], dim=1)

        return cls(tuple(states), tuple(controls), f, domain, f_torch=f_torch, expressions=exprs, **kwargs)
