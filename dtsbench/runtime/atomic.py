"""Atomic file writes: a temporary file in the same folder, then ``os.replace`` over the target.

A reader never sees a half-written file; a refused write raises ``OutputError`` naming the target
and leaves no temporary file. Only a regular file is ever replaced: a device, pipe, socket, folder
or symbolic link is refused (as root, ``--out /dev/null`` would replace the device node).
``output_folder`` makes an output folder; ``folder_lock`` holds it for one process at a time;
``sha256`` is the content hash by which records and resume fingerprints name a file.
"""
from __future__ import annotations

import hashlib
import os
import stat
import tempfile
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Callable, Iterator

from dtsbench.errors import OutputError


@contextmanager
def atomic_path(path: "str | os.PathLike[str]") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` (with the usual
    permissions, 0666 less the umask, not mkstemp's 0600), on error it goes."""
    path = Path(path)
    output_folder(path.parent)
    replaceable(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise OutputError(path, f"cannot be written: {_reason(exc)}") from exc
    try:
        yield Path(tmp)
        mask = os.umask(0)   # read back at once: os.umask only reads by setting
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        replaceable(path)
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(path, f"cannot be written: {_reason(exc)}") from exc
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def replaceable(path: "str | os.PathLike[str]") -> None:
    """Refuse (``OutputError``) a ``path`` that exists and is not a regular file."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(path, f"cannot be written: {_reason(exc)}") from exc
    if stat.S_ISREG(mode):
        return
    kind = ("a folder" if stat.S_ISDIR(mode) else "a symbolic link" if stat.S_ISLNK(mode)
            else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
            else "a named pipe" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "not a file")
    raise OutputError(path, f"exists and is {kind}, not a regular file: refusing to replace it; give another path")


def fsync_folder(path: "str | os.PathLike[str]") -> None:
    """fsync a folder, so that the renames into it survive a crash (a no-op where unsupported)."""
    with suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


def output_folder(path: "str | os.PathLike[str]") -> Path:
    """Make the output folder ``path`` (and its parents), or refuse it in one ``OutputError`` line."""
    path = Path(path)
    if path.is_dir():
        return path
    if path.exists() or path.is_symlink():
        raise OutputError(path, "exists and is not a folder: give a folder for the outputs")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocker = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
        if blocker is not None:
            raise OutputError(blocker, f"exists and is not a folder, so {path} cannot be made below it") from None
        raise OutputError(path, "a part of this path is a file, not a folder") from None
    except OSError as exc:
        raise OutputError(path, f"cannot create the output folder: {_reason(exc)}") from exc
    return path


LOCK_NAME = ".dtsbench.lock"
_held: dict[str, list] = {}  # real path -> [open lock file, depth]: the lock is reentrant in a process


@contextmanager
def folder_lock(folder: "str | os.PathLike[str]", what: str = "--out") -> Iterator[Path]:
    """Hold the output folder ``folder`` (made if need be) for this process, or refuse in one line.

    An exclusive ``flock`` on ``folder/.dtsbench.lock`` (holding the pid, for the message), which
    the kernel drops when the process ends; reentrant. A folder made here that holds only the lock
    file when released (a run that failed before writing) is removed again.
    """
    created = not os.path.lexists(folder)
    folder = output_folder(folder)
    key = os.path.realpath(folder)
    if key in _held:
        _held[key][1] += 1
        try:
            yield folder
        finally:
            _held[key][1] -= 1
        return
    try:
        import fcntl
    except ImportError:  # no flock (Windows): no lock
        yield folder
        return
    lock_path = folder / LOCK_NAME
    try:
        fh = open(lock_path, "a+")
    except OSError as exc:
        raise OutputError(lock_path, f"cannot create the lock file of this output folder: {_reason(exc)}") from exc
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        holder = fh.read().strip() or "?"
        fh.close()
        raise OutputError(folder, f"another dtsbench run (pid {holder}) is writing into this folder; wait for it to "
                                  f"finish or give another {what}") from None
    except OSError as exc:
        fh.close()
        raise OutputError(lock_path, f"cannot lock it: {_reason(exc)}") from exc
    with suppress(OSError):  # the pid is only for the message; the lock holds without it
        fh.seek(0)
        fh.truncate()
        fh.write(f"{os.getpid()}\n")
        fh.flush()
    _held[key] = [fh, 1]
    try:
        yield folder
    finally:
        del _held[key]
        with suppress(OSError):
            if created and os.listdir(folder) == [LOCK_NAME]:
                os.unlink(lock_path)  # while still held: no other run can be using it
                os.rmdir(folder)
        fh.close()  # releases the flock


def atomic_write_with(path: "str | os.PathLike[str]", write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)`` and move the result over ``path`` atomically."""
    with atomic_path(path) as tmp:
        write(tmp)
    return Path(path)


def write_file(path: "str | os.PathLike[str]", data: bytes, *, fsync: bool = False) -> None:
    """Write ``data`` to ``path`` in place (``fsync`` for results that must survive a crash)."""
    with open(path, "wb") as fh:
        fh.write(data)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_bytes(path: "str | os.PathLike[str]", data: bytes, *, fsync: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (``fsync`` first for results that must survive a crash)."""
    return atomic_write_with(path, lambda tmp: write_file(tmp, data, fsync=fsync))


def atomic_write_text(path: "str | os.PathLike[str]", text: str, *, fsync: bool = False) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"), fsync=fsync)


def sha256(path: "str | os.PathLike[str]") -> str:
    """The SHA-256 hex digest of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
