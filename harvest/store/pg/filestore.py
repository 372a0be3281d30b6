"""The catalogue's file store: the originals of every mission, on a path every station and app server
can reach (a shared disk, an NFS or SMB mount).

Layout: ``<DIR>/originals/<sha256>.<ext>``, as in a mission folder, so a frame's ``original``
(``originals/<sha256>.<ext>``) names its file under the store's root as it does under a mission's;
whatever opens ``root / frame.original`` works on both. A frame is content-addressed, so an original two
missions share is one file.

An original arrives atomically and checked: its bytes are hashed on the way (they must be the frame's
sha256, else the folder's copy is damaged and nothing is written), written to a staging folder of this
process on the same disk, fsynced, renamed into ``originals/`` (a reader sees the whole file or none),
and read back there and hashed again: a network share that lost or changed bytes is caught before the
catalogue names the file. A process killed mid-copy leaves only its staging folder,
``.incoming/<host>.<pid>/``, which the next sync from this host removes once that pid is gone.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import shutil
import socket
from dataclasses import dataclass
from pathlib import Path

from harvest.store.log_file import StoreError

ORIGINAL = re.compile(r"^originals/([0-9a-f]{64})(\.[A-Za-z0-9]{1,10})?$")
CHUNK = 1 << 20


@dataclass(frozen=True)
class Arrived:
    sha256: str
    path: str  # relative to the store's root: originals/<sha256>.<ext>
    size: int
    copied: bool  # False: the file was already there (another station's, or a killed run's), and checked


def original_name(original: str, frame_id: str) -> str:
    """A frame's ``original`` as the store keeps it; StoreError when it is not ``originals/<frame_id>.<ext>``
    (a hand-edited log could name any path: none is followed out of the folder)."""
    m = ORIGINAL.match(original or "")
    if m is None or m.group(1) != frame_id:
        raise StoreError(f"frame {frame_id[:12]}: its original {original!r} is not originals/<its sha256>.<ext>")
    return original


def _sha256_of(path: Path) -> tuple[str, int]:
    h, size = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while chunk := f.read(CHUNK):
            h.update(chunk)
            size += len(chunk)
    return h.hexdigest(), size


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class FileStore:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self._staging: Path | None = None

    @property
    def originals(self) -> Path:
        return self.root / "originals"

    def check(self) -> None:
        """The store is a folder this process can write (made when missing)."""
        try:
            self.originals.mkdir(parents=True, exist_ok=True)
            (self.root / ".incoming").mkdir(exist_ok=True)
        except OSError as exc:
            raise StoreError(f"the catalogue's file store {self.root}: cannot write there ({exc.strerror or exc})") from None
        if not os.access(self.originals, os.W_OK | os.X_OK):
            raise StoreError(f"the catalogue's file store {self.root}: originals/ is not writable by this user")

    def _stage(self) -> Path:
        if self._staging is None:
            host = socket.gethostname()
            incoming = self.root / ".incoming"
            for entry in incoming.glob(f"{glob_escape(host)}.*"):  # what killed runs of this host left
                pid = entry.name.rsplit(".", 1)[-1]
                if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
                    shutil.rmtree(entry, ignore_errors=True)
            self._staging = incoming / f"{host}.{os.getpid()}"
            self._staging.mkdir(exist_ok=True)
        return self._staging

    def close(self) -> None:
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None

    def put(self, wanted: list[tuple[str, str, Path]]) -> tuple[list[Arrived], list[str]]:
        """Bring each ``(sha256, original, source file)`` into the store; returns what arrived and a
        problem line for each that did not (the frame waits for the next sync)."""
        arrived: list[Arrived] = []
        problems: list[str] = []
        staged: list[tuple[str, str, Path, int]] = []
        for sha, original, source in wanted:
            dest = self.root / original
            if dest.is_file():
                found, size = _sha256_of(dest)
                if found == sha:
                    arrived.append(Arrived(sha, original, size, False))
                    continue
            try:
                tmp, size = self._copy(sha, source)
            except (OSError, StoreError) as exc:
                problems.append(str(exc) if isinstance(exc, StoreError) else f"{source}: {exc.strerror or exc}")
                continue
            staged.append((sha, original, tmp, size))
        for _, original, tmp, _ in staged:
            os.replace(tmp, self.root / original)
        if staged:
            _fsync_dir(self.originals)
        for sha, original, _, size in staged:
            found, _ = _sha256_of(self.root / original)
            if found != sha:
                with contextlib.suppress(OSError):
                    (self.root / original).unlink()
                problems.append(f"{self.root / original}: arrived as sha256 {found[:12]}, not {sha[:12]}; removed "
                                "(the file store lost or changed bytes: check the share)")
                continue
            arrived.append(Arrived(sha, original, size, True))
        return arrived, problems

    def _copy(self, sha: str, source: Path) -> tuple[Path, int]:
        h, size = hashlib.sha256(), 0
        tmp = self._stage() / f"{sha}.part"
        with open(source, "rb") as src, open(tmp, "wb") as out:
            while chunk := src.read(CHUNK):
                h.update(chunk)
                out.write(chunk)
                size += len(chunk)
            out.flush()
            if h.hexdigest() != sha:
                out.close()
                tmp.unlink()
                raise StoreError(f"{source}: its bytes are sha256 {h.hexdigest()[:12]}, not the frame's {sha[:12]}: "
                                 "the folder's copy of this original is damaged; it was not sent")
            os.fsync(out.fileno())
        return tmp, size


def glob_escape(text: str) -> str:
    return re.sub(r"([*?\[])", r"[\1]", text)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
