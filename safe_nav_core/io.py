"""Atomic file writes: write to a temporary file in the target's folder, then ``os.replace`` it.

An interrupted run (Ctrl-C, a crash, a full disk) therefore never leaves a half-written model, data
set or checkpoint behind: the target is either the old complete file or the new complete file.

``tempfile`` creates its files with mode 0600 and its folders with 0700, whatever the umask; the files
and folders written here get the modes a plain ``open()`` / ``mkdir()`` would give them (0666 / 0777
less the user's umask), so artefacts shared with a team stay readable by it.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


def current_umask() -> int:
    """The process's umask (read by setting it and putting it straight back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def new_dir(parent: str | os.PathLike[str], prefix: str) -> Path:
    """A fresh, empty folder in ``parent`` (created) with the mode ``mkdir`` gives: 0777 less the umask."""
    Path(parent).mkdir(parents=True, exist_ok=True)
    path = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    path.chmod(0o777 & ~current_umask())
    return path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it is renamed onto ``path``.

    ``suffix`` is the temporary file's suffix (default: the target's), for writers that insist on an
    extension (``np.savez`` appends ``.npz``, SB3's ``save`` appends ``.zip`` when it is missing).
    On an exception the temporary file is removed and the target is left untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(
        dir=target.parent, prefix=f".{target.name}.", suffix=(target.suffix if suffix is None else suffix)
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if tmp.exists():
            os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write(
    path: str | os.PathLike[str], writer: Callable[[Path], Any], suffix: str | None = None
) -> Path:
    """Call ``writer(tmp_path)`` and atomically move the result onto ``path``; return ``path``."""
    with atomic_path(path, suffix=suffix) as tmp:
        writer(tmp)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")
