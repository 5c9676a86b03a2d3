"""Progress of the long phases (SAC's episodes, the solves, the ground truth, the counterexample search).

``progress_bar(total, desc, unit)`` is a tqdm bar when stderr is a terminal (or a notebook) and, when it
is not (output redirected to a file, a CI log, a pipe), a :class:`ProgressLines`: the same ``update`` /
``close`` / context-manager calls, but plain lines through ``logging`` (logger ``safe_nav_core.progress``)
at each tenth of the total (unless the previous line is under ``MIN_SECONDS`` old: a phase of a second
logs only its end) and at least every ``EVERY_SECONDS``, and one line when it ends::

    FRT learnt model (weno5): 120/1190 step (10%), 3.1 s
    FRT learnt model (weno5): done, 1190 step in 30.2 s

``phase(desc)`` is the same for a phase without a known number of steps: a line when it starts and one
when it ends (with its time), or a bar without a total in a terminal.

It imports nothing beyond the standard library (tqdm only when a bar is drawn).
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from collections.abc import Iterator
from typing import Any

LOGGER = logging.getLogger("safe_nav_core.progress")
EVERY_SECONDS = 30.0  # a line at least this often while something advances
MIN_SECONDS = 2.0  # and at each tenth of the total, unless the last line is more recent than this


def interactive() -> bool:
    """Whether progress can be drawn as a bar: stderr is a terminal, or this runs in a Jupyter kernel."""
    stream = sys.stderr
    try:
        if stream is not None and stream.isatty():
            return True
    except (AttributeError, ValueError):  # a closed or odd stream
        return False
    return "ipykernel" in sys.modules


class ProgressLines:
    """A tqdm-like counter that logs lines instead of redrawing a bar (see the module docstring)."""

    def __init__(self, total: int | None, desc: str, unit: str = "it",
                 every_seconds: float = EVERY_SECONDS, min_seconds: float = MIN_SECONDS,
                 logger: logging.Logger = LOGGER) -> None:
        self.total = None if total is None else int(total)
        self.desc = desc
        self.unit = unit
        self.n = 0
        self.every_seconds = float(every_seconds)
        self.min_seconds = float(min_seconds)
        self.logger = logger
        self._t0 = time.perf_counter()
        self._last_time = self._t0
        self._step = max(1, self.total // 10) if self.total else 0
        self._next = self._step
        self._closed = False
        self.postfix = ""

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        self.postfix = str(text)

    def set_postfix(self, ordered_dict: dict[str, Any] | None = None, refresh: bool = True, **kwargs: Any
                    ) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_description(self, desc: str, refresh: bool = True) -> None:
        self.desc = str(desc)

    def update(self, n: int = 1) -> None:
        self.n += int(n)
        now = time.perf_counter()
        due_count = self._step and self.n >= self._next and (self.total is None or self.n < self.total)
        due_count = due_count and now - self._last_time >= self.min_seconds
        if due_count or now - self._last_time >= self.every_seconds:
            while self._step and self._next <= self.n:
                self._next += self._step
            self._last_time = now
            of = f"/{self.total}" if self.total else ""
            share = f" ({100 * self.n / self.total:.0f}%)" if self.total else ""
            extra = f", {self.postfix}" if self.postfix else ""
            self.logger.info(f"{self.desc}: {self.n}{of} {self.unit}{share}, {now - self._t0:.1f} s{extra}")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        extra = f", {self.postfix}" if self.postfix else ""
        self.logger.info(f"{self.desc}: done, {self.n} {self.unit} in {time.perf_counter() - self._t0:.1f} s"
                         f"{extra}")

    def __enter__(self) -> ProgressLines:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _NoProgress:
    n = 0

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        pass

    def set_postfix(self, ordered_dict: dict[str, Any] | None = None, refresh: bool = True, **kwargs: Any
                    ) -> None:
        pass

    def set_description(self, desc: str, refresh: bool = True) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _NoProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def progress_bar(total: int | None, desc: str, unit: str = "it", enabled: bool = True, **tqdm_kwargs: Any
                 ) -> Any:
    """A tqdm bar in a terminal, :class:`ProgressLines` elsewhere, a no-op when not ``enabled``."""
    if not enabled:
        return _NoProgress()
    if interactive():
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=desc, unit=unit, **tqdm_kwargs)
    return ProgressLines(total, desc, unit)


@contextlib.contextmanager
def phase(desc: str, enabled: bool = True) -> Iterator[None]:
    """A phase without a step count: one line when it starts and one when it ends (see the module
    docstring); in a terminal, a bar that shows the time elapsed."""
    if not enabled:
        yield
        return
    if interactive():
        from tqdm.auto import tqdm

        with tqdm(total=None, desc=desc, bar_format="{desc}: {elapsed}", leave=False):
            yield
        return
    t0 = time.perf_counter()
    LOGGER.info(f"{desc}: started")
    yield
    LOGGER.info(f"{desc}: done in {time.perf_counter() - t0:.1f} s")


__all__ = ["ProgressLines", "interactive", "phase", "progress_bar"]
