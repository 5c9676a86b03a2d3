"""The three small protocols through which the verifier sees what training produced: the controller
(``StatePolicy``), the learnt model (``DynamicsModel``) and the model's error bound (``ErrorBound``).

A user may bring a model, a controller or a bound made elsewhere: anything with this shape works. A
bound given as plain numbers (one per state dimension, or one for all) is a :class:`ConstantBound`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class StatePolicy(Protocol):
    """A deterministic controller, batched: ``(M, n)`` states -> ``(M, m)`` actions."""

    def __call__(self, states: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class DynamicsModel(Protocol):
    """One env step of the learnt model, batched: ``predict(s, a)`` is the change of state ``Δŝ``."""

    dt: float

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray: ...


@runtime_checkable
class ErrorBound(Protocol):
    """The learnt model's per-step error bound: the true next state lies within ``at(s, a)`` (per state
    dimension) of the model's prediction.

    ``d``: the per-dimension constant bound (a local bound's envelope); ``kind``: its name (``"3sigma"``,
    ``"conformal"``, ``"local"``, ... or ``"given"``); ``is_local``: whether ``at`` depends on the state or
    the action; ``at(states, actions)``: ``(M, n)`` bounds at ``(M, n)`` states and ``(M, m)`` actions.
    """

    d: Sequence[float]
    kind: str

    @property
    def is_local(self) -> bool: ...

    def at(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class ConstantBound:
    """An :class:`ErrorBound` of given numbers, the same at every state and action."""

    d: tuple[float, ...]
    kind: str = "given"

    @property
    def is_local(self) -> bool:
        return False

    def at(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.float64)
        return np.broadcast_to(np.asarray(self.d, dtype=np.float64), states.shape).copy()
