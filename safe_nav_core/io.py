"""Atomic file writes: write to a temporary file in the target's folder, then ``os.replace`` it.

An interrupted run (Ctrl-C, a crash, a full disk) therefore never leaves a half-written model, data
set or checkpoint behind: the target is either the old complete file or the new complete file.

``tempfile`` creates its files with mode 0600 and its folders with 0700, whatever the umask; the files
and folders written here get the modes a plain ``open()`` / ``mkdir()`` would give them (0666 / 0777
less the user's umask), so artefacts shared with a team stay readable by it.

A folder of results (a verification report and its figures, a run's safe set) is written the same way:
``folder_swap(out)`` yields a fresh sibling folder, and only once everything is written there it replaces
``out`` whole, under an exclusive lock on the parent folder, so that processes writing the same folder at
once replace it one after the other (the last one wins) instead of failing half-way or mixing files.
``folder_swap(out, carry=names)`` starts the fresh folder with those entries of ``out`` (hard links), for
a folder that several steps fill one after the other. Where other writers add files and folders beside
it at the same time (a run folder), ``move_in(tmp, folder)`` moves a complete folder's entries in under
the same lock instead, the ``last`` of them (a cache record) after all the others.

Every temporary name carries the id of the process that made it (``.<name>.pid<id>.<random>``): a
process killed before it could clean up (SIGKILL, a power cut) leaves such an entry behind, and
``sweep_stale(folder)`` removes the ones whose process is gone (or was started after the entry was made:
the id was reused), never one of a live writer.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable, Collection, Iterator
from pathlib import Path
from typing import Any

_STALE = re.compile(r"^\..+\.pid(\d+)\.")


def _tmp_prefix(name: str) -> str:
    """The prefix of a temporary entry for ``name``: hidden, with this process's id (``sweep_stale``)."""
    return f".{name}.pid{os.getpid()}."


def _owner_alive(pid: int, made: float) -> bool:
    """Whether the process ``pid`` that made an entry at time ``made`` still runs (a process of that id
    started after the entry is another one)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    started = _process_start(pid)
    return started is None or started <= made + 1.0


def _process_start(pid: int) -> float | None:
    """When the process ``pid`` started (seconds since the epoch), from Linux's ``/proc``; None where that
    cannot be read (then it is taken to be the entry's maker)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        boot = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime "))
        return boot + int(fields[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def sweep_stale(folder: str | os.PathLike[str], min_age: float = 0.0) -> list[Path]:
    """Remove the temporary entries (files and folders) in ``folder`` left by processes that are gone
    (module docstring), at least ``min_age`` seconds old; returns what was removed."""
    removed = []
    folder = Path(folder)
    if not folder.is_dir():
        return removed
    now = time.time()
    for entry in folder.iterdir():
        match = _STALE.match(entry.name)
        if match is None:
            continue
        try:
            made = entry.lstat().st_mtime
        except OSError:
            continue
        if now - made < min_age or _owner_alive(int(match.group(1)), made):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                entry.unlink()
        removed.append(entry)
    return removed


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
        dir=target.parent, prefix=_tmp_prefix(target.name),
        suffix=(target.suffix if suffix is None else suffix)
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if tmp.exists():
            os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, target)
    except BaseException as err:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if _write_failed(err):
            free = shutil.disk_usage(target.parent).free / 2**20
            message = (f"cannot write {target}: writing failed ({_one_line(err)}) with {free:.0f} MiB free "
                       "on its disk: is the disk full (or a file size limit set)? Free some space and run "
                       f"the command again; the previous {target.name}, if any, is unchanged")
            raise OSError(getattr(err, "errno", None) or errno.ENOSPC, message) from err
        raise


_WRITE_ERRNOS = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)


def _write_failed(err: BaseException) -> bool:
    """A write that failed for want of space: ENOSPC/EFBIG/EDQUOT, or torch's zip writer failing
    (``inline_container.cc``: "PytorchStreamWriter failed writing file", "unexpected pos")."""
    if isinstance(err, OSError) and err.errno in _WRITE_ERRNOS:
        return True
    text = str(err)
    return isinstance(err, RuntimeError) and ("PytorchStreamWriter" in text or "inline_container" in text)


def _one_line(err: BaseException) -> str:
    first = str(err).strip().splitlines()
    return f"{type(err).__name__}: {first[0][:200] if first else ''}"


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


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes, read in 1 MiB blocks (a cache stamp's inputs and outputs, the
    policy file a closed-loop bound file was made for)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``folder`` itself (no lock file is left behind); a no-op where the
    platform has no ``fcntl``."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover (not POSIX)
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def swap_in_dir(tmp: str | os.PathLike[str], out: str | os.PathLike[str]) -> Path:
    """Replace the folder ``out`` by the complete folder ``tmp`` (a sibling of it); returns ``out``.

    The old folder is moved aside under a unique name, ``tmp`` renamed onto ``out`` and the old one
    removed, all under an exclusive lock on the parent folder: two processes swapping in the same
    ``out`` at once never fail with "Directory not empty" and never leave a mix of both."""
    tmp, out = Path(tmp), Path(out)
    with _locked(out.parent):
        _swap_unlocked(tmp, out)
    return out


def _swap_unlocked(tmp: Path, out: Path) -> None:
    """:func:`swap_in_dir` without the lock (its caller holds the lock on ``out.parent``)."""
    old = None
    if out.exists() or out.is_symlink():
        old = out.with_name(f"{_tmp_prefix(out.name)}old-{uuid.uuid4().hex[:12]}")
        out.rename(old)
    try:
        tmp.rename(out)
    except BaseException:
        if old is not None:
            old.rename(out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _link_or_copy(src: str, dst: str) -> None:
    """``dst`` a hard link of the file ``src`` (no bytes copied), or a copy where links fail."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _carry(src: Path, dst: Path, names: Collection[str]) -> None:
    """Put the entries ``names`` of the folder ``src`` into ``dst``: files as hard links (every writer
    here replaces a file, never edits it in place, so the link keeps the old bytes), folders as trees of
    links, symbolic links as links to the same target."""
    for name in names:
        item = src / name
        if item.is_symlink():
            os.symlink(os.readlink(item), dst / name)
        elif item.is_dir():
            shutil.copytree(item, dst / name, symlinks=True, copy_function=_link_or_copy)
        elif item.exists():
            _link_or_copy(str(item), str(dst / name))


@contextlib.contextmanager
def folder_swap(out: str | os.PathLike[str], carry: Collection[str] = ()) -> Iterator[Path]:
    """Yield a fresh sibling folder of ``out``; when the block ends without an exception it replaces
    ``out`` whole (:func:`swap_in_dir`), otherwise it is removed and ``out`` is left as it was.

    The fresh folder starts empty, or with the entries ``carry`` of ``out`` (those that exist): the
    files that other steps wrote there, kept beside what this block writes."""
    out = Path(out)
    tmp = new_dir(out.parent, prefix=_tmp_prefix(out.name))
    try:
        if carry and out.is_dir():
            _carry(out, tmp, carry)
        yield tmp
        swap_in_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def move_in(tmp: str | os.PathLike[str], folder: str | os.PathLike[str], last: Collection[str] = ()
            ) -> list[Path]:
    """Move every entry of the complete folder ``tmp`` into ``folder`` (created if needed), replacing
    the entries of the same name (a file by ``os.replace``, a folder whole), under the exclusive lock on
    ``folder`` that :func:`swap_in_dir` takes for its subfolders; returns the moved paths.

    For a folder that other writers fill at the same time (a run folder, beside its report folders): the
    entries written elsewhere stay. The entries ``last`` are moved after all the others, so a record of
    what was written (a cache stamp) never appears before what it records."""
    tmp, folder = Path(tmp), Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    names = sorted(p.name for p in tmp.iterdir())
    order = [n for n in names if n not in last] + [n for n in names if n in last]
    moved = []
    with _locked(folder):
        for name in order:
            src, dst = tmp / name, folder / name
            if src.is_dir() and not src.is_symlink():
                _swap_unlocked(src, dst)
            else:
                os.replace(src, dst)
            moved.append(dst)
    return moved
