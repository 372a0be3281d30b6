"""MissionStore: one mission folder, its segmented TinyDB log, and how it is read and committed.

Layout (schema 3, see harvest.store.segments): ``log.json`` is a small manifest (the mission record,
skipped inputs, and the current file of every block of frames and of the journal); ``log/`` holds the
blocks. Reading: :meth:`MissionStore.view` re-reads the manifest when it changed and reads blocks
lazily, from a cache keyed by file name (a file never changes once written). Writing:
:meth:`MissionStore.transaction` takes the inter-process lock, lets the caller change the state, then
writes each changed block under a new name and renames the new manifest over the old one: that rename
is the commit, so a commit is atomic however many blocks it touched, and a process killed before it
leaves only files no manifest names (removed at the next commit). The previous manifest stays as
``log.json.bak``; superseded files stay for harvest.store.files.GRACE_S, for readers of an older state.

A log written by an older harvest (one whole ``log.json``) is migrated on :meth:`open`, atomically:
the blocks are written first, then the manifest replaces the old file, which stays as
``log.json.schema2``. A view of an old log that cannot be migrated (a read-only copy) is built in
memory.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from harvest.atomic import atomic_write_bytes, fsync_files, sync_all
from harvest.store.files import LogFiles, collect, highest_commit, log_names, named_files, retire
from harvest.store.log_file import StoreError, encode, file_stamp, read_log, write_log
from harvest.store.schema import SCHEMA_VERSION, migrate, schema_version
from harvest.store.segments import (
    JOURNAL_EVENTS,
    LOG_DIR,
    SEGMENT_FRAMES,
    Digest,
    digest_file,
    events_file,
    frames_file,
    split_whole_log,
)
from harvest.store.transaction import Transaction
from harvest.store.view import MissionView, utc_now

LOCK_TIMEOUT_S = 60.0
__all__ = ["MissionStore", "MissionView", "StoreError", "Transaction", "utc_now"]


def _commit_number(manifest: dict) -> int:
    return int(_log_record(manifest).get("commit", 0))


def _log_record(manifest: dict) -> dict:
    return next(iter(manifest.get("log", {}).values()), {})


def _layout(commit: int, log_id: str | None = None, retired: list | None = None) -> dict:
    return {"1": {"commit": commit, "id": log_id or uuid.uuid4().hex, "segment_frames": SEGMENT_FRAMES,
                  "journal_events": JOURNAL_EVENTS, "retired": retired or [],
                  "about": "frames and detections in blocks under log/; this file names the current file of each"}}


class MissionStore:
    """A mission folder: ``log.json`` (the manifest), ``log/``, ``originals/``, ``crops/``."""

    LOG_NAME = "log.json"

    def __init__(self, root: str | Path, *, lock_timeout: float = LOCK_TIMEOUT_S):
        self.root = Path(root)
        self.log_path = self.root / self.LOG_NAME
        self.lock_timeout = lock_timeout
        self._lock = FileLock(str(self.root / ".log.lock"), timeout=lock_timeout)
        self._files = LogFiles(self.root)
        self._cached: tuple[tuple | None, MissionView] | None = None

    @property
    def originals(self) -> Path:
        return self.root / "originals"

    @property
    def crops(self) -> Path:
        return self.root / "crops"

    @property
    def name(self) -> str:
        """The name the workspace opens it by (its folder's), as a catalogue's PgMission has its own."""
        return self.root.name

    @classmethod
    def create(cls, root: str | Path, **mission: Any) -> MissionStore:
        """A new mission folder with its log; StoreError if a log is already there."""
        store = cls(root)
        store.root.mkdir(parents=True, exist_ok=True)
        store.originals.mkdir(exist_ok=True)
        store.crops.mkdir(exist_ok=True)
        (store.root / LOG_DIR).mkdir(exist_ok=True)
        with store._locked():
            if store.log_path.exists():
                raise StoreError(f"{store.log_path}: a mission log already exists")
            record = {"name": store.root.name, "created": utc_now(), **mission, "schema_version": SCHEMA_VERSION}
            write_log(store.log_path, {"mission": {"1": record}, "log": _layout(0), "segments": {},
                                       "journal": {}, "skipped": {}})
        return store

    @classmethod
    def open(cls, root: str | Path) -> MissionStore:
        """The mission at ``root``; a log of an older layout is migrated here, once, atomically (where
        the folder can be written: a read-only copy is read in memory)."""
        store = cls(root)
        if not store.log_path.is_file():
            raise StoreError(f"{store.log_path}: no mission log here")
        try:
            old = schema_version(read_log(store.log_path)) < SCHEMA_VERSION
        except StoreError:
            return store  # a broken log: every read and write names the problem, and it stays as it is
        if old:
            try:
                with store._locked():
                    store._manifest_for_write()
            except OSError:
                pass  # read-only, or no room: views of it are built in memory, and writes will say why
        return store

    def writer_lock(self) -> FileLock:
        """Held by the one process that adds frames (a recorder or an ingest) for its whole run.

        It lives beside the mission folder, so taking it creates nothing inside a mission that an
        import may yet refuse to create."""
        self.root.parent.mkdir(parents=True, exist_ok=True)
        return FileLock(str(self.root.parent / f".{self.root.name}.writer.lock"), timeout=0)

    def exists(self) -> bool:
        return self.log_path.is_file()

    # --- reading --------------------------------------------------------------------------------------
    def view(self) -> MissionView:
        """The committed state (the manifest is re-read only when it changed since the last call)."""
        stamp = file_stamp(self.log_path)
        if self._cached is not None and self._cached[0] == stamp:
            return self._cached[1]
        raw = read_log(self.log_path)
        if schema_version(raw) < SCHEMA_VERSION:
            manifest = self._manifest_in_memory(raw)
        else:
            manifest = self._checked(raw)
            self._files.bind(_log_record(manifest).get("id"))
        if self._cached is not None:  # parsed files neither this state nor the one before names: dropped
            self._files.keep_only(named_files(manifest) | named_files(self._cached[1]._manifest))
        view = MissionView(self.root, manifest, self._files)
        self._cached = (stamp, view)
        return view

    def _checked(self, manifest: dict) -> dict:
        migrate(manifest, str(self.log_path))  # refuses a newer schema
        for table in ("mission", "segments", "journal", "skipped"):
            manifest.setdefault(table, {})
        for table in ("segments", "journal"):
            for doc in manifest[table].values():
                if not (isinstance(doc, dict) and isinstance(doc.get("number"), int) and "file" in doc
                        and (table == "journal" or "digest" in doc)):
                    raise StoreError(f"{self.log_path}: a record of table {table!r} is not a block entry: {doc!r}")
        return manifest

    def _split(self, raw: dict) -> tuple[dict, dict[str, Any]]:
        """An older whole log as a manifest and its parsed pieces by file name (not written yet).
        Its commit number is past any file already in log/, so no name is ever reused."""
        log, _ = migrate(raw, str(self.log_path))
        blocks, journals = split_whole_log(log)
        commit = 1 + highest_commit(log_names(self.root))
        pieces: dict[str, Any] = {}
        segments, journal = {}, {}
        for n, block in enumerate(blocks):
            names = (frames_file(n, commit), digest_file(n, commit))
            pieces[names[0]], pieces[names[1]] = block, Digest(block.digest())
            segments[str(n + 1)] = {"number": n, "file": names[0], "digest": names[1], "counts": block.counts()}
        for n, part in enumerate(journals):
            pieces[events_file(n, commit)] = part
            journal[str(n + 1)] = {"number": n, "file": events_file(n, commit), "events": len(part.events)}
        mission = dict(next(iter(log.get("mission", {}).values()), {}))
        mission["schema_version"] = SCHEMA_VERSION
        manifest = {"mission": {"1": mission}, "log": _layout(commit), "segments": segments, "journal": journal,
                    "skipped": {str(k + 1): d for k, d in enumerate(log.get("skipped", {}).values())}}
        for table, docs in log.items():  # a table this harvest does not know stays, in the manifest
            if table not in ("mission", "frames", "detections", "skipped", "events"):
                manifest[table] = docs
        return manifest, pieces

    def _manifest_in_memory(self, raw: dict) -> dict:
        manifest, pieces = self._split(raw)
        self._files.bind(_log_record(manifest).get("id"))
        for name, parsed in pieces.items():
            self._files.put(name, parsed)
        return manifest

    def _manifest_for_write(self) -> dict:
        """The current manifest, under the lock; an older layout is migrated on disk first."""
        raw = read_log(self.log_path)
        if schema_version(raw) >= SCHEMA_VERSION:
            return self._checked(raw)
        manifest, pieces = self._split(raw)
        self._files.bind(_log_record(manifest).get("id"))
        for name, parsed in pieces.items():
            atomic_write_bytes(self.root / name, encode(_payload(parsed)), fsync=False)
            self._files.put(name, parsed)
        sync_all(self.root)  # every block on disk before the manifest that names them
        keep = self.log_path.with_name(self.log_path.name + ".schema2")
        if not keep.exists():
            try:
                os.link(self.log_path, keep)
            except OSError:  # no hard links on this file system
                atomic_write_bytes(keep, self.log_path.read_bytes())
        write_log(self.log_path, manifest)
        self._cached = None
        return manifest

    # --- writing --------------------------------------------------------------------------------------
    @contextmanager
    def transaction(self) -> Iterator[Transaction]:
        """Lock, read the latest state, yield it for changes, commit atomically on success.

        An exception inside the block discards every change: no file is touched.
        """
        with self._locked():
            before = self._manifest_for_write()
            self._files.bind(_log_record(before).get("id"))
            tx = Transaction(self.root, before, self._files)
            yield tx
            if tx.changed:
                self._commit(tx, before)

    def _commit(self, tx: Transaction, before: dict) -> None:
        (self.root / LOG_DIR).mkdir(exist_ok=True)
        listed = log_names(self.root)
        commit = 1 + max(_commit_number(before), highest_commit(listed))  # no name is reused
        names, journal_names = {}, {}
        written = []
        for n, block in tx.changed_blocks().items():
            names[n] = (frames_file(n, commit), digest_file(n, commit))
            written += [(names[n][0], block, block.tables()), (names[n][1], tx.new_digest(n), None)]
        for n, part in tx.changed_journals().items():
            journal_names[n] = events_file(n, commit)
            written.append((journal_names[n], part, part.tables()))
        manifest = tx.manifest_after(names, journal_names)
        old_log = _log_record(before)
        retired, keep = retire(before, manifest, list(old_log.get("retired") or []))
        manifest["log"] = _layout(commit, old_log.get("id"), retired)
        for name, parsed, tables in written:
            payload = encode(tables if tables is not None else _payload(parsed))
            atomic_write_bytes(self.root / name, payload, fsync=False)
        fsync_files([self.root / name for name, _, _ in written])  # on disk before the manifest names them
        write_log(self.log_path, manifest)  # the commit
        for name, parsed, _ in written:
            self._files.put(name, parsed)
        self._cached = None
        collect(self.root, keep, listed)  # on disk, retired files stay GRACE_S for older readers;
        self._files.keep_only(named_files(manifest) | named_files(before))  # in memory, as view() keeps them

    def locked(self):
        """The log's lock, for small files that must change with it in step (harvest.store.claims)."""
        return self._locked()

    @contextmanager
    def _locked(self):
        try:
            with self._lock:
                yield
        except Timeout:
            raise StoreError(
                f"{self.log_path}: locked by another process for over {self.lock_timeout:g} s"
            ) from None


def _payload(parsed) -> Any:
    """What a piece is on disk: a TinyDB file (tables of doc-id -> record), readable by TinyDB itself."""
    if isinstance(parsed, Digest):
        return {"digest": {str(k + 1): row for k, row in enumerate(parsed.rows)}}
    return parsed.tables()
