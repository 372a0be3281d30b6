"""A mission in the catalogue, read through the store's contract: :class:`PgMission` stands where a
``MissionStore`` does, and its :meth:`~PgMission.view` answers what ``MissionView`` answers (the same
``harvest.types`` records, the same digests for the review queue, the same counts and events), so the
queue, the order, the label rule and export read either backend alike.

What this harvest builds on the catalogue is reading. Writing is a mission folder's, brought in by
``harvest sync``: :meth:`PgMission.transaction` says so, and so does ``harvest.review.apply`` (it
takes a transaction). The file store (harvest.store.pg.filestore) is the mission's ``root``, so
``root / frame.original`` is a frame's original here as in a folder.

A view is one state of the mission: the mission's ``version``, which every sync transaction that changes
it raises. Its digests are read once per version and kept, so the queue's memos (harvest.review.arrays)
live as long as the state does; other queries read the catalogue as it is when they are asked.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import Any

from harvest.store.log_file import StoreError
from harvest.store.pg.schema import check_schema
from harvest.store.pg.url import connect, describe
from harvest.store.segments import SEGMENT_FRAMES, Digest
from harvest.store.view import records
from harvest.types import Detection, Frame, Kind

IN_ORDER = "ORDER BY source_id, place"
"""A mission's frames in order: by the folder that brought them first, then as that folder recorded them."""


class PgMission:
    """One mission of the catalogue at ``url`` (a libpq URI), by its name (any text: it is data)."""

    def __init__(self, url: str, name: str, conn=None):
        self.url, self.where = url, describe(url)
        self._conn = conn if conn is not None else connect(url)
        check_schema(self._conn, self.where)
        row = self._conn.execute("SELECT mission_id FROM harvest.missions WHERE name = %s", [name]).fetchone()
        if row is None:
            names = ", ".join(catalogue_mission_names(self._conn)[:20]) or "none yet"
            raise StoreError(f"no mission {name!r} in the catalogue {self.where} (it has: {names})")
        self.mission_id = row[0]
        self.name = name
        files = self._conn.execute("SELECT value FROM harvest.settings WHERE key = %s", ["files"]).fetchone()
        self.root = Path(files[0]) if files else Path()
        self._cached: PgMissionView | None = None

    @property
    def originals(self) -> Path:
        return self.root / "originals"

    @property
    def crops(self) -> Path:
        return self.root / "crops"

    def exists(self) -> bool:
        return True

    def view(self) -> PgMissionView:
        version, record, skipped = self._conn.execute(
            "SELECT version, record, skipped FROM harvest.missions WHERE mission_id = %s", [self.mission_id]).fetchone()
        if self._cached is None or self._cached.version != version:
            self._cached = PgMissionView(self, version, record, skipped)
        return self._cached

    def transaction(self):
        raise StoreError(f"mission {self.name!r} in the catalogue {self.where} is read-only in this harvest: review "
                         "it in its mission folder on a station, and `harvest sync` brings the reviews in")

    def locked(self):
        return self.transaction()

    def close(self) -> None:
        self._conn.close()

    def query(self, sql: str, params) -> list[tuple]:
        return self._conn.execute(sql, params).fetchall()


def catalogue_mission_names(conn) -> list[str]:
    return [r[0] for r in conn.execute("SELECT name FROM harvest.missions ORDER BY name")]


class PgMissionView:
    """The queries of ``harvest.store.MissionView`` over one mission of the catalogue."""

    def __init__(self, store: PgMission, version: int, record: dict, skipped: list):
        self._store, self.version = store, version
        self.mission = dict(record)
        self._skipped = list(skipped or [])
        self.root = store.root

    @property
    def name(self) -> str:
        return self._store.name

    @property
    def state(self) -> tuple[str, str, int]:
        """(catalogue and mission, mission id, version): a sync that changes the mission, a new value."""
        return f"{self._store.where}#{self._store.mission_id}", str(self._store.mission_id), int(self.version)

    def _q(self, sql: str, *params) -> list[tuple]:
        return self._store.query(sql, [self._store.mission_id, *params])

    # --- the review queue's digests --------------------------------------------------------------------
    @cached_property
    def _digests(self) -> list[Digest]:
        rows = [r[0] for r in self._q(f"SELECT digest FROM harvest.frames WHERE mission_id = %s {IN_ORDER}")]
        return [Digest(rows[i:i + SEGMENT_FRAMES]) for i in range(0, len(rows), SEGMENT_FRAMES)]

    def digests(self) -> list[Digest]:
        return self._digests

    def digest_rows(self) -> list[dict]:
        return [r for d in self._digests for r in d.rows]

    # --- frames and detections ---------------------------------------------------------------------------
    def frames(self, status: str | None = None) -> list[Frame]:
        if status is None:
            docs = self._q(f"SELECT doc FROM harvest.frames WHERE mission_id = %s {IN_ORDER}")
        else:
            docs = self._q(f"SELECT doc FROM harvest.frames WHERE mission_id = %s AND status = %s {IN_ORDER}", status)
        return records(Frame.from_doc, (r[0] for r in docs))

    def frame(self, frame_id: str) -> Frame | None:
        docs = self._q("SELECT doc FROM harvest.frames WHERE mission_id = %s AND frame_id = %s", frame_id)
        return records(Frame.from_doc, [docs[0][0]])[0] if docs else None

    def has_frame(self, frame_id: str) -> bool:
        return bool(self._q("SELECT 1 FROM harvest.frames WHERE mission_id = %s AND frame_id = %s", frame_id))

    def page(self, offset: int = 0, limit: int = 50, status: str | None = None) -> list[Frame]:
        rows = [r for r in self.digest_rows() if status is None or r.get("status") == status]
        wanted = rows[max(0, offset): max(0, offset) + max(0, limit)]
        return [f for f in (self.frame(r["frame_id"]) for r in wanted) if f is not None]

    def frame_of_source(self, source_name: str) -> str | None:
        rows = self._q("SELECT frame_id FROM harvest.frames WHERE mission_id = %s AND doc->'source_names' ? %s "
                       "ORDER BY source_id DESC, place DESC LIMIT 1", source_name)
        return rows[0][0] if rows else None

    def detections(self, frame_id: str | None = None, kind: str | None = None) -> list[Detection]:
        sql = ("SELECT d.doc FROM harvest.detections d JOIN harvest.frames f USING (mission_id, frame_id) "
               "WHERE d.mission_id = %s AND d.doc IS NOT NULL")
        params: list[Any] = []
        if frame_id is not None:
            sql += " AND d.frame_id = %s"
            params.append(frame_id)
        if kind is not None:
            sql += " AND d.kind = %s"
            params.append(str(kind))
        return records(Detection.from_doc, (r[0] for r in self._q(sql + " ORDER BY f.source_id, f.place, d.seq", *params)))

    def detection(self, det_id: str) -> Detection | None:
        docs = self._q("SELECT doc FROM harvest.detections WHERE mission_id = %s AND det_id = %s AND doc IS NOT NULL",
                       det_id)
        return records(Detection.from_doc, [docs[0][0]])[0] if docs else None

    def each_frame(self) -> Iterator[tuple[str, Frame | None, list[Detection], str | None]]:
        dets: dict[str, list[dict]] = {}
        for fid, doc in self._q("SELECT frame_id, doc FROM harvest.detections WHERE mission_id = %s "
                                "AND doc IS NOT NULL ORDER BY seq"):
            dets.setdefault(fid, []).append(doc)
        for (doc,) in self._q(f"SELECT doc FROM harvest.frames WHERE mission_id = %s {IN_ORDER}"):
            fid = str(doc.get("frame_id", "?"))
            try:
                yield fid, Frame.from_doc(doc), [Detection.from_doc(d) for d in dets.get(fid, [])], None
            except (KeyError, TypeError, ValueError) as exc:
                yield fid, None, [], f"a record in the catalogue is malformed ({type(exc).__name__}: {exc})"

    def skipped(self) -> list[dict]:
        return [dict(d) for d in self._skipped]

    # --- events ---------------------------------------------------------------------------------------------
    def events(self) -> list[dict]:
        """The audit trail in the order the catalogue took it: every event it applied (or already held),
        with ``undone_by`` made from the undo events, as a folder's journal marks it. A folder's event that
        conflicted is no part of this state: :meth:`conflicts` has it."""
        docs = [r[0] for r in self._q("SELECT doc FROM harvest.events WHERE mission_id = %s AND state <> %s "
                                      "ORDER BY seq", "conflict")]
        undone = {d["undoes"]: d["event_id"] for d in docs if d.get("action") == "undo" and d.get("undoes")}
        return [{**d, "undone_by": undone[d["event_id"]]} if d["event_id"] in undone else d for d in docs]

    def events_newest_first(self) -> Iterator[dict]:
        yield from reversed(self.events())

    def conflicts(self) -> list[dict]:
        """Reviews from folders that the catalogue did not take, each with the record as that review saw it
        (``seen``) and wanted it (``wanted``), the catalogue's record (``current``) and who made each."""
        cols = ("event_id", "record", "record_id", "user_name", "seen", "wanted", "current", "current_event",
                "current_user_name")
        rows = self._q(f"SELECT {', '.join(cols)} FROM harvest.conflicts WHERE mission_id = %s ORDER BY conflict_id")
        return [dict(zip(cols, r, strict=True)) for r in rows]

    def counts(self) -> dict[str, Any]:
        """As MissionView.counts: frames, raw / merged / human boxes, skipped, reviewed; per class and status."""
        total: dict[str, Any] = {"frames": 0, "raw": 0, "merged": 0, "human": 0, "reviewed": 0}
        for status, n in self._q("SELECT status, count(*) FROM harvest.frames WHERE mission_id = %s GROUP BY status"):
            total["frames"] += n
            total["reviewed"] += n if status == "reviewed" else 0
        by_class: Counter = Counter()
        by_status: Counter = Counter()
        for kind, cls, status, n in self._q(
                "SELECT kind, class_name, status, count(*) FROM harvest.detections WHERE mission_id = %s "
                "AND doc IS NOT NULL GROUP BY kind, class_name, status"):
            if kind in total:
                total[kind] += n
            if kind in (Kind.MERGED, Kind.HUMAN):
                by_class[cls] += n
                by_status[status] += n
        total["skipped"] = len(self._skipped)
        total["by_class"] = dict(sorted(by_class.items()))
        total["by_status"] = dict(sorted(by_status.items()))
        return total
