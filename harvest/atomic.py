"""Atomic file writes: a reader sees the old file or the new one, never half of either.

Write to a temporary file in the same folder, fsync it, then ``os.replace`` it over the target (atomic
on POSIX and Windows), and fsync the folder so the rename survives a power cut.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import itertools
import os
import sys
from pathlib import Path

FILE_MODE = 0o666
"""Written files get the usual mode (less the umask), so the app and other users can read them."""
_counter = itertools.count()


def atomic_write_bytes(path: str | Path, data: bytes, *, fsync: bool = True, mode: int | None = None) -> Path:
    """Replace ``path`` with ``data`` atomically, creating the parent folder if needed.

    ``fsync=False`` keeps the rename atomic but leaves flushing to the caller: the recorder writes
    many images that way and calls :func:`sync_all` once before committing the log that names them.
    ``mode`` (0o600 for the accounts) is set on the file before it takes the name, so the contents are
    never readable by others, not even for a moment.
    """
    path = Path(path)
    try:
        fd, tmp = _open_temp(path, FILE_MODE if mode is None else mode)
    except OSError as exc:  # no inode or no room for the temp file
        raise naming(exc, path) from exc
    try:
        with os.fdopen(fd, "wb") as fh:
            if mode is not None:
                with contextlib.suppress(OSError):  # exFAT / FAT keep no modes: the caller checks
                    os.fchmod(fh.fileno(), mode)  # whatever the umask
            fh.write(data)
            fh.flush()
            if fsync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise naming(exc, path) from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_dir(path.parent)
    return path


def naming(exc: OSError, path: str | Path) -> OSError:
    """``exc`` as an error about ``path``, the file meant: a write that fails on a full disk names no
    file, and a failed temp file or rename names the temp. Same errno, so the same OSError subclass."""
    if exc.errno is None:
        return exc
    return OSError(exc.errno, exc.strerror or str(exc), str(path))


def _open_temp(path: Path, mode: int = FILE_MODE) -> tuple[int, str]:
    """A new temp file beside ``path`` (same file system, so the rename is atomic), created exclusively.

    Cheaper than tempfile.mkstemp, which matters when a recorder writes thousands of small crops.
    """
    for attempt in range(100):
        tmp = str(path.parent / f".{path.name}.{os.getpid()}.{next(_counter)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode), tmp
        except FileExistsError:
            continue
        except FileNotFoundError:
            if attempt:
                raise
            path.parent.mkdir(parents=True, exist_ok=True)
    raise FileExistsError(f"{path}: cannot create a temporary file beside it")


def fsync_files(paths) -> None:
    """Flush files written with ``fsync=False``, then each of their folders once: cheaper than one
    fsync'd write per file when a commit writes a few files into one folder."""
    folders = []
    for path in paths:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        if Path(path).parent not in folders:
            folders.append(Path(path).parent)
    for folder in folders:
        _fsync_dir(folder)


def sync_all(folder: str | Path) -> None:
    """Flush every file written to ``folder``'s file system to disk: one call instead of one fsync per
    image. On Linux that is ``syncfs``, so the cost is this file system's own writes, not every disk's:
    ``os.sync`` waited, too, for whatever a training run or a database beside the recorder had just
    written elsewhere, and a stopped recording's last commit with it. Elsewhere it is ``os.sync``."""
    syncfs = _syncfs()
    if syncfs is None:
        os.sync()
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        if syncfs(fd) != 0:
            os.sync()  # a file system that refuses it: the whole machine's, as before
    finally:
        os.close(fd)


@functools.cache
def _syncfs():
    """libc's ``syncfs`` (Linux), or None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None).syncfs
    except (OSError, AttributeError):
        return None


def atomic_write_text(path: str | Path, text: str, *, mode: int | None = None) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"), mode=mode)


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
