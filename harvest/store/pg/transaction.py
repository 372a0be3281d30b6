"""A review on a catalogue mission: :class:`PgTransaction`, what ``harvest.review.apply``, undo, the
track actions and the tracker write through, as they write a folder's ``harvest.store.Transaction``.

The review rules stay where they are (``harvest.review``: the action, the stale check, the event);
this module only gives them a view over one database transaction and the writes they ask for.

**Why a read locks.** An action reads what it changes (a box, a frame's boxes, a frame) and the stale
check compares what it read with what the page showed. Two app servers acting on one box at once must
serialize, and the second must see the first's change, or it would overwrite it unseen. So, inside a
transaction, reading a frame, its boxes or one box first takes that frame's row lock
(``SELECT ... FOR UPDATE``) and then reads: the second server waits for the first to commit, reads its
change and is refused with ``StaleEdit`` naming the first user. Every writer of a frame's records holds
its row (a sync does, harvest.store.pg.rules.frames_to_lock), so a record read under the lock stays as
read until the commit. Whole-mission reads (``frames()``, ``detections()`` of every frame, the digests)
lock nothing; the digests are those of the committed state the store's view holds (read once per
version), since an action reads them only to find a sequence's frames.

**Deadlocks.** An action on many frames (a track's, a bulk relabel, an undo of one) would lock them in
the order it reads them, and two such actions in opposite orders would deadlock. So
``harvest.review.apply`` first has :meth:`PgTransaction.hold` lock every frame the action will read,
in frame-id order (harvest.review.footprint); a deadlock that still happens (another writer's order, a
state that changed in between) is a ``WriteConflict``, which apply runs again (harvest.store.retry).

**What a commit writes**: the changed boxes and frames (``doc`` and the columns queries filter on), the
event (the events table is append-only; ``undone_by`` is derived from undo events), the digest rows of
the changed frames made by the folder's own rule (harvest.store.pg.records.refresh_digests, through
``Block.digest``), and the mission's ``version`` raised, so every other process's view refreshes. About
ten indexed statements for one box's action, whatever the mission's size; every value a parameter.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

from psycopg.types.json import Jsonb

from harvest.store.log_file import StoreError, encode
from harvest.store.mission import LOCK_TIMEOUT_S
from harvest.store.pg import records as db
from harvest.store.pg.view import PgMissionView
from harvest.store.retry import WriteConflict
from harvest.types import Detection, Frame


def _plain(doc: dict) -> dict:
    """A record as the folder would store it: strict JSON (no NaN: StoreError), numpy as plain numbers."""
    return json.loads(encode(doc))


@contextmanager
def database_transaction(store, what: str) -> Iterator[Any]:
    """One transaction on a writing connection of the store (a PgMission's, this block's alone); a
    lock held longer than ``LOCK_TIMEOUT_S``, a lost connection or a refused row is a StoreError naming
    the mission and saying that nothing was changed; a deadlock or a serialization failure is its
    WriteConflict, which harvest.store.retry.retried runs again. ``what``: for the message."""
    import psycopg

    where = f"mission {store.name!r} in the catalogue {store.where}"
    with store.writing() as conn:
        try:
            with conn.transaction():  # the connection's lock_timeout is LOCK_TIMEOUT_S (PgMission.writing)
                yield conn
        except psycopg.errors.LockNotAvailable:
            raise StoreError(f"{where}: locked by another process for over {LOCK_TIMEOUT_S:g} s; {what} changed "
                             "nothing") from None
        except (psycopg.errors.DeadlockDetected, psycopg.errors.SerializationFailure):
            raise WriteConflict(f"{where}: another process changed the same frames at the same moment; {what} "
                                "changed nothing: try again") from None
        except psycopg.OperationalError as exc:  # the connection is not kept (PgMission.writing)
            raise StoreError(f"{where}: {' '.join(str(exc).split())}; {what} changed nothing") from None
        except psycopg.Error as exc:
            raise StoreError(f"{where}: {' '.join(str(exc).split())} ({type(exc).__name__}); {what} changed "
                             "nothing") from None


@contextmanager
def transaction(store) -> Iterator[PgTransaction]:
    """PgMission.transaction: the mission as it is now, for changes committed together or not at all."""
    with database_transaction(store, "the transaction") as conn:
        tx = PgTransaction(store, conn)
        yield tx
        tx.commit()


class PgTransaction(PgMissionView):
    """A view of a catalogue mission inside one transaction, with the writes of ``harvest.store.Transaction``
    that reviews and the tracker use: ``apply_change``, ``add_detections``, ``set_frame_fields``,
    ``set_frame_status``, ``update_mission``. Recording (frames, skipped inputs) is a mission folder's."""

    def __init__(self, store, conn):
        version, record, skipped = conn.execute("SELECT version, record, skipped FROM harvest.missions "
                                                "WHERE mission_id = %s", [store.mission_id]).fetchone()
        super().__init__(store, version, record, skipped)
        self._conn = conn
        self._locked: set[str] = set()  # frames whose rows this transaction holds
        # what was read under a frame's lock stays as read until the commit (every writer holds the row),
        # so it is read once: the frame's record and its open boxes, until this transaction writes them
        self._frame_docs: dict[str, dict] = {}
        self._boxes: dict[str, list[Detection]] = {}
        self._frame_of: dict[str, str] = {}  # det_id -> frame_id, as read
        self._dirty: set[str] = set()  # frames whose digest row is made again at the commit
        self._mission_fields: dict[str, Any] = {}
        self.changed = False

    def _q(self, sql: str, *params) -> list[tuple]:
        return self._conn.execute(sql, [self._store.mission_id, *params]).fetchall()

    # --- reads under the frames' locks --------------------------------------------------------------
    def lock(self, frame_ids: Iterable[str]) -> set[str]:
        """Hold the rows of these frames until the commit (those not held yet, in id order, as every
        writer locks); returns the ones the catalogue has."""
        new = sorted(set(frame_ids) - self._locked)
        if new:
            rows = self._q("SELECT frame_id, doc FROM harvest.frames WHERE mission_id = %s AND frame_id = ANY(%s) "
                           "ORDER BY frame_id FOR UPDATE", new)
            self._locked |= {r[0] for r in rows}
            self._frame_docs.update((fid, doc) for fid, doc in rows if fid not in self._frame_docs)
        return self._locked & set(frame_ids)

    def hold(self, frames: Callable[[PgMissionView], Iterable[str]]) -> None:
        """Lock, before the action reads anything, every frame it will read: ``frames(view)`` names them
        from the committed state (harvest.review.footprint), and their rows are locked at once in frame-id
        order, the one order every writer here takes them in. Two actions on many frames then never hold
        one frame each while waiting for the other's (a deadlock): the later one waits whole for the first.
        A frame the action reads beyond them (the state changed in between) is locked when read, as ever."""
        self.lock(frames(self._store.view_at(self.version) or self._store.view()))

    def frame(self, frame_id: str) -> Frame | None:
        if frame_id not in self._frame_docs:
            # FOR UPDATE returns the row as the last commit left it, once the lock is ours
            docs = self._q("SELECT doc FROM harvest.frames WHERE mission_id = %s AND frame_id = %s FOR UPDATE", frame_id)
            if not docs:
                return None
            self._locked.add(frame_id)
            self._frame_docs[frame_id] = docs[0][0]
        return super()._frame_of_doc(self._frame_docs[frame_id])

    def has_frame(self, frame_id: str) -> bool:
        return bool(self.lock([frame_id]))

    def detections(self, frame_id: str | None = None, kind: str | None = None) -> list[Detection]:
        if frame_id is None:
            found = super().detections(None, kind)
        else:
            self.lock([frame_id])
            if frame_id not in self._boxes:
                self._boxes[frame_id] = super().detections(frame_id)
            found = [d for d in self._boxes[frame_id] if kind is None or d.kind == kind]
        self._frame_of.update((d.det_id, d.frame_id) for d in found)
        return found

    def detection(self, det_id: str) -> Detection | None:
        fid = self._frame_of.get(det_id)
        if fid is None:
            rows = self._q("SELECT frame_id FROM harvest.detections WHERE mission_id = %s AND det_id = %s", det_id)
            if not rows:
                return None
            fid = self._frame_of[det_id] = rows[0][0]  # a box never moves to another frame
        self.lock([fid])
        if fid in self._boxes:
            return next((d for d in self._boxes[fid] if d.det_id == det_id), None)
        return super().detection(det_id)

    def digests(self):
        return self._store.view().digests()

    def digest_rows(self) -> list[dict]:
        return self._store.view().digest_rows()

    # --- writes -------------------------------------------------------------------------------------
    def apply_change(self, change) -> None:
        """Write a review change (harvest.review.Change): put / remove boxes, set frame fields, and
        append its event (an undo's event says what it undoes: ``events()`` derives ``undone_by``)."""
        event_id = change.event["event_id"]
        have = self.lock({*change.frame_ids, *(d.frame_id for d in change.put), *change.frames})
        for det in change.put:
            if det.frame_id not in have:
                raise StoreError(f"detection {det.det_id}: frame {det.frame_id} is not in the mission")
        self._put([det.to_doc() for det in change.put], event_id)
        if change.remove:
            rows = self._conn.execute(
                "UPDATE harvest.detections SET doc = NULL, last_event = %s WHERE mission_id = %s AND det_id = ANY(%s) "
                "AND frame_id = ANY(%s) AND doc IS NOT NULL RETURNING frame_id",
                [event_id, self._store.mission_id, list(change.remove), list(change.frame_ids)]).fetchall()
            self._dirty |= {r[0] for r in rows}
            self._forget({r[0] for r in rows})
        for frame_id, fields in change.frames.items():
            if frame_id in have:
                self._set_frame(frame_id, fields, event_id)
        db.insert_events(self._conn, self._store.mission_id, None, [_plain(change.event)], ["applied"])
        self.changed = True

    def add_detections(self, detections: Iterable[Detection]) -> None:
        """Put boxes (the tracker's track ids): their ``last_event`` stays, since no review made them."""
        docs = [d.to_doc() for d in detections]
        have = self.lock({d["frame_id"] for d in docs})
        missing = [d for d in docs if d["frame_id"] not in have]
        if missing:
            raise StoreError(f"detection {missing[0]['det_id']}: frame {missing[0]['frame_id']} is not in the mission")
        self._put(docs, None)

    def set_frame_status(self, frame_id: str, status: str) -> None:
        self.set_frame_fields(frame_id, status=str(status))

    def set_frame_fields(self, frame_id: str, **fields: Any) -> None:
        if not self.lock([frame_id]):
            raise StoreError(f"no frame {frame_id} in the mission")
        self._set_frame(frame_id, fields, None)

    def update_mission(self, **fields: Any) -> None:
        self.mission.update(_plain(fields))
        self._mission_fields.update(_plain(fields))
        self.changed = True

    def add_frame(self, frame: Frame) -> None:
        raise StoreError(f"mission {self.name!r} in the catalogue {self._store.where}: frames are recorded into a "
                         "mission folder, and `harvest sync` brings them in")

    add_source_name = record_skip = clear_skips = add_frame  # the recorder's and ingest's, a folder's too

    def _put(self, docs: list[dict], event_id: str | None) -> None:
        if not docs:
            return
        docs = [_plain(d) for d in docs]
        self._conn.cursor().executemany(
            "INSERT INTO harvest.detections (mission_id, det_id, frame_id, kind, status, class_name, doc, last_event) "
            "VALUES (%s, %s, %s, %s, %s, %s, %s, %s) ON CONFLICT (mission_id, det_id) DO UPDATE SET "
            "frame_id = EXCLUDED.frame_id, kind = EXCLUDED.kind, status = EXCLUDED.status, "
            "class_name = EXCLUDED.class_name, doc = EXCLUDED.doc, "
            "last_event = coalesce(EXCLUDED.last_event, harvest.detections.last_event)",
            [(self._store.mission_id, d["det_id"], d["frame_id"], d["kind"], d["status"], d["class_name"], Jsonb(d),
              event_id) for d in docs])  # new boxes in the change's order: a frame's boxes read back in it
        self._frame_of.update((d["det_id"], d["frame_id"]) for d in docs)
        self._dirty |= {d["frame_id"] for d in docs}
        self._forget({d["frame_id"] for d in docs})
        self.changed = True

    def _forget(self, frame_ids: Iterable[str], *, records: bool = False) -> None:
        """What this transaction wrote is read again from the catalogue (boxes; ``records``: the frames')."""
        for fid in frame_ids:
            self._boxes.pop(fid, None)
            if records:
                self._frame_docs.pop(fid, None)

    def _set_frame(self, frame_id: str, fields: dict, event_id: str | None) -> None:
        fields = Jsonb(_plain(fields))
        self._conn.execute("UPDATE harvest.frames SET doc = doc || %s, status = coalesce((doc || %s)->>'status', status), "
                           "last_event = coalesce(%s, last_event) WHERE mission_id = %s AND frame_id = %s",
                           [fields, fields, event_id, self._store.mission_id, frame_id])
        self._forget([frame_id], records=True)
        self._dirty.add(frame_id)
        self.changed = True

    def commit(self) -> None:
        """The new state: the changed frames' digest rows, the mission record, its version raised (the
        mission's row is the last lock taken, so versions go in commit order)."""
        if not self.changed:
            return
        version = db.bump(self._conn, self._store.mission_id)
        if self._mission_fields:
            self._conn.execute("UPDATE harvest.missions SET record = record || %s WHERE mission_id = %s",
                               [Jsonb(self._mission_fields), self._store.mission_id])
        db.refresh_digests(self._conn, self._store.mission_id, self._dirty, version)
