"""MissionStore: one mission folder, its TinyDB log, and the queries the recorder, CLI and app need.

Reading: :meth:`MissionStore.view` parses the committed ``log.json`` (no lock needed: files are only
ever replaced whole) and returns a :class:`MissionView` with indices built once per state.
Writing: :meth:`MissionStore.transaction` takes the inter-process lock, reads the current state,
lets the caller change it through TinyDB, and commits with one atomic file write. A batch of many
frames is one transaction, so recording costs one rewrite per batch, not one per frame.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout
from tinydb import TinyDB
from tinydb.storages import Storage

from harvest.clock import utc_iso
from harvest.store.log_file import StoreError, file_stamp, read_log, write_log
from harvest.store.schema import SCHEMA_VERSION, TABLES, migrate
from harvest.types import Detection, Frame, FrameStatus, Kind

LOCK_TIMEOUT_S = 60.0


def utc_now() -> str:
    """Now, in harvest's one time format (harvest.clock)."""
    return utc_iso()


class _DictStorage(Storage):
    """TinyDB storage over a dict we read and write ourselves (atomically, under the lock)."""

    def __init__(self, data: dict):
        super().__init__()
        self.data = data
        self.dirty = False

    def read(self):
        return self.data

    def write(self, data) -> None:
        self.data = data
        self.dirty = True


def _tinydb(data: dict) -> TinyDB:
    return TinyDB(data, storage=_DictStorage)


class MissionView:
    """Queries over one state of a mission log. Records are plain dicts (the stored JSON)."""

    def __init__(self, root: Path, db: TinyDB):
        self.root = root
        self._db = db

    # --- records ------------------------------------------------------------------------------
    @cached_property
    def mission(self) -> dict:
        docs = self._db.table("mission").all()
        return dict(docs[0]) if docs else {}

    @cached_property
    def _frames(self) -> list[dict]:
        return [dict(d) for d in self._db.table("frames").all()]

    @cached_property
    def _frame_index(self) -> dict[str, dict]:
        return {f["frame_id"]: f for f in self._frames}

    @cached_property
    def _detections(self) -> list[dict]:
        return [dict(d) for d in self._db.table("detections").all()]

    @cached_property
    def _detections_by_frame(self) -> dict[str, list[dict]]:
        out: dict[str, list[dict]] = {}
        for d in self._detections:
            out.setdefault(d["frame_id"], []).append(d)
        return out

    @cached_property
    def _detection_index(self) -> dict[str, dict]:
        return {d["det_id"]: d for d in self._detections}

    @cached_property
    def _source_index(self) -> dict[str, str]:
        return {name: f["frame_id"] for f in self._frames for name in f.get("source_names", ())}

    # --- queries ------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.mission.get("name", self.root.name)

    def frames(self, status: str | None = None) -> list[dict]:
        """Frames in recording order, optionally only those of one status."""
        if status is None:
            return list(self._frames)
        return [f for f in self._frames if f.get("status") == status]

    def page(self, offset: int = 0, limit: int = 50, status: str | None = None) -> list[dict]:
        frames = self._frames if status is None else self.frames(status)
        return frames[max(0, offset) : max(0, offset) + max(0, limit)]

    def frame(self, frame_id: str) -> dict | None:
        return self._frame_index.get(frame_id)

    def has_frame(self, frame_id: str) -> bool:
        return frame_id in self._frame_index

    def frame_of_source(self, source_name: str) -> str | None:
        return self._source_index.get(source_name)

    def detections(self, frame_id: str | None = None, kind: str | None = None) -> list[dict]:
        dets = self._detections if frame_id is None else self._detections_by_frame.get(frame_id, [])
        return [d for d in dets if kind is None or d.get("kind") == kind]

    def detection(self, det_id: str) -> dict | None:
        return self._detection_index.get(det_id)

    def skipped(self) -> list[dict]:
        return [dict(d) for d in self._db.table("skipped").all()]

    def events(self) -> list[dict]:
        return [dict(d) for d in self._db.table("events").all()]

    def counts(self) -> dict[str, Any]:
        """Frames, raw / merged / human boxes, skipped inputs, reviewed frames; per class and status.

        Computed once per committed state (a view never changes); a transaction recounts each time."""
        if "_counts" not in self.__dict__:
            self.__dict__["_counts"] = self._count()
        return dict(self.__dict__["_counts"])

    def _count(self) -> dict[str, Any]:
        kinds = Counter(d.get("kind") for d in self._detections)
        merged = [d for d in self._detections if d.get("kind") in (Kind.MERGED, Kind.HUMAN)]
        return {
            "frames": len(self._frames),
            "raw": kinds.get(Kind.RAW, 0),
            "merged": kinds.get(Kind.MERGED, 0),
            "human": kinds.get(Kind.HUMAN, 0),
            "skipped": len(self._db.table("skipped")),
            "reviewed": sum(1 for f in self._frames if f.get("status") == FrameStatus.REVIEWED),
            "by_class": dict(sorted(Counter(d.get("class_name") for d in merged).items())),
            "by_status": dict(sorted(Counter(d.get("status") for d in merged).items())),
        }


class Transaction(MissionView):
    """A view that can also change the log; its changes are committed together, or not at all."""

    def __init__(self, root: Path, db: TinyDB):
        super().__init__(root, db)
        self._new_frames: list[dict] = []
        self._new_frame_ids: set[str] = set()
        self._new_detections: list[dict] = []

    # Indices are built on first use, from the stored records plus those added since; an index that
    # exists is kept in step by the add_* methods. A recorder's commit never needs the detection
    # indices, so it never pays for them.
    @cached_property
    def _frames(self) -> list[dict]:
        return [dict(d) for d in self._db.table("frames").all()] + self._new_frames

    @cached_property
    def _detections(self) -> list[dict]:
        return [dict(d) for d in self._db.table("detections").all()] + self._new_detections

    def counts(self) -> dict[str, Any]:
        return self._count()

    def _built(self, name: str) -> bool:
        return name in self.__dict__

    def add_frame(self, frame: Frame) -> None:
        doc = frame.to_doc()
        if self.has_frame(frame.frame_id):
            raise StoreError(f"frame {frame.frame_id} is already in the mission")
        built = {n: self._built(n) for n in ("_frames", "_frame_index", "_source_index")}
        self._new_frames.append(doc)
        self._new_frame_ids.add(frame.frame_id)
        if built["_frames"]:
            self._frames.append(doc)
        if built["_frame_index"]:
            self._frame_index[frame.frame_id] = doc
        if built["_source_index"]:
            for name in frame.source_names:
                self._source_index[name] = frame.frame_id

    def add_detections(self, detections: Iterable[Detection]) -> None:
        built = {n: self._built(n) for n in ("_detections", "_detections_by_frame", "_detection_index")}
        for det in detections:
            doc = det.to_doc()
            self._new_detections.append(doc)
            if built["_detections"]:
                self._detections.append(doc)
            if built["_detections_by_frame"]:
                self._detections_by_frame.setdefault(det.frame_id, []).append(doc)
            if built["_detection_index"]:
                self._detection_index[det.det_id] = doc

    def add_source_name(self, frame_id: str, source_name: str) -> bool:
        """Record that ``source_name`` holds the same bytes as a frame we have; False if known."""
        doc = self._frame_index[frame_id]
        if source_name in doc.get("source_names", []):
            return False
        names = [*doc.get("source_names", []), source_name]
        doc["source_names"] = names
        self._source_index[source_name] = frame_id
        if frame_id not in self._new_frame_ids:
            table = self._db.table("frames")
            table.update({"source_names": names}, doc_ids=[self._doc_id("frames", "frame_id", frame_id)])
        return True

    def record_skip(self, source: str, reason: str) -> None:
        """Remember an input that could not be used (one record per source; the latest reason)."""
        table = self._db.table("skipped")
        doc = {"source": source, "reason": reason, "at": utc_now()}
        ids = [d.doc_id for d in table.all() if d.get("source") == source]
        if ids:
            table.update(doc, doc_ids=ids)
        else:
            table.insert(doc)

    def clear_skips(self, sources) -> None:
        """Forget the skip records of inputs that have now been taken (one pass, one write)."""
        sources = set(sources)
        table = self._db.table("skipped")
        ids = [d.doc_id for d in table.all() if d.get("source") in sources]
        if ids:
            table.remove(doc_ids=ids)

    def set_frame_status(self, frame_id: str, status: str) -> None:
        self.set_frame_fields(frame_id, status=str(status))

    def set_frame_fields(self, frame_id: str, **fields: Any) -> None:
        doc = self._frame_index[frame_id]
        doc.update(fields)
        if frame_id not in self._new_frame_ids:
            self._db.table("frames").update(dict(fields), doc_ids=[self._doc_id("frames", "frame_id", frame_id)])

    def add_events(self, events: Iterable[dict]) -> None:
        events = list(events)
        if events:
            self._db.table("events").insert_multiple(events)

    def update_mission(self, **fields: Any) -> None:
        table = self._db.table("mission")
        table.update(fields, doc_ids=[table.all()[0].doc_id])
        self.mission.update(fields)

    def apply_change(self, change) -> None:
        """Write a review change (harvest.review.Change): put/remove detections, set frame fields,
        record its event, and mark the event it undoes."""
        self._flush_inserts()
        dets = self._db.table("detections")
        ids = {d["det_id"]: d.doc_id for d in dets.all()}
        replace = {doc["det_id"]: dict(doc) for doc in change.put if doc["det_id"] in ids}
        new = [dict(doc) for doc in change.put if doc["det_id"] not in ids]
        if replace:
            def swap(doc):
                fresh = replace[doc["det_id"]]
                doc.clear()
                doc.update(fresh)

            dets.update(swap, doc_ids=[ids[k] for k in replace])
        if new:
            dets.insert_multiple(new)
        gone = [ids[k] for k in change.remove if k in ids]
        if gone:
            dets.remove(doc_ids=gone)
        if change.frames:
            frames = self._db.table("frames")
            frame_ids = {f["frame_id"]: f.doc_id for f in frames.all()}
            for frame_id, fields in change.frames.items():
                if frame_id in frame_ids:
                    frames.update(dict(fields), doc_ids=[frame_ids[frame_id]])
        events = self._db.table("events")
        if change.undoes:
            target = [e.doc_id for e in events.all() if e.get("event_id") == change.undoes]
            events.update({"undone_by": change.event["event_id"]}, doc_ids=target)
        events.insert(change.event)
        for name in ("_frames", "_frame_index", "_detections", "_detections_by_frame", "_detection_index",
                     "_source_index", "mission"):
            self.__dict__.pop(name, None)

    def _doc_id(self, table: str, key: str, value: str) -> int:
        for d in self._db.table(table).all():
            if d.get(key) == value:
                return d.doc_id
        raise StoreError(f"no {table} record with {key}={value}")

    def _flush_inserts(self) -> None:
        if self._new_frames:
            self._db.table("frames").insert_multiple(self._new_frames)
        if self._new_detections:
            self._db.table("detections").insert_multiple(self._new_detections)
        self._new_frames, self._new_detections = [], []
        self._new_frame_ids = set()


class MissionStore:
    """A mission folder: ``log.json``, ``originals/``, ``crops/``."""

    LOG_NAME = "log.json"

    def __init__(self, root: str | Path, *, lock_timeout: float = LOCK_TIMEOUT_S):
        self.root = Path(root)
        self.log_path = self.root / self.LOG_NAME
        self.lock_timeout = lock_timeout
        self._lock = FileLock(str(self.root / ".log.lock"), timeout=lock_timeout)
        self._cached: tuple[tuple | None, MissionView] | None = None
        self._last_commit: tuple[tuple | None, dict] | None = None  # what this process last wrote

    @property
    def originals(self) -> Path:
        return self.root / "originals"

    @property
    def crops(self) -> Path:
        return self.root / "crops"

    @classmethod
    def create(cls, root: str | Path, **mission: Any) -> MissionStore:
        """A new mission folder with its log; StoreError if a log is already there."""
        store = cls(root)
        store.root.mkdir(parents=True, exist_ok=True)
        store.originals.mkdir(exist_ok=True)
        store.crops.mkdir(exist_ok=True)
        with store._locked():
            if store.log_path.exists():
                raise StoreError(f"{store.log_path}: a mission log already exists")
            record = {"name": store.root.name, "created": utc_now(), **mission, "schema_version": SCHEMA_VERSION}
            log = {t: {} for t in TABLES}
            log["mission"] = {"1": record}
            write_log(store.log_path, log)
        return store

    @classmethod
    def open(cls, root: str | Path) -> MissionStore:
        store = cls(root)
        if not store.log_path.is_file():
            raise StoreError(f"{store.log_path}: no mission log here")
        return store

    def writer_lock(self) -> FileLock:
        """Held by the one process that adds frames (a recorder or an ingest) for its whole run.

        It lives beside the mission folder, so taking it creates nothing inside a mission that an
        import may yet refuse to create."""
        self.root.parent.mkdir(parents=True, exist_ok=True)
        return FileLock(str(self.root.parent / f".{self.root.name}.writer.lock"), timeout=0)

    def remove_orphans(self) -> int:
        """Delete originals and crops that no committed record names: what a killed writer left.

        Call it only while holding :meth:`writer_lock`, so no live writer's files are taken.
        """
        view = self.view()
        named = {f.get("original") for f in view.frames()} | {d.get("crop") for d in view.detections()}
        removed = 0
        for folder in (self.originals, self.crops):
            if not folder.is_dir():
                continue
            for path in folder.iterdir():
                rel = f"{folder.name}/{path.name}"
                if path.is_file() and rel not in named:
                    path.unlink(missing_ok=True)
                    removed += 1
        return removed

    def exists(self) -> bool:
        return self.log_path.is_file()

    def view(self) -> MissionView:
        """The committed state (re-read only when the file changed since the last call)."""
        stamp = file_stamp(self.log_path)
        if self._cached is not None and self._cached[0] == stamp:
            return self._cached[1]
        log, _ = migrate(read_log(self.log_path), str(self.log_path))
        view = MissionView(self.root, _tinydb(log))
        self._cached = (stamp, view)
        return view

    @contextmanager
    def transaction(self) -> Iterator[Transaction]:
        """Lock, read the latest state, yield it for changes, commit atomically on success.

        An exception inside the block discards every change: the file is not touched.
        """
        with self._locked():
            stamp = file_stamp(self.log_path)
            if self._last_commit is not None and self._last_commit[0] == stamp:
                log, migrated = self._last_commit[1], False  # nobody wrote since our own commit
            else:
                log, migrated = migrate(read_log(self.log_path), str(self.log_path))
            self._last_commit = None  # the dict is about to change: trusted again only after a commit
            db = _tinydb(log)
            tx = Transaction(self.root, db)
            yield tx
            tx._flush_inserts()
            storage = db.storage
            if storage.dirty or migrated:
                write_log(self.log_path, storage.data)
                self._cached = None
            self._last_commit = (file_stamp(self.log_path), storage.data)

    @contextmanager
    def _locked(self):
        try:
            with self._lock:
                yield
        except Timeout:
            raise StoreError(
                f"{self.log_path}: locked by another process for over {self.lock_timeout:g} s"
            ) from None
