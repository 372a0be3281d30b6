"""``harvest sync``: a mission folder into the catalogue, incremental, idempotent and resumable.

What a run sends: the frames, detections and review events the catalogue does not have, the records
the folder changed since, and the originals of new frames (to the catalogue's file store,
harvest.store.pg.filestore). How a record or an event of the folder meets the catalogue's is
harvest.store.pg.rules; this module reads, batches and writes.

Why it is cheap to run again: the catalogue remembers, per folder it synced from (a *source*: this
host and the folder's path), the commit of the mission log it took last and the file of every block
and journal block it took. Block files are never changed once written (harvest.store.segments), so
an unchanged mission costs a few queries (same log, same commit: nothing to do), and a changed one reads
only the blocks whose file is new; in those, records equal to the catalogue's are not written.

Why a kill loses nothing: each batch (``batch`` frames of one block, or one journal block of events)
is one transaction, and the note of what was taken (the block's file, on its last batch; the commit,
at the very end) is written in the same transaction as the records. A run killed at any point leaves
the catalogue at a batch boundary; the next run finds those records equal and goes on. Originals are in
the file store before the transaction that names them commits.
"""

from __future__ import annotations

import copy
import random
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from harvest.accounts import event_user
from harvest.store.log_file import StoreError
from harvest.store.mission import MissionStore
from harvest.store.pg import records as db
from harvest.store.pg.filestore import original_name
from harvest.store.pg.rules import (
    BATCH,
    Row,
    apply_event,
    folder_record,
    frames_to_lock,
    judge,
    norm_detection,
    norm_frame,
    touched,
)
from harvest.store.pg.schema import ensure_schema
from harvest.store.pg.url import connect, describe
from harvest.types import Kind

SOURCE_LOCK = 0x73796E63  # "sync": one run at a time per source (pg_try_advisory_lock(SOURCE_LOCK, source))
LOCK_WAIT_S = 15.0
RETRIES = 5  # a batch rolled back by the server to break a deadlock is run again, up to this many times


@dataclass(frozen=True)
class Conflict:
    """A review made in the folder that the catalogue did not take, and whose change it kept instead."""

    record: str  # detection | frame
    record_id: str
    class_name: str | None
    folder_user: str
    folder_action: str
    folder_at: str
    folder_event: str
    catalogue_user: str
    catalogue_action: str | None
    catalogue_at: str | None

    def line(self) -> str:
        what = f"{self.class_name} box {self.record_id[:8]}" if self.record == "detection" else f"frame {self.record_id[:12]}"
        theirs = (f"{self.catalogue_user} ({self.catalogue_action} at {self.catalogue_at}, in the catalogue)"
                  if self.catalogue_action else f"{self.catalogue_user} (in the catalogue)")
        return (f"{what}: {self.folder_user} ({self.folder_action} at {self.folder_at}, in this folder) and {theirs} "
                f"both changed it; the catalogue keeps {self.catalogue_user}'s, and {self.folder_user}'s edit is kept "
                f"beside it as a conflict (event {self.folder_event[:8]})")


@dataclass
class SyncReport:
    mission: str
    catalogue: str
    new_mission: bool = False
    up_to_date: bool = False
    frames: int = 0  # frame records written (new or changed)
    detections: int = 0
    events: int = 0
    originals: int = 0  # files copied into the file store
    bytes: int = 0
    blocks_read: int = 0
    blocks_skipped: int = 0
    behind: int = 0  # records the catalogue changed since this folder saw them: the catalogue's kept
    other_recording: int = 0  # boxes of frames another recording brought first: not taken
    conflicts: list[Conflict] = field(default_factory=list)
    open_conflicts: int = 0
    problems: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def sent(self) -> int:
        return self.frames + self.detections + self.events + self.originals

    def line(self) -> str:
        head = f"mission {self.mission} -> {self.catalogue}"
        if self.up_to_date:
            return f"{head}: up to date (this folder's last commit was taken before), nothing sent ({self.seconds:.2f} s)"
        parts = [f"{self.frames} frames, {self.detections} detections, {self.events} events, {self.originals} "
                 f"originals ({self.bytes / 1e6:.1f} MB) sent in {self.seconds:.2f} s",
                 f"{self.blocks_read} blocks read, {self.blocks_skipped} unchanged"]
        if self.behind:
            parts.append(f"{self.behind} records changed in the catalogue since this folder saw them (the catalogue's kept)")
        if self.other_recording:
            parts.append(f"{self.other_recording} boxes of frames another recording brought first not taken")
        if self.conflicts:
            parts.append(f"{len(self.conflicts)} conflicts")
        if self.problems:
            parts.append(f"{len(self.problems)} problems: run again once they are fixed")
        return f"{head}{' (new)' if self.new_mission else ''}: " + "; ".join(parts)


def sync_mission(store: MissionStore, url: str, *, files: str | Path | None = None, batch: int = BATCH,
                 progress: Callable[[int, int], None] | None = None) -> SyncReport:
    """Push the mission folder ``store`` into the catalogue at ``url``; ``files``: the catalogue's file
    store, named by the first sync (later ones may leave it out). ``progress(done, total)``: frames, after
    each committed batch. StoreError for what stops it before anything is sent."""
    import psycopg

    try:
        return _Sync(store, url, files, max(1, int(batch)), progress).run()
    except psycopg.Error as exc:  # a lost connection, a deadlock with another station's sync...
        raise StoreError(f"the catalogue {describe(url)}: {' '.join(str(exc).split())} ({type(exc).__name__}); "
                         "the batch it was in was not written, and what was taken before stays: run it again") from None


class _FolderEvents:
    """Every review event of the folder, indexed once per run (only when a block changed)."""

    def __init__(self, view):
        self.ids: set[str] = set()
        self.last: dict[str, str] = {}  # record id (detection or frame) -> the folder's last event on it
        self.made: set[str] = set()  # detections a review made (a drawn box, a split's parts)
        for n in range(len(view.journal_files())):
            for e in view.journal(n).docs():
                if not e.get("event_id"):
                    continue
                self.ids.add(e["event_id"])
                dets, frames = touched(e)
                for rid in dets | frames:
                    self.last[rid] = e["event_id"]
                self.made |= {d for d, doc in (e.get("after") or {}).items()
                              if doc is not None and (e.get("before") or {}).get(d) is None}


class _Sync:
    def __init__(self, store: MissionStore, url: str, files, batch: int, progress):
        self.store, self.url, self.batch, self.progress = store, url, batch, progress
        self.files_arg = files
        self.where = describe(url)
        self._folder_events: _FolderEvents | None = None
        self._conflicted: set[str] | None = None  # read after the events went in, once

    def run(self) -> SyncReport:
        start = time.monotonic()
        view = self.store.view()
        _, log_id, commit = view.state
        self.view = view
        self.report = SyncReport(view.name, self.where)
        conn = self.conn = connect(self.url)
        self.files = None
        try:
            ensure_schema(conn, self.where)
            self.files = db.file_store(conn, self.files_arg, self.where)
            self.mid, self.source, self.report.new_mission = db.register(
                conn, view, socket.gethostname(), str(self.store.root.resolve()))
            self._lock_source()
            taken_log, taken_commit = db.source_state(conn, self.source)
            if taken_log == log_id and taken_commit == commit:
                self.report.up_to_date = True
            else:
                if taken_log != log_id:  # a folder recorded anew (or never synced): take every block again
                    db.reset_source(conn, self.source, log_id)
                self.taken = db.taken_blocks(conn, self.source)
                self._events()
                self._blocks()
                db.finish(conn, self.mid, self.source, view, None if self.report.problems else commit)
            self.report.open_conflicts = db.open_conflicts(conn, self.mid, self.source)
        finally:
            if self.files is not None:
                self.files.close()
            conn.close()
        self.report.seconds = time.monotonic() - start
        return self.report

    def _atomic(self, body: Callable[[], None]) -> None:
        """``body`` in one transaction; run again when the server broke a deadlock with another station's
        sync by rolling this one back (the report as it was before, so nothing is counted twice)."""
        import psycopg

        for attempt in range(RETRIES):
            saved = copy.deepcopy(self.report)
            try:
                with self.conn.transaction():
                    body()
                return
            except (psycopg.errors.DeadlockDetected, psycopg.errors.SerializationFailure):
                self.report = saved
                if attempt == RETRIES - 1:
                    raise
                time.sleep(random.uniform(0.05, 0.2) * (attempt + 1))

    def _lock_source(self) -> None:
        end = time.monotonic() + LOCK_WAIT_S  # a killed run's session may take a moment to end on the server
        while not self.conn.execute("SELECT pg_try_advisory_lock(%s, %s)", [SOURCE_LOCK, self.source]).fetchone()[0]:
            if time.monotonic() > end:
                raise StoreError(f"another harvest sync of {self.store.root} into {self.where} is running; "
                                 "wait for it (or stop it) and run this again")
            time.sleep(0.2)

    @property
    def folder_events(self) -> _FolderEvents:
        if self._folder_events is None:
            self._folder_events = _FolderEvents(self.view)
        return self._folder_events

    # --- review events, first: the stale rule needs the catalogue's records as the folder's events saw them
    def _events(self) -> None:
        for n, name in enumerate(self.view.journal_files()):
            if self.taken.get(("events", n)) == name:
                self.report.blocks_skipped += 1
                continue
            self.report.blocks_read += 1
            events = [e for e in self.view.journal(n).docs() if e.get("event_id")]

            def take(events=events, n=n, name=name) -> None:
                have = db.known_events(self.conn, self.mid, [e["event_id"] for e in events])
                new = [{k: v for k, v in e.items() if k != "undone_by"}  # the catalogue derives it: append-only
                       for e in events if e["event_id"] not in have]
                if new:
                    self._take_events(new)
                db.mark_taken(self.conn, self.source, "events", n, name)

            self._atomic(take)

    def _take_events(self, new: list[dict]) -> None:
        det_ids, frame_ids = set(), set()
        for e in new:
            det_ids |= touched(e)[0]
            frame_ids |= frames_to_lock(e)
        frames = db.frame_rows(self.conn, self.mid, frame_ids)  # frames, then detections, as the blocks lock them
        dets = db.detection_rows(self.conn, self.mid, det_ids)
        changed: set[str] = set()
        states, clashes = [], []
        for e in new:
            verdict = judge(e, dets, frames)
            if verdict.state == "applied":
                changed |= apply_event(e, dets, frames)
            elif verdict.state == "conflict":
                for kind, rid in verdict.clashes:
                    row = (dets if kind == "detection" else frames)[rid]
                    clashes.append((e, kind, rid, row.doc, row.last_event))
            states.append(verdict.state)
        db.insert_events(self.conn, self.mid, self.source, new, states)
        self.report.events += len(new)
        self._write_rows(dets, frames)
        if clashes:
            self.report.conflicts += self._conflicts(clashes)
        db.refresh_digests(self.conn, self.mid, changed, db.bump(self.conn, self.mid))

    def _conflicts(self, clashes) -> list[Conflict]:
        theirs = db.event_users(self.conn, self.mid, {c[4] for c in clashes if c[4]})
        out, rows = [], []
        for e, kind, rid, current, current_event in clashes:
            who, action, at = theirs.get(current_event, ("nobody's review (as recorded)", None, None))
            side = "" if kind == "detection" else "frames_"
            seen, wanted = (e.get(side + "before") or {}).get(rid), (e.get(side + "after") or {}).get(rid)
            rows.append((e["event_id"], kind, rid, event_user(e), seen, wanted, current, current_event, who))
            name = (current or wanted or seen or {}).get("class_name") if kind == "detection" else None
            out.append(Conflict(kind, rid, name, event_user(e), str(e.get("action")), str(e.get("at")),
                                e["event_id"], who, action, at))
        db.insert_conflicts(self.conn, self.mid, self.source, rows)
        return out

    def _write_rows(self, dets: dict[str, Row], frames: dict[str, Row]) -> None:
        """The rows an event or the folder changed; counted as sent."""
        frames = {k: r for k, r in frames.items() if r.dirty}
        dets = {k: r for k, r in dets.items() if r.dirty}
        db.update_frames(self.conn, self.mid, frames)
        db.update_detections(self.conn, self.mid, dets)
        self.report.frames += len(frames)
        self.report.detections += len(dets)

    # --- blocks of frames ----------------------------------------------------------------------------------
    def _blocks(self) -> None:
        names = self.view.block_files()
        total, done = self.view.counts()["frames"], 0
        for n, name in enumerate(names):
            first = done  # the place of the block's first frame in the folder's recording order
            done += int(self.view.block_counts(n).get("frames", 0))
            if self.taken.get(("frames", n)) == name:
                self.report.blocks_skipped += 1
                continue
            self.report.blocks_read += 1
            block = self.view.block(n)
            docs = block.frame_docs()
            ok = True
            for start in range(0, max(1, len(docs)), self.batch):
                last = start + self.batch >= len(docs)
                ok &= self._take_frames(block, docs[start:start + self.batch], first + start,
                                        (n, name) if last and ok else None)
                if self.progress is not None:
                    self.progress(min(done, first + start + self.batch), total)

    def _take_frames(self, block, chunk: list[dict], first: int, mark: tuple[int, str] | None) -> bool:
        """One batch of a block (``first``: its first frame's place in the folder): its new originals into
        the file store, then its records in one transaction (with the block's note on its last batch).
        False when a frame could not be taken."""
        frames: dict[str, dict] = {}
        place = {doc.get("frame_id"): first + i for i, doc in enumerate(chunk)}
        for doc in chunk:
            try:
                frame = norm_frame(doc)
                original_name(frame["original"], frame["frame_id"])
            except (KeyError, TypeError, ValueError, StoreError) as exc:
                self.report.problems.append(f"{self.store.root}: frame {doc.get('frame_id', '?')}: {exc}")
                continue
            frames[frame["frame_id"]] = frame
        arrived, failed = self._originals(frames)
        ok = not failed and len(frames) == len(chunk)

        def take() -> None:
            db.insert_originals(self.conn, arrived)
            cat_frames = db.frame_rows(self.conn, self.mid, set(frames))
            new_frames = [f for fid, f in frames.items() if fid not in cat_frames and fid not in failed]
            db.insert_frames(self.conn, self.mid, self.source, [(place[f["frame_id"]], f) for f in new_frames],
                             self._last_of)
            changed = {f["frame_id"] for f in new_frames}
            for fid, doc in frames.items():
                row = cat_frames.get(fid)
                if row is None:
                    continue
                verdict = folder_record(doc, row, self._knows, self._refused(fid))
                if verdict == "take":
                    row.doc, row.last_event, row.dirty = doc, self._last_of(fid, row.last_event), True
                    changed.add(fid)
                self.report.behind += verdict == "behind"
            self.report.frames += len(new_frames)
            changed |= self._take_detections(block, frames, cat_frames, set(f["frame_id"] for f in new_frames), failed)
            self._write_rows({}, cat_frames)
            if changed:
                db.refresh_digests(self.conn, self.mid, changed, db.bump(self.conn, self.mid))
            if mark is not None and ok:  # a frame not taken: the block is read again next time
                db.mark_taken(self.conn, self.source, "frames", *mark)

        self._atomic(take)
        return ok

    def _take_detections(self, block, frames: dict[str, dict], cat_frames: dict[str, Row], inserted: set[str],
                         failed: set[str]) -> set[str]:
        docs = {}
        for fid in frames:
            if fid in failed:
                continue
            for d in block.detections_of(fid):
                try:
                    docs[d["det_id"]] = norm_detection(d)
                except (KeyError, TypeError, ValueError) as exc:
                    self.report.problems.append(f"{self.store.root}: a detection of frame {fid[:12]}: {exc}")
        rows = db.detection_rows(self.conn, self.mid, set(docs))
        new, changed = [], set()
        for det_id, doc in docs.items():
            row = rows.get(det_id)
            if row is None:
                fid = doc["frame_id"]
                ours = fid in inserted or (cat_frames[fid].source_id == self.source if fid in cat_frames else False)
                if ours or doc.get("kind") == Kind.HUMAN or det_id in self._made:
                    new.append(doc)
                    changed.add(fid)
                else:
                    self.report.other_recording += 1
                continue
            verdict = folder_record(doc, row, self._knows, self._refused(det_id))
            if verdict == "take":
                row.doc, row.last_event, row.dirty = doc, self._last_of(det_id, row.last_event), True
                changed.add(doc["frame_id"])
            self.report.behind += verdict == "behind"
        db.insert_detections(self.conn, self.mid, new, self._last_of)
        self._write_rows(rows, {})
        self.report.detections += len(new)
        return changed

    def _originals(self, frames: dict[str, dict]):
        """Bring the originals of the frames new to the catalogue into its file store: what arrived, and
        the frames whose original did not (named in the report's problems)."""
        absent = set(frames) - db.known_frames(self.conn, self.mid, set(frames))
        missing = absent - db.known_originals(self.conn, absent)
        wanted = [(fid, frames[fid]["original"], self.store.root / frames[fid]["original"]) for fid in sorted(missing)]
        arrived, problems = self.files.put(wanted)
        self.report.problems += problems
        self.report.originals += sum(a.copied for a in arrived)
        self.report.bytes += sum(a.size for a in arrived if a.copied)
        return arrived, missing - {a.sha256 for a in arrived}

    def _knows(self, event_id: str) -> bool:
        return event_id in self.folder_events.ids

    def _refused(self, record_id: str) -> bool:
        """Whether the folder's last event on the record is one the catalogue refused (a conflict)."""
        if self._conflicted is None:
            self._conflicted = db.conflicted_events(self.conn, self.mid)
        return self._last_of(record_id) in self._conflicted

    def _last_of(self, record_id: str, default: str | None = None) -> str | None:
        return self.folder_events.last.get(record_id, default)

    @property
    def _made(self) -> set[str]:
        return self.folder_events.made

