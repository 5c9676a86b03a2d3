"""Bounded reads of zip archives and ``.npz`` files: every member is sized from its header first.

A small file can declare, or inflate to, gigabytes: a deflated member of zeros grows a thousandfold, and
an ``.npy`` header can announce any shape. Every reader here therefore checks, before it decompresses or
allocates anything,

- the member's uncompressed size in the zip's central directory against a limit the caller derives from
  the shape it expects (Python's ``zipfile`` never inflates a member past that recorded size);
- for an ``.npy`` member, the dtype (plain numbers only, never objects) and the shape in its header
  against the expected ones, and the recorded size against the header's ``shape x itemsize``;

and reads only the members it is asked for. Every refusal is a ``ValueError`` naming the file, the member
and the limit.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

NPY_HEADER_BYTES = 65536  # an .npy header (magic, version, dict) is well under this
MAX_ARCHIVE_MEMBERS = 4096  # a report .npz holds a dozen arrays, an SB3 zip a handful of files


MAX_JSON_BYTES = 64 * 2**20  # a configuration or bound file is a few kB


def regular_file(path: str | os.PathLike[str], what: str, max_bytes: int | None = None) -> bool:
    """Whether ``path`` is a regular file (links followed): ``True``; ``False`` when nothing is there.

    Anything else is a ``ValueError`` naming the file and what it is instead: a FIFO, a device (a link
    to ``/dev/zero`` reads forever), a folder, a socket, a link to nothing; so is a file of more than
    ``max_bytes``. A loader then never blocks on a FIFO or reads an endless device, and never reports
    such a path as "not found"."""
    import stat

    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        if p.is_symlink():
            raise ValueError(f"{p}: the {what} is a link to a missing file ({os.readlink(p)})") from None
        return False
    except OSError as err:
        raise ValueError(f"{p}: the {what} cannot be read ({err})") from err
    if not stat.S_ISREG(st.st_mode):
        kind = ("a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a socket"
                if stat.S_ISSOCK(st.st_mode) else "not a plain file")
        target = f" (it links to {os.path.realpath(p)})" if p.is_symlink() else ""
        raise ValueError(f"{p}: the {what} is {kind}{target}, not a regular file: replace it with the file")
    if max_bytes is not None and st.st_size > max_bytes:
        raise ValueError(f"{p}: the {what} is {_fmt(st.st_size)}, more than the {_fmt(max_bytes)} such a "
                         "file holds")
    return True


def _fmt(n: int) -> str:
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} B"


def open_zip(path: str | os.PathLike[str], what: str) -> zipfile.ZipFile:
    """``path`` as a zip archive with at most ``MAX_ARCHIVE_MEMBERS`` members (``ValueError`` otherwise)."""
    try:
        zf = zipfile.ZipFile(path)
    except (OSError, zipfile.BadZipFile, ValueError) as err:
        raise ValueError(f"{path}: not a readable {what} ({type(err).__name__}: {err})") from err
    if len(zf.infolist()) > MAX_ARCHIVE_MEMBERS:
        n = len(zf.infolist())
        zf.close()
        raise ValueError(f"{path}: the {what} has {n} members (at most {MAX_ARCHIVE_MEMBERS} are read)")
    return zf


def member_info(zf: zipfile.ZipFile, name: str, max_bytes: int, path: str | os.PathLike[str],
                what: str) -> zipfile.ZipInfo:
    """The header of member ``name``, refused when its recorded size exceeds ``max_bytes``."""
    try:
        info = zf.getinfo(name)
    except KeyError as err:
        raise ValueError(f"{path}: the {what} has no member {name!r}") from err
    if info.file_size > max_bytes:
        raise ValueError(
            f"{path}: member {name!r} of the {what} would inflate to {_fmt(info.file_size)}, more than the "
            f"{_fmt(max_bytes)} its expected contents need: refused before decompressing it")
    return info


def read_member(path: str | os.PathLike[str], name: str, max_bytes: int, what: str) -> bytes:
    """The bytes of member ``name`` of the zip ``path``, at most ``max_bytes`` (checked on its header)."""
    with open_zip(path, what) as zf:
        info = member_info(zf, name, max_bytes, path, what)
        try:
            return zf.read(info)
        except (OSError, zipfile.BadZipFile, EOFError, ValueError) as err:  # a bad CRC, a cut stream
            raise ValueError(f"{path}: member {name!r} of the {what} is corrupt ({err})") from err


def _npy_header(fp, path: Path, name: str) -> tuple[tuple[int, ...], bool, np.dtype]:
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fp, max_header_size=NPY_HEADER_BYTES)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = fmt.read_array_header_2_0(fp, max_header_size=NPY_HEADER_BYTES)
        else:
            raise ValueError(f"unknown .npy version {version}")
    except (ValueError, EOFError, OSError, SyntaxError) as err:
        raise ValueError(f"{path}: array {name!r} has no readable .npy header ({err})") from err
    return tuple(int(s) for s in shape), bool(fortran), np.dtype(dtype)


def read_npz(
    path: str | os.PathLike[str],
    expected: Mapping[str, tuple[tuple[int, ...], str]],
    what: str = "array file",
) -> dict[str, np.ndarray]:
    """The arrays ``expected`` (``name -> (shape, dtype kinds)``, e.g. ``((201, 201), "f")``) of the
    ``.npz`` at ``path``, and nothing else: each member's recorded size, its header's dtype (one of the
    kinds, never an object) and shape are checked before its data are read. Other members are left
    unread. A missing array, a wrong shape or dtype, a size past the expected one: ``ValueError``."""
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    with open_zip(path, what) as zf:
        names = set(zf.namelist())
        for name, (shape, kinds) in expected.items():
            member = f"{name}.npy"
            if member not in names:
                raise ValueError(f"{path}: the array {name!r} is missing")
            count = int(np.prod(shape, dtype=np.int64))
            limit = count * 16 + NPY_HEADER_BYTES  # the widest plain number is 16 bytes
            info = member_info(zf, member, limit, path, what)
            try:
                with zf.open(info) as fp:
                    got, fortran, dtype = _npy_header(fp, path, name)
                    if dtype.hasobject or dtype.kind not in kinds or dtype.itemsize > 16:
                        raise ValueError(f"{path}: array {name!r} has dtype {dtype}, expected kind {kinds!r}")
                    if got != tuple(shape):
                        raise ValueError(f"{path}: array {name!r} has shape {got}, expected {tuple(shape)}")
                    arr = np.empty(count, dtype=dtype)
                    view, done = memoryview(arr).cast("B"), 0
                    while done < len(view):
                        n = fp.readinto(view[done:])
                        if not n:
                            break
                        done += n
            except (OSError, zipfile.BadZipFile, EOFError) as err:
                raise ValueError(f"{path}: array {name!r} is corrupt ({err})") from err
            if done != arr.nbytes:
                raise ValueError(f"{path}: array {name!r} is cut short ({done} of {arr.nbytes} bytes)")
            out[name] = arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)
    return out


def npz_members(path: str | os.PathLike[str], what: str = "array file") -> list[str]:
    """The array names of an ``.npz`` (from its directory only; nothing is read)."""
    with open_zip(path, what) as zf:
        return [n[:-4] for n in zf.namelist() if n.endswith(".npy")]


__all__ = ["MAX_ARCHIVE_MEMBERS", "MAX_JSON_BYTES", "member_info", "npz_members", "open_zip", "read_member",
           "read_npz", "regular_file"]
