"""The two small protocols through which the verifier sees what training produced.

A user may bring a model or a controller trained elsewhere: anything with this shape works.
"""

from __future__ import annotations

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
