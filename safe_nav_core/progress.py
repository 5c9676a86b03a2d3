"""Progress of the long phases (SAC's episodes, the solves, the ground truth, the counterexample search).

``progress_bar(total, desc, unit)`` is a bar redrawn in place (:class:`TerminalBar`) when stderr is a
terminal and, when it is not (output redirected to a file, a CI log, a pipe, a notebook), a
:class:`ProgressLines`: the same ``update`` /
``close`` / context-manager calls, but plain lines through ``logging`` (logger ``safe_nav_core.progress``)
at each tenth of the total (unless the previous line is under ``MIN_SECONDS`` old: a phase of a second
logs only its end) and at least every ``EVERY_SECONDS``, and one line when it ends::

    FRT learnt model (weno5): 120/1190 step (10%), 3.1 s
    FRT learnt model (weno5): done, 1190 step in 30.2 s

``phase(desc)`` is the same for a phase without a known number of steps: a line when it starts and one
when it ends (with its time); in a terminal, one line that shows it runs, then its time.

It imports nothing beyond the standard library.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

LOGGER = logging.getLogger("safe_nav_core.progress")
EVERY_SECONDS = 30.0  # a line at least this often while something advances
MIN_SECONDS = 2.0  # and at each tenth of the total, unless the last line is more recent than this


def interactive() -> bool:
    """Whether progress can be drawn as a bar: stderr is a terminal."""
    try:
        return bool(sys.stderr is not None and sys.stderr.isatty())
    except (AttributeError, ValueError):  # a closed or odd stream
        return False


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
            self._emit(f"{self.desc}: {self.n}{of} {self.unit}{share}, {now - self._t0:.1f} s{extra}")

    def close(self, stopped: str | None = None) -> None:
        """The last line: "done" with the count, or, with ``stopped`` (why: "stopped by KeyboardInterrupt"),
        where it stopped, never "done"."""
        if self._closed:
            return
        self._closed = True
        extra = f", {self.postfix}" if self.postfix else ""
        seconds = time.perf_counter() - self._t0
        if stopped:
            of = f"/{self.total}" if self.total else ""
            self._emit(f"{self.desc}: {stopped} at {self.n}{of} {self.unit} after {seconds:.1f} s{extra}")
            return
        self._emit(f"{self.desc}: done, {self.n} {self.unit} in {seconds:.1f} s{extra}")

    def _emit(self, text: str) -> None:
        """A line in the log where INFO messages reach a handler (the CLI's), else on stderr itself: a
        library call that asked for progress shows it either way."""
        _line(text, self.logger)

    def __enter__(self) -> ProgressLines:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        self.close(None if exc_type is None else f"stopped by {exc_type.__name__}")


class TerminalBar(ProgressLines):
    """A one-line bar on a terminal's stderr, redrawn in place at most every ``REDRAW_SECONDS``, cleared
    when it ends (``leave=True``: its last state stays)."""

    REDRAW_SECONDS = 0.1
    WIDTH = 20

    def __init__(self, total: int | None, desc: str, unit: str = "it", leave: bool = True,
                 **kwargs: Any) -> None:
        super().__init__(total, desc, unit)
        self.leave = leave
        self._drawn = 0.0
        self._draw(force=True)

    def _draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._drawn < self.REDRAW_SECONDS:
            return
        self._drawn = now
        elapsed = now - self._t0
        if self.total:
            done = min(1.0, self.n / self.total)
            bar = "#" * int(done * self.WIDTH)
            text = f"{self.desc}: {100 * done:3.0f}% |{bar:<{self.WIDTH}}| {self.n}/{self.total} {self.unit}"
        else:
            text = f"{self.desc}: {self.n} {self.unit}" if self.n else f"{self.desc}:"
        text += f" [{elapsed:.1f} s]" + (f" {self.postfix}" if self.postfix else "")
        sys.stderr.write("\r\x1b[K" + text)
        sys.stderr.flush()

    def update(self, n: int = 1) -> None:
        self.n += int(n)
        self._draw()

    def close(self, stopped: str | None = None) -> None:
        if self._closed:
            return
        self._closed = True
        if stopped:
            self.postfix = f"{self.postfix} {stopped}".strip()
        self._draw(force=True)
        sys.stderr.write("\n" if self.leave or stopped else "\r\x1b[K")
        sys.stderr.flush()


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

    def close(self, stopped: str | None = None) -> None:
        pass

    def __enter__(self) -> _NoProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def progress_bar(total: int | None, desc: str, unit: str = "it", enabled: bool = True, **tqdm_kwargs: Any
                 ) -> Any:
    """A :class:`TerminalBar` in a terminal, :class:`ProgressLines` elsewhere, a no-op when not
    ``enabled``. ``leave`` (the only tqdm keyword it knows): keep the finished bar on screen."""
    if not enabled:
        return _NoProgress()
    if interactive():
        return TerminalBar(total, desc, unit, leave=bool(tqdm_kwargs.get("leave", True)))
    return ProgressLines(total, desc, unit)


@contextlib.contextmanager
def phase(desc: str, enabled: bool = True) -> Iterator[None]:
    """A phase without a step count: one line when it starts and one when it ends (see the module
    docstring); in a terminal, a bar that shows the time elapsed."""
    if not enabled:
        yield
        return
    if interactive():
        with TerminalBar(None, desc, "", leave=True):
            yield
        return
    t0 = time.perf_counter()
    _line(f"{desc}: started", LOGGER)
    stop = threading.Event()

    def heartbeat() -> None:  # a line at least every EVERY_SECONDS while the phase runs
        while not stop.wait(EVERY_SECONDS):
            _line(f"{desc}: still running, {time.perf_counter() - t0:.0f} s", LOGGER)

    beat = threading.Thread(target=heartbeat, name="safe-nav-progress", daemon=True)
    beat.start()
    try:
        yield
    except BaseException as err:
        _line(f"{desc}: stopped by {type(err).__name__} after {time.perf_counter() - t0:.1f} s", LOGGER)
        raise
    finally:
        stop.set()
        beat.join()
    _line(f"{desc}: done in {time.perf_counter() - t0:.1f} s", LOGGER)


def note(text: str, enabled: bool = True) -> None:
    """One line of progress (as a phase's), e.g. the estimate of what is to come."""
    if enabled:
        _line(text, LOGGER)


def _line(text: str, logger: logging.Logger) -> None:
    if logger.isEnabledFor(logging.INFO) and logger.hasHandlers():
        logger.info(text)
    elif sys.stderr is not None:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()


__all__ = ["ProgressLines", "TerminalBar", "interactive", "note", "phase", "progress_bar"]
