"""How a mission folder's records and review events meet the catalogue's: the rules of a sync, apart
from the SQL that reads and writes them (harvest.store.pg.sync).

Each record in the catalogue remembers ``last_event``, the review event that last set it (None: none
did; it is as recorded). Two rules decide everything:

* **A review event** from the folder, new to the catalogue, goes by the stale-edit rule of
  ``harvest.review.apply`` (the one comparison, harvest.store.stale.as_checked): each record it changes
  must be in the catalogue as the event saw it (its ``before``; a frame's ``frames_before``). Then it is
  *applied*. If the catalogue already holds what the event left (two people made the same edit), it is
  *already* so. Otherwise it is a *conflict*: nothing of it is applied, as apply refuses a stale action
  whole; it is kept, with the record as it wanted it, beside the catalogue's record and the name of who
  changed that (harvest.conflicts). A record the catalogue does not have yet is left to the blocks.
* **A record** of the folder that differs from the catalogue's: the folder's is taken when the
  catalogue's was set by no event or by one the folder has (the folder has seen it, so it is newer:
  track ids, ingested labels, a frame's source names, the parts of a review the events left to the
  blocks), unless the folder's own last event on it was a conflict; otherwise the catalogue changed it
  since the folder last saw it, and the catalogue's stays (the folder is *behind*).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from harvest.store.stale import as_checked
from harvest.types import Detection, Frame

BATCH = 64
"""Frames a sync writes per transaction: a kill loses at most one batch's work, which the next run redoes."""


@dataclass
class Row:
    """A record as the catalogue holds it, read under a row lock for one transaction."""

    doc: dict | None  # None: a detection removed by ``last_event``
    last_event: str | None
    source_id: int | None = None
    dirty: bool = False


def norm_detection(doc: dict) -> dict:
    """A stored detection as harvest.types writes it (an older log's doc gains its defaults): what the
    catalogue keeps and what the rules compare."""
    return Detection.from_doc(doc).to_doc()


def norm_frame(doc: dict) -> dict:
    return Frame.from_doc(doc).to_doc()


def _norm(doc: dict | None) -> dict | None:
    return None if doc is None else norm_detection(doc)


@dataclass
class Verdict:
    state: str  # applied | already | conflict
    clashes: list[tuple[str, str]] = field(default_factory=list)  # (detection | frame, id)


def touched(event: dict) -> tuple[set[str], set[str]]:
    """The detections and frames a review event changes."""
    dets = set(event.get("before") or {}) | set(event.get("after") or {})
    frames = set(event.get("frames_before") or {}) | set(event.get("frames_after") or {})
    return dets, frames


def frames_to_lock(event: dict) -> set[str]:
    """The frames whose rows a transaction applying ``event`` locks: those it changes and those of the
    boxes it changes. Whoever writes a frame's records holds its row (a sync, a review in the catalogue:
    harvest.store.pg.transaction), so a review that read a frame under its lock sees it unchanged."""
    _, frames = touched(event)
    for side in ("before", "after"):
        frames |= {doc["frame_id"] for doc in (event.get(side) or {}).values()
                   if isinstance(doc, dict) and isinstance(doc.get("frame_id"), str)}
    return frames


def judge(event: dict, dets: dict[str, Row], frames: dict[str, Row]) -> Verdict:
    """The verdict on a folder's event against the catalogue's records (``dets``, ``frames``: the rows
    the catalogue has; a record missing from them is not in the catalogue yet)."""
    action = event.get("action")
    before, after = event.get("before") or {}, event.get("after") or {}
    fb, fa = event.get("frames_before") or {}, event.get("frames_after") or {}
    det_ids, frame_ids = touched(event)
    clashes: list[tuple[str, str]] = []
    for det_id in sorted(det_ids):
        row = dets.get(det_id)
        if row is not None and as_checked(row.doc, action) != as_checked(_norm(before.get(det_id)), action):
            clashes.append(("detection", det_id))
    for frame_id in sorted(frame_ids):
        row = frames.get(frame_id)
        if row is not None and any(row.doc.get(k) != v for k, v in (fb.get(frame_id) or {}).items()):
            clashes.append(("frame", frame_id))
    if not clashes:
        return Verdict("applied")
    done = all(dets[d].doc is None and after.get(d) is None or
               as_checked(dets[d].doc, action) == as_checked(_norm(after.get(d)), action)
               for d in det_ids if d in dets)
    done = done and all(frames[f].doc.get(k) == v for f in frame_ids if f in frames
                        for k, v in (fa.get(f) or {}).items())
    return Verdict("already" if done else "conflict", clashes)


def apply_event(event: dict, dets: dict[str, Row], frames: dict[str, Row]) -> set[str]:
    """Write an applied event's records into the rows the catalogue has; returns the frames whose
    digest changes. A record the event removes (an undone drawn box) becomes a tombstone, so a folder
    that still holds it cannot bring it back unseen."""
    event_id = event["event_id"]
    before, after = event.get("before") or {}, event.get("after") or {}
    det_ids, frame_ids = touched(event)
    changed: set[str] = set()
    for det_id in det_ids:
        row = dets.get(det_id)
        if row is None:
            continue
        new = after.get(det_id)
        frame_of = (row.doc or _norm(before.get(det_id)) or {}).get("frame_id")
        row.doc = _norm(new) if new is not None else None
        row.last_event, row.dirty = event_id, True
        changed.add(row.doc["frame_id"] if row.doc else frame_of)
    for frame_id in frame_ids:
        row = frames.get(frame_id)
        fields = (event.get("frames_after") or {}).get(frame_id)
        if row is None or fields is None:
            continue
        row.doc = norm_frame({**row.doc, **fields})
        row.last_event, row.dirty = event_id, True
        changed.add(frame_id)
    return {f for f in changed if f}


def folder_record(folder_doc: dict, row: Row, knows, refused: bool = False) -> str:
    """``same``, ``take`` (the folder's record replaces the catalogue's) or ``behind`` (the catalogue's
    stays); ``knows(event_id)``: whether the folder has that event; ``refused``: the folder's last event
    on the record was a conflict, so its record is that refused edit, and taking it would apply the
    edit after all (an accept refused for one box must not bring in its frame's status or other boxes)."""
    if row.doc == folder_doc:
        return "same"
    if not refused and (row.last_event is None or knows(row.last_event)):
        return "take"
    return "behind"
