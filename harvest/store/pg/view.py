"""A mission in the catalogue, read through the store's contract: :class:`PgMissionView` answers what
``MissionView`` answers (the same ``harvest.types`` records, the same digests for the review queue, the
same counts and events), so the queue, the order, the label rule and export read either backend alike.
Its store is a ``harvest.store.pg.mission.PgMission``, which also writes: reviews through
:meth:`~harvest.store.pg.mission.PgMission.transaction` (harvest.store.pg.transaction), claims through
the table ``harvest.claims`` (harvest.store.pg.claims), frames from a folder by ``harvest sync``.

A view is one state of the mission: the mission's ``version``, which every transaction that changes it
raises (a review's, a sync's). Its digests are read once per version and kept, so the queue's memos
(harvest.review.arrays) live as long as the state does. The view of the next version starts from
them: it reads again only the digest rows of the frames stamped with a newer version
(``frames.changed``), and makes new ``Digest`` objects only for the blocks of 256 frames that hold one,
as a folder's commit writes only the blocks it changed; a review costs the next view a few rows, not a
read of the whole mission. Other queries read the catalogue as it is when they are asked.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import Any, Protocol

from harvest.store.segments import SEGMENT_FRAMES, Digest
from harvest.store.view import records
from harvest.types import Detection, Frame, Kind

IN_ORDER = "ORDER BY source_id, place"
"""A mission's frames in order: by the folder that brought them first, then as that folder recorded them."""
EVENTS_PAGE = 200
"""Events read at a time, newest first: an undo or a stale check wants the last few, not the whole trail."""


class CatalogueMission(Protocol):
    """What a view needs of its store (harvest.store.pg.mission.PgMission)."""

    name: str
    where: str
    mission_id: int
    root: Path

    def query(self, sql: str, params) -> list[tuple]: ...


class PgMissionView:
    """The queries of ``harvest.store.MissionView`` over one mission of the catalogue."""

    def __init__(self, store: CatalogueMission, version: int, record: dict, skipped: list,
                 before: PgMissionView | None = None):
        self._store, self.version = store, version
        self.mission = dict(record)
        self._skipped = list(skipped or [])
        self.root = store.root
        # the latest older view that read its digests: this one's start from them (kept no further back)
        self._before = before if before is None or "_digests" in before.__dict__ else before._before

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
        before, self._before = self._before, None
        if before is not None and (patched := self._patched(before)) is not None:
            return patched
        rows = [r[0] for r in self._q(f"SELECT digest FROM harvest.frames WHERE mission_id = %s {IN_ORDER}")]
        return [Digest(rows[i:i + SEGMENT_FRAMES]) for i in range(0, len(rows), SEGMENT_FRAMES)]

    @cached_property
    def _places(self) -> dict[str, tuple[int, int]]:
        """frame id -> (block, row) in the digests; frames keep their places until a new frame comes."""
        return {row["frame_id"]: (k, i) for k, d in enumerate(self._digests) for i, row in enumerate(d.rows)}

    def _patched(self, before: PgMissionView) -> list[Digest] | None:
        """The digests of ``before`` with the rows of frames written since (stamped with a newer version),
        in new Digests for their blocks only; None when a frame is new (its place is the SQL's order).
        A row committed after this view's version was read may come too: a newer state of that frame,
        read again by the next view."""
        changed = self._q("SELECT frame_id, digest FROM harvest.frames WHERE mission_id = %s AND changed > %s",
                          before.version)
        places = before._places
        by_block: dict[int, dict[int, dict]] = {}
        for fid, row in changed:
            if fid not in places:
                return None
            k, i = places[fid]
            by_block.setdefault(k, {})[i] = row
        digests = list(before._digests)
        for k, rows in by_block.items():
            digests[k] = Digest([rows.get(i, row) for i, row in enumerate(digests[k].rows)])
        self.__dict__["_places"] = places
        return digests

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
        return self._frame_of_doc(docs[0][0]) if docs else None

    @staticmethod
    def _frame_of_doc(doc: dict) -> Frame:
        return records(Frame.from_doc, [doc])[0]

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
        return _marked([r[0] for r in self._q("SELECT doc FROM harvest.events WHERE mission_id = %s AND state <> %s "
                                              "ORDER BY seq", "conflict")])

    def events_after(self, event_id: str) -> list[dict] | None:
        """The events after the one with ``event_id`` (in ``seq`` order, from the index: the table is
        append-only), or None when the trail holds none with it: what a reader that has the trail up to it
        lacks (harvest.review.order's tally). ``undone_by`` is marked as far as the undo is among them.

        Why by the event and not by a count: ``OFFSET n`` walks the n rows it skips. At 8 reviewers'
        2,600 events that took 0.2-0.33 s a refit in each of their processes (the server's log of slow
        statements, bench/catalog.py at 100,000 frames): a part of what their refits cost the team's
        pages (harvest.review.fit_worker has the rest)."""
        rows = self._q("SELECT e.doc FROM (SELECT mission_id, seq FROM harvest.events WHERE mission_id = %s "
                       "AND event_id = %s AND state <> %s) last LEFT JOIN harvest.events e ON e.mission_id = "
                       "last.mission_id AND e.seq > last.seq AND e.state <> %s ORDER BY e.seq", event_id, "conflict",
                       "conflict")
        if not rows:
            return None
        return _marked([r[0] for r in rows if r[0] is not None])

    def events_newest_first(self) -> Iterator[dict]:
        """:meth:`events` from the newest, read ``EVENTS_PAGE`` at a time: undo and the stale check stop at
        the first that fits. An undo comes after what it undoes, so its mark is known when that is reached."""
        undone: dict[str, str] = {}
        seq = None
        while True:
            rows = self._q("SELECT seq, doc FROM harvest.events WHERE mission_id = %s AND state <> %s "
                           + ("AND seq < %s " if seq is not None else "") + "ORDER BY seq DESC LIMIT %s",
                           "conflict", *([seq] if seq is not None else []), EVENTS_PAGE)
            for _, doc in rows:
                if doc.get("action") == "undo" and doc.get("undoes"):
                    undone.setdefault(doc["undoes"], doc["event_id"])
                yield {**doc, "undone_by": undone[doc["event_id"]]} if doc["event_id"] in undone else doc
            if len(rows) < EVENTS_PAGE:
                return
            seq = rows[-1][0]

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


def _marked(docs: list[dict]) -> list[dict]:
    """Events with ``undone_by`` made from the undo events among them."""
    undone = {d["undoes"]: d["event_id"] for d in docs if d.get("action") == "undo" and d.get("undoes")}
    return [{**d, "undone_by": undone[d["event_id"]]} if d["event_id"] in undone else d for d in docs]
