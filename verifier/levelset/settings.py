"""How a level-set solve is computed: one frozen, validated settings object for every solve.

``brt``, ``frt`` and everything built on them (``verify``, ``safe_set``, the wrappers, the run-folder
functions, the CLI) take ``solver=SolverSettings(...)`` instead of loose scheme, CFL, dtype, device,
backend and thread arguments. None of these changes what is proved, only how precisely (the scheme,
the CFL number, the dtype) or where and how fast (device, backend, threads: bitwise the same values
on one backend).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from verifier.levelset.schemes import DEFAULT, NAMES

__all__ = ["SolverSettings", "ACCURACIES", "BACKENDS"]

BACKENDS = ("numba", "torch")
# hj_reachability's accuracy levels, mapped to our schemes (each with its own Runge-Kutta order)
ACCURACIES = {"low": "first", "medium": "eno2", "high": "weno3", "very_high": "weno5"}


@dataclass(frozen=True)
class SolverSettings:
    """The numerical settings of a solve.

    Attributes:
        scheme: "first" (+ Euler), "eno2" (+ RK2), "weno3" / "weno5" (+ TVD-RK3).
        cfl: CFL number in (0, 1]; dt = cfl / max_s sum_i alpha_i(s) / dx_i.
        dtype: "float32" or "float64" for the time loop.
        device: "cpu", or a torch device such as "cuda" / "cuda:1" (uses the torch backend).
        backend: "numba" (CPU default) or "torch" (default off the CPU; also runs on the CPU); None picks
            by the device.
        threads: numba backend only. None: automatic, the time loop runs in as many threads as numba has
            (NUMBA_NUM_THREADS) and cores are idle when the grid is large enough for the scheme and
            dimension and a core is spare (``verifier.levelset.solver.parallel_rule``); 1: one thread;
            k > 1: k threads (at most numba's count), each over its share of the rows
            (``verifier.levelset._thread_team``). Serial and parallel runs give bitwise equal values.
    """

    scheme: str = DEFAULT
    cfl: float = 0.75
    dtype: str = "float32"
    device: str = "cpu"
    backend: str | None = None
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.scheme not in NAMES:
            raise ValueError(f"unknown scheme {self.scheme!r}; valid schemes: {', '.join(NAMES)}")
        try:
            cfl = float(self.cfl)
        except (TypeError, ValueError):
            raise ValueError(f"cfl must be a number in (0, 1], got {self.cfl!r}") from None
        if not (0.0 < cfl <= 1.0):
            raise ValueError(f"cfl must be a number in (0, 1], got {cfl}")
        try:
            dtype = np.dtype(self.dtype)
        except TypeError:
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}") from None
        if dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {dtype}")
        threads = self.threads
        if threads is not None and (not isinstance(threads, (int, np.integer)) or threads < 1):
            raise ValueError(f"threads must be None or a positive integer, got {threads!r}")
        device = str(self.device)
        backend = self.backend
        if backend is not None and backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; valid backends: {', '.join(BACKENDS)}")
        if backend == "numba" and device != "cpu":
            raise ValueError(f"the numba backend runs on the CPU only; use backend='torch' for "
                             f"device={device!r}")
        object.__setattr__(self, "cfl", cfl)
        object.__setattr__(self, "dtype", dtype.name)
        object.__setattr__(self, "device", device)
        object.__setattr__(self, "threads", None if threads is None else int(threads))

    @classmethod
    def with_accuracy(cls, accuracy: str, **changes: Any) -> SolverSettings:
        """The settings of an accuracy level, as in hj_reachability: "low" (first order, Euler),
        "medium" (ENO2, RK2), "high" (WENO3, TVD-RK3) or "very_high" (WENO5, TVD-RK3, the default)."""
        if accuracy not in ACCURACIES:
            raise ValueError(f"unknown accuracy {accuracy!r}; valid: {', '.join(ACCURACIES)}")
        return cls(scheme=ACCURACIES[accuracy], **changes)

    @property
    def resolved_backend(self) -> str:
        """The backend a solve uses: the given one, else numba on the CPU and torch elsewhere."""
        if self.backend is not None:
            return self.backend
        return "numba" if self.device == "cpu" else "torch"

    def replace(self, **changes: Any) -> SolverSettings:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)
