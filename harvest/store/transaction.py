"""Transaction: a view of a mission that can change, committed together or not at all.

A block it changes is copied first (its records are shared and replaced, never edited in place), and
the frames whose digest rows change are noted, so the store writes only the changed blocks, their
digests remade only where a frame changed, then the manifest (harvest.store.mission).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from harvest.store import segments as layout
from harvest.store.files import table_docs
from harvest.store.log_file import StoreError
from harvest.store.segments import Block, Digest, Journal
from harvest.store.view import MissionView, utc_now
from harvest.types import Detection, Frame


class Transaction(MissionView):
    """A view that can also change the log; its changes are committed together, or not at all."""

    def __init__(self, root: Path, manifest: dict, files):
        super().__init__(root, manifest, files)
        self._blocks: dict[int, Block] = {}  # changed (copied) blocks, by number
        self._touched: dict[int, set[str]] = {}  # frames of a changed block whose digest row changes
        self._journals: dict[int, Journal] = {}
        self._placed: dict[str, int] = {}  # frames added in this transaction -> block
        self._extra_blocks = 0
        self._extra_journals = 0
        self._mission_fields: dict[str, Any] = {}
        self._skipped: dict[str, dict] | None = None  # source -> record, once changed
        self._skipped_dirty = False

    def hold(self, frames: Callable[[MissionView], Iterable[str]]) -> None:
        """Nothing to do: a folder's transaction holds the mission's one lock from its start, so no other
        writer runs beside it (the catalogue's, which locks frame by frame, locks ``frames(view)`` here)."""

    # --- pieces: changed copies first ---------------------------------------------------------------
    def _block_count(self) -> int:
        return len(self._segments) + self._extra_blocks

    def _block(self, n: int) -> Block:
        if n in self._blocks:
            return self._blocks[n]
        return super()._block(n)

    def _writable(self, n: int, frame_id: str | None = None) -> Block:
        """Block ``n``, copied on first change; ``frame_id``: the frame whose digest row changes."""
        if n not in self._blocks:
            self._blocks[n] = super()._block(n).copy() if n < len(self._segments) else Block({})
            self._touched[n] = set()
        if frame_id is not None:
            self._touched[n].add(frame_id)
        return self._blocks[n]

    def new_digest(self, n: int) -> Digest:
        """The digest of a changed block: its untouched frames' rows are those of the digest before."""
        before = super()._digest(n) if n < len(self._segments) else None
        return Digest(self._blocks[n].digest(before, self._touched[n]))

    def _digest(self, n: int) -> Digest:
        if n in self._blocks:
            return self.new_digest(n)
        return super()._digest(n)

    def _segment_counts(self, n: int) -> dict:
        return self._blocks[n].counts() if n in self._blocks else super()._segment_counts(n)

    def _journal_count(self) -> int:
        return len(self._journal) + self._extra_journals

    def _journal_block(self, n: int) -> Journal:
        if n in self._journals:
            return self._journals[n]
        return super()._journal_block(n)

    def _writable_journal(self, n: int) -> Journal:
        if n not in self._journals:
            self._journals[n] = super()._journal_block(n).copy() if n < len(self._journal) else Journal({})
        return self._journals[n]

    def _find(self, frame_id: str) -> int | None:
        if frame_id in self._placed:
            return self._placed[frame_id]
        return super()._find(frame_id)  # blocks on disk: frames never move

    @property
    def mission(self) -> dict:  # type: ignore[override]
        return {**super().mission, **self._mission_fields}

    @property
    def changed(self) -> bool:
        return bool(self._blocks or self._journals or self._mission_fields or self._skipped_dirty)

    # --- changes ------------------------------------------------------------------------------------
    def add_frame(self, frame: Frame) -> None:
        if self.has_frame(frame.frame_id):
            raise StoreError(f"frame {frame.frame_id} is already in the mission")
        last = self._block_count() - 1
        if last < 0 or len(self._block(last).frames) >= layout.SEGMENT_FRAMES:
            self._extra_blocks += 1
            last = self._block_count() - 1
        self._writable(last, frame.frame_id).add_frame(frame.to_doc())
        self._placed[frame.frame_id] = last

    def add_detections(self, detections: Iterable[Detection]) -> None:
        for det in detections:
            n = self._find(det.frame_id)
            if n is None:  # a box of a frame the log does not have: kept, in the newest block, as before
                if self._block_count() == 0:
                    self._extra_blocks += 1
                n = self._block_count() - 1
            self._writable(n, det.frame_id).put_detection(det.to_doc())

    def add_source_name(self, frame_id: str, source_name: str) -> bool:
        """Record that ``source_name`` holds the same bytes as a frame we have; False if known."""
        n = self._find(frame_id)
        if n is None:
            raise StoreError(f"no frame {frame_id} in the mission")
        doc = self._block(n).frame(frame_id)
        names = list(doc.get("source_names") or [])
        if source_name in names:
            return False
        self._writable(n, frame_id).set_frame(frame_id, {"source_names": [*names, source_name]})
        return True

    def set_frame_status(self, frame_id: str, status: str) -> None:
        self.set_frame_fields(frame_id, status=str(status))

    def set_frame_fields(self, frame_id: str, **fields: Any) -> None:
        n = self._find(frame_id)
        if n is None:
            raise StoreError(f"no frame {frame_id} in the mission")
        self._writable(n, frame_id).set_frame(frame_id, dict(fields))

    def _skip_table(self) -> dict[str, dict]:
        if self._skipped is None:
            self._skipped = {d.get("source"): dict(d) for d in table_docs(self._manifest.get("skipped", {}))}
        return self._skipped

    def record_skip(self, source: str, reason: str) -> None:
        """Remember an input that could not be used (one record per source; the latest reason)."""
        self._skip_table()[source] = {"source": source, "reason": reason, "at": utc_now()}
        self._skipped_dirty = True

    def clear_skips(self, sources) -> None:
        """Forget the skip records of inputs that have now been taken."""
        table = self._skip_table()
        for source in set(sources):
            if table.pop(source, None) is not None:
                self._skipped_dirty = True

    def skipped(self) -> list[dict]:
        return list(self._skip_table().values()) if self._skipped is not None else super().skipped()

    def counts(self) -> dict[str, Any]:
        out = super().counts()
        out["skipped"] = len(self.skipped())
        return out

    def add_events(self, events: Iterable[dict]) -> None:
        for event in events:
            last = self._journal_count() - 1
            if last < 0 or len(self._journal_block(last).events) >= layout.JOURNAL_EVENTS:
                self._extra_journals += 1
                last = self._journal_count() - 1
            self._writable_journal(last).append(dict(event))

    def _mark_event(self, event_id: str, fields: dict) -> None:
        for n in reversed(range(self._journal_count())):
            if any(e.get("event_id") == event_id for e in self._journal_block(n).events.values()):
                self._writable_journal(n).mark(event_id, fields)
                return

    def update_mission(self, **fields: Any) -> None:
        self._mission_fields.update(fields)

    def apply_change(self, change) -> None:
        """Write a review change (harvest.review.Change): put/remove detections, set frame fields,
        record its event, and mark the event it undoes."""
        for det in change.put:
            n = self._find(det.frame_id)
            if n is None:
                raise StoreError(f"detection {det.det_id}: frame {det.frame_id} is not in the mission")
            self._writable(n, det.frame_id).put_detection(det.to_doc())
        for det_id in change.remove:
            for frame_id in change.frame_ids:
                n = self._find(frame_id)
                found = None if n is None else self._block(n).detection(det_id)
                if found is not None:
                    self._writable(n, found["frame_id"]).remove_detection(det_id)
                    break
        for frame_id, fields in change.frames.items():
            if self._find(frame_id) is not None:
                self.set_frame_fields(frame_id, **fields)
        if change.undoes:
            self._mark_event(change.undoes, {"undone_by": change.event["event_id"]})
        self.add_events([change.event])

    # --- what the store writes ------------------------------------------------------------------------
    def changed_blocks(self) -> dict[int, Block]:
        return self._blocks

    def changed_journals(self) -> dict[int, Journal]:
        return self._journals

    def manifest_after(self, names: dict[int, tuple[str, str]], journal_names: dict[int, str]) -> dict:
        """The manifest naming the new files of the changed blocks (``names``: number -> (frames, digest))."""
        manifest = {k: dict(v) for k, v in self._manifest.items()}
        segments = {int(v["number"]): dict(v) for v in self._manifest.get("segments", {}).values()}
        for n, (frames_name, digest_name) in names.items():
            segments[n] = {"number": n, "file": frames_name, "digest": digest_name, "counts": self._blocks[n].counts()}
        manifest["segments"] = {str(n + 1): segments[n] for n in sorted(segments)}
        journal = {int(v["number"]): dict(v) for v in self._manifest.get("journal", {}).values()}
        for n, name in journal_names.items():
            journal[n] = {"number": n, "file": name, "events": len(self._journals[n].events)}
        manifest["journal"] = {str(n + 1): journal[n] for n in sorted(journal)}
        if self._mission_fields:
            manifest["mission"] = {"1": self.mission}
        if self._skipped is not None:
            manifest["skipped"] = {str(k + 1): doc for k, doc in enumerate(self._skipped.values())}
        return manifest
