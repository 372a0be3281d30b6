"""MissionView: the queries over one state of a segmented mission log (harvest.store.transaction
changes it).

A view holds the manifest (``log.json``: which file is the current one of every block) and reads
blocks, digests and journal blocks lazily through the store's file cache. A query about one frame
reads the digests (small, cached by name) to find its block, then that block only; so showing a
frame, or changing one, costs the same at 100,000 frames as at 1,000. Whole-mission reads
(``frames()``, ``detections()`` without a frame) read every block once.
"""

from __future__ import annotations

import gc
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from functools import cached_property
from pathlib import Path
from typing import Any

from harvest.clock import utc_iso
from harvest.store.files import table_docs
from harvest.store.log_file import StoreError
from harvest.store.segments import Block, Digest, Journal
from harvest.types import Detection, Frame


def utc_now() -> str:
    """Now, in harvest's one time format (harvest.clock)."""
    return utc_iso()


def records(make: Callable[[dict], Any], docs: Iterable[dict]) -> list:
    """``make`` (Frame.from_doc or Detection.from_doc) of each stored doc. A doc that is no record (a
    hand-edited log without a box, say) is a StoreError naming it, as other defects of a log are."""
    out, doc = [], None
    paused = gc.isenabled()
    if paused:  # 600,000 new records would run the collector over the whole heap many times (half the time)
        gc.disable()
    try:
        for doc in docs:
            out.append(make(doc))
    except (KeyError, TypeError, ValueError) as exc:
        kind = getattr(make, "__self__", make).__name__
        name = (doc or {}).get("det_id") or (doc or {}).get("frame_id") or "?"
        raise StoreError(f"{kind} {name}: the record in the mission log is malformed ({type(exc).__name__}: {exc})"
                         ) from None
    finally:
        if paused:
            gc.enable()
    return out


class MissionView:
    """Queries over one committed state of a mission. Frames and detections come back as
    :class:`~harvest.types.Frame` and :class:`~harvest.types.Detection` records, made here from the
    blocks' stored dicts (the one place records meet the log: ``from_doc`` on the way out,
    ``to_doc`` on the way in); the mission record, skipped inputs, digests and events stay dicts."""

    def __init__(self, root: Path, manifest: dict, files):
        self.root = root
        self._manifest = manifest
        self._files = files

    # --- the manifest -----------------------------------------------------------------------------
    @cached_property
    def mission(self) -> dict:
        docs = table_docs(self._manifest.get("mission", {}))
        return dict(docs[0]) if docs else {}

    @cached_property
    def _segments(self) -> list[dict]:
        return sorted(self._manifest.get("segments", {}).values(), key=lambda s: s["number"])

    @cached_property
    def _journal(self) -> list[dict]:
        return sorted(self._manifest.get("journal", {}).values(), key=lambda s: s["number"])

    @property
    def state(self) -> tuple[str, str, int]:
        """Which committed state this is: (folder, log id, commit number); a new commit, a new value (what
        a fit over this state is cached by: harvest.review.order)."""
        log = next(iter(self._manifest.get("log", {}).values()), {})
        return str(self.root), str(log.get("id", "")), int(log.get("commit", 0))

    @property
    def name(self) -> str:
        return self.mission.get("name", self.root.name)

    # --- the pieces (a transaction overrides these with its changed copies) -------------------------
    def _block_count(self) -> int:
        return len(self._segments)

    def _block(self, n: int) -> Block:
        return self._files.block(self._segments[n]["file"])

    def _digest(self, n: int) -> Digest:
        return self._files.digest(self._segments[n]["digest"])

    def _journal_count(self) -> int:
        return len(self._journal)

    def _journal_block(self, n: int) -> Journal:
        return self._files.journal(self._journal[n]["file"])

    def _segment_counts(self, n: int) -> dict:
        return self._segments[n]["counts"]

    @cached_property
    def _located(self) -> dict[str, int]:
        return self._files.locate(self._segments)

    def _find(self, frame_id: str) -> int | None:
        """The block that holds the frame: the process's index says, this state's digest confirms."""
        n = self._located.get(frame_id)
        if n is not None and n < len(self._segments) and frame_id in MissionView._digest(self, n).by_frame:
            return n
        return None

    # --- the blocks as files, for a copy that takes only what changed (harvest.store.pg.sync) --------
    def block_files(self) -> list[str]:
        """The current file of each block of frames, in order. A file never changes once written, so a
        block whose file is the one a copy took last time holds nothing new for it."""
        return [self._segments[n]["file"] for n in range(len(self._segments))]

    def block(self, n: int) -> Block:
        return self._block(n)

    def block_counts(self, n: int) -> dict:
        """What the manifest counts of block ``n`` (frames, boxes by kind...), read from no block."""
        return self._segment_counts(n)

    def journal_files(self) -> list[str]:
        """The current file of each journal block (of audit events), in order; as :meth:`block_files`."""
        return [self._journal[n]["file"] for n in range(len(self._journal))]

    def journal(self, n: int) -> Journal:
        return self._journal_block(n)

    # --- queries ----------------------------------------------------------------------------------
    def frames(self, status: str | None = None) -> list[Frame]:
        """Frames in recording order, optionally only those of one status."""
        docs = (f for n in range(self._block_count()) for f in self._block(n).frame_docs())
        return records(Frame.from_doc, (f for f in docs if status is None or f.get("status") == status))

    def digest_rows(self) -> list[dict]:
        """Per frame in recording order: frame_id, status and its open boxes, summarised
        (harvest.store.segments.open_summary)."""
        return [r for n in range(self._block_count()) for r in self._digest(n).rows]

    def digests(self) -> list[Digest]:
        """The blocks' digests in order (each memoises what is computed from it: see harvest.review)."""
        return [self._digest(n) for n in range(self._block_count())]

    def page(self, offset: int = 0, limit: int = 50, status: str | None = None) -> list[Frame]:
        rows = self.digest_rows()
        if status is not None:
            rows = [r for r in rows if r.get("status") == status]
        wanted = rows[max(0, offset): max(0, offset) + max(0, limit)]
        return [f for f in (self.frame(r["frame_id"]) for r in wanted) if f is not None]

    def frame(self, frame_id: str) -> Frame | None:
        n = self._find(frame_id)
        doc = None if n is None else self._block(n).frame(frame_id)
        return None if doc is None else records(Frame.from_doc, [doc])[0]

    def has_frame(self, frame_id: str) -> bool:
        return self._find(frame_id) is not None

    def frame_of_source(self, source_name: str) -> str | None:
        """The frame last read from ``source_name`` (a camera may reuse file names); this reads the
        blocks, newest first, since source names are not in the digests."""
        for n in reversed(range(self._block_count())):
            for doc in reversed(self._block(n).frame_docs()):
                if source_name in (doc.get("source_names") or ()):
                    return doc["frame_id"]
        return None

    def each_frame(self) -> Iterator[tuple[str, Frame | None, list[Detection], str | None]]:
        """(frame_id, frame, its detections, problem) for every frame in order, for a copy of the
        whole mission (ingest): a malformed record gives that frame a problem instead of records, so
        one bad record skips one frame, not the mission."""
        for n in range(self._block_count()):
            block = self._block(n)
            for doc in block.frame_docs():
                frame_id = str(doc.get("frame_id", "?"))
                try:
                    frame = Frame.from_doc(doc)
                    dets = [Detection.from_doc(d) for d in block.detections_of(frame_id)]
                except (KeyError, TypeError, ValueError) as exc:
                    yield frame_id, None, [], f"a record in the mission log is malformed ({type(exc).__name__}: {exc})"
                    continue
                yield frame_id, frame, dets, None

    def detections(self, frame_id: str | None = None, kind: str | None = None) -> list[Detection]:
        if frame_id is None:
            dets = [d for n in range(self._block_count()) for d in self._block(n).detection_docs()]
        else:
            n = self._find(frame_id)
            dets = [] if n is None else self._block(n).detections_of(frame_id)
        return records(Detection.from_doc, (d for d in dets if kind is None or d.get("kind") == kind))

    def detection(self, det_id: str) -> Detection | None:
        """By id: an open box is found through the digests; any other (raw, rejected) by reading blocks."""
        doc = self._detection_doc(det_id)
        return None if doc is None else records(Detection.from_doc, [doc])[0]

    def _detection_doc(self, det_id: str) -> dict | None:
        for n in reversed(range(self._block_count())):
            frame_id = self._digest(n).by_open_box.get(det_id)
            if frame_id is not None:
                found = self._block(n).detection(det_id)
                if found is not None:
                    return found
        for n in reversed(range(self._block_count())):
            found = self._block(n).detection(det_id)
            if found is not None:
                return found
        return None

    def skipped(self) -> list[dict]:
        return [dict(d) for d in table_docs(self._manifest.get("skipped", {}))]

    def events(self) -> list[dict]:
        return [e for n in range(self._journal_count()) for e in self._journal_block(n).docs()]

    def events_after(self, event_id: str) -> list[dict] | None:
        """The events after the one with ``event_id``, or None when the trail holds none with it: what a
        reader that has the trail up to that event lacks (harvest.review.order's tally). The journal's
        blocks are walked from the newest, so a reader that is nearly up to date reads the last one."""
        later: list[list[dict]] = []
        for n in reversed(range(self._journal_count())):
            docs = self._journal_block(n).docs()
            for k in range(len(docs) - 1, -1, -1):
                if docs[k].get("event_id") == event_id:
                    return [*docs[k + 1:], *(d for block in reversed(later) for d in block)]
            later.append(docs)
        return None

    def events_newest_first(self) -> Iterator[dict]:
        """The audit trail backwards, reading journal blocks only as far as the caller goes."""
        for n in reversed(range(self._journal_count())):
            yield from reversed(self._journal_block(n).docs())

    def counts(self) -> dict[str, Any]:
        """Frames, raw / merged / human boxes, skipped inputs, reviewed frames; per class and status.
        Summed from the per-block counts the manifest keeps, so it reads no block."""
        total: dict[str, Any] = {"frames": 0, "raw": 0, "merged": 0, "human": 0, "reviewed": 0}
        by_class: Counter = Counter()
        by_status: Counter = Counter()
        for n in range(self._block_count()):
            c = self._segment_counts(n)
            for key in total:
                total[key] += c.get(key, 0)
            by_class.update(c.get("by_class", {}))
            by_status.update(c.get("by_status", {}))
        total["skipped"] = len(self._manifest.get("skipped", {}))
        total["by_class"] = dict(sorted(by_class.items()))
        total["by_status"] = dict(sorted(by_status.items()))
        return total
