"""The pieces of a segmented mission log: blocks of frames, their digests, and journal blocks.

Why segments: a log that is one file costs the whole mission at every commit and at every read, so at
100,000 frames one relabel took seconds. Here each block of ``SEGMENT_FRAMES`` frames (with their
detections) is a TinyDB file of its own, ``log/frames-<block>.<commit>.json``, and beside it a digest,
``log/digest-<block>.<commit>.json``: per frame only what the review queue and the lookups need (its
status, a summary of its open boxes, :func:`open_summary`, and for the learned review order its group
and features as recorded, harvest.store.features). A commit rewrites the blocks it touched,
then the small manifest ``log.json`` that names the current file of every block: that rename is the
commit. Files are never changed once written (a new commit writes a new name), so a reader can cache
them by name (harvest.store.files).

The audit trail is a journal of the same kind: ``log/events-<block>.<commit>.json``, ``JOURNAL_EVENTS``
events a block, appended to the newest one.

Records are plain dicts and are never changed in place: a transaction replaces a changed record with a
new dict, so a copy of a block costs only its two tables' outer dicts.
"""

from __future__ import annotations

from collections import Counter
from functools import cached_property
from typing import Any

from harvest.store.features import frame_features
from harvest.types import FrameStatus, Kind, Status

SEGMENT_FRAMES = 256
"""Frames per block: an action rewrites one block (about 600 kB at 6 boxes a frame), whatever the mission size."""
JOURNAL_EVENTS = 256
"""Audit events per journal block."""
LOG_DIR = "log"
EDITABLE = (Kind.MERGED, Kind.HUMAN)


def frames_file(number: int, commit: int) -> str:
    return f"{LOG_DIR}/frames-{number:06d}.{commit:06d}.json"


def digest_file(number: int, commit: int) -> str:
    return f"{LOG_DIR}/digest-{number:06d}.{commit:06d}.json"


def events_file(number: int, commit: int) -> str:
    return f"{LOG_DIR}/events-{number:06d}.{commit:06d}.json"


def _next_key(table: dict) -> int:
    return max((int(k) for k in table), default=0) + 1


class Block:
    """One block of frames and their detections (the two TinyDB tables of a frames file)."""

    def __init__(self, tables: dict):
        self.frames: dict[str, dict] = tables.get("frames", {})
        stored: dict[str, dict] = tables.get("detections", {})
        # as stored, a detection names its frame by the frame's key in this block; in memory, by its id
        self._stored = {k: d for k, d in stored.items() if "frame" in d}  # written back as they are, while unchanged
        self.detections = {k: _with_frame_id(d, self.frames) if "frame" in d else d for k, d in stored.items()}

    def copy(self) -> Block:
        """A copy to change: the tables are new, the records shared (they are replaced, never changed)."""
        out = Block({"frames": dict(self.frames), "detections": dict(self.detections)})
        out._stored = dict(self._stored)
        for name in ("frame_key", "dets_of", "det_key"):  # indices are copied and kept in step
            if name in self.__dict__:
                value = self.__dict__[name]
                out.__dict__[name] = {k: list(v) for k, v in value.items()} if name == "dets_of" else dict(value)
        return out

    def tables(self) -> dict:
        """As stored: a detection names its frame by the frame's key in this block ("frame": "12")
        rather than by its 64-character id, which would be a fifth of the file."""
        keys = self.frame_key
        detections = {}
        for k, d in self.detections.items():
            stored = self._stored.get(k)
            if stored is not None:
                detections[k] = stored
                continue
            key = keys.get(d.get("frame_id"))
            if key is None:  # a box whose frame is not in the log keeps its id
                detections[k] = d
            else:
                detections[k] = {"frame": key, **{f: v for f, v in d.items() if f != "frame_id"}}
        return {"frames": self.frames, "detections": detections}

    # --- indices (built on first use) -------------------------------------------------------------
    @cached_property
    def frame_key(self) -> dict[str, str]:
        return {doc["frame_id"]: key for key, doc in self.frames.items()}

    @cached_property
    def dets_of(self) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for key, doc in self.detections.items():
            out.setdefault(doc.get("frame_id"), []).append(key)
        return out

    @cached_property
    def det_key(self) -> dict[str, str]:
        return {doc["det_id"]: key for key, doc in self.detections.items()}

    # --- reads -----------------------------------------------------------------------------------
    def frame(self, frame_id: str) -> dict | None:
        key = self.frame_key.get(frame_id)
        return None if key is None else self.frames[key]

    def frame_docs(self) -> list[dict]:
        return [self.frames[k] for k in sorted(self.frames, key=int)]

    def detections_of(self, frame_id: str) -> list[dict]:
        return [self.detections[k] for k in self.dets_of.get(frame_id, ())]

    def detection(self, det_id: str) -> dict | None:
        key = self.det_key.get(det_id)
        return None if key is None else self.detections[key]

    def detection_docs(self) -> list[dict]:
        return [self.detections[k] for k in sorted(self.detections, key=int)]

    # --- changes (on a copy) ---------------------------------------------------------------------
    def add_frame(self, doc: dict) -> None:
        key = str(_next_key(self.frames))
        self.frames[key] = doc
        if "frame_key" in self.__dict__:
            self.frame_key[doc["frame_id"]] = key

    def set_frame(self, frame_id: str, fields: dict) -> None:
        key = self.frame_key[frame_id]
        self.frames[key] = {**self.frames[key], **fields}

    def put_detection(self, doc: dict) -> None:
        """Insert, or replace the record with the same det_id."""
        key = self.det_key.get(doc["det_id"])
        if key is not None:
            self._stored.pop(key, None)
            old = self.detections[key]
            self.detections[key] = doc
            if old.get("frame_id") != doc.get("frame_id") and "dets_of" in self.__dict__:
                self.dets_of[old.get("frame_id")].remove(key)
                self.dets_of.setdefault(doc.get("frame_id"), []).append(key)
            return
        key = str(self._next_det_key())
        self.detections[key] = doc
        self.det_key[doc["det_id"]] = key
        if "dets_of" in self.__dict__:
            self.dets_of.setdefault(doc.get("frame_id"), []).append(key)

    def _next_det_key(self) -> int:
        nxt = self.__dict__.get("_det_next") or _next_key(self.detections)
        self.__dict__["_det_next"] = nxt + 1
        return nxt

    def remove_detection(self, det_id: str) -> bool:
        key = self.det_key.pop(det_id, None)
        if key is None:
            return False
        doc = self.detections.pop(key)
        self._stored.pop(key, None)
        if "dets_of" in self.__dict__:
            self.dets_of.get(doc.get("frame_id"), []).remove(key)
        return True

    # --- what the manifest and the digest keep ---------------------------------------------------
    def counts(self) -> dict[str, Any]:
        kinds = Counter(d.get("kind") for d in self.detections.values())
        merged = [d for d in self.detections.values() if d.get("kind") in EDITABLE]
        return {
            "frames": len(self.frames),
            "raw": kinds.get(Kind.RAW, 0),
            "merged": kinds.get(Kind.MERGED, 0),
            "human": kinds.get(Kind.HUMAN, 0),
            "reviewed": sum(1 for f in self.frames.values() if f.get("status") == FrameStatus.REVIEWED),
            "by_class": dict(Counter(d.get("class_name") for d in merged)),
            "by_status": dict(Counter(d.get("status") for d in merged)),
        }

    def digest(self, before: Digest | None = None, changed: set[str] | frozenset = frozenset()) -> list[dict]:
        """Per frame, in order: what the review queue and the lookups need without reading this block
        (see :func:`open_summary`). With the digest ``before`` a change, only the ``changed`` frames'
        rows are made again."""
        rows = []
        for doc in self.frame_docs():
            if before is not None and doc["frame_id"] not in changed and doc["frame_id"] in before.by_frame:
                rows.append(before.by_frame[doc["frame_id"]])
                continue
            open_boxes = [d for d in self.detections_of(doc["frame_id"])
                          if d.get("kind") in EDITABLE and d.get("status") != Status.REJECTED]
            row = {"frame_id": doc["frame_id"], "status": doc.get("status"), **open_summary(open_boxes)}
            if not doc.get("predicted", True):
                row["predicted"] = False
            else:  # what the learned review order knows of the frame as recorded (harvest.store.features)
                row["feat"] = [round(v, 4) for v in frame_features(
                    self.detections_of(doc["frame_id"]), doc.get("width", 1), doc.get("height", 1))]
            if doc.get("group"):
                row["group"] = doc["group"]
            rows.append(row)
        return rows


def _with_frame_id(doc: dict, frames: dict[str, dict]) -> dict:
    out = dict(doc)  # a copy (the stored record is kept to be written back as it is), in C: ~3x a comprehension
    out["frame_id"] = frames[out.pop("frame")]["frame_id"]
    return out


def open_summary(boxes: list[dict]) -> dict:
    """A frame's open boxes as the review queue ranks them (harvest.review.frame_risk), computed once
    when the block is written, so opening a mission of 100,000 frames reads no box. Keys at their usual
    value are left out:

    * ``open``: their det_ids (the lookup of a box by id);
    * ``classes``: their class names; ``low``: their lowest score; ``low_pred``: the lowest score of a
      prediction (not a human box);
    * ``mixed``: the classes met in merges of several boxes that joined several classes;
    * ``disagree``: a box whose members disagreed on the class; ``flagged``: a protected class met another.
    """
    out: dict = {"open": [d["det_id"] for d in boxes]}
    if not boxes:
        return out
    out["classes"] = sorted({d.get("class_name") for d in boxes})
    out["low"] = min(float(d.get("score", 1.0)) for d in boxes)
    predicted = [float(d.get("score", 1.0)) for d in boxes if d.get("kind") != Kind.HUMAN]
    if predicted:
        out["low_pred"] = min(predicted)
    mixed: set = set()
    for d in boxes:
        names = set(d.get("class_scores") or {}) | {d.get("class_name")}
        if len(d.get("members") or ()) > 1 and len(names) > 1:
            mixed |= names
        if len(d.get("class_scores") or {}) > 1:
            out["disagree"] = True
        if d.get("flagged"):
            out["flagged"] = True
    if mixed:
        out["mixed"] = sorted(mixed)
    return out


class Digest:
    """A parsed digest file, with its lookups. ``memos``: what the stages above compute from its rows
    (the review queue's arrays, by name), kept as long as the digest, which never changes."""

    def __init__(self, rows: list[dict]):
        self.rows = rows
        self.memos: dict[str, dict] = {}

    @cached_property
    def by_frame(self) -> dict[str, dict]:
        return {r["frame_id"]: r for r in self.rows}

    @cached_property
    def by_open_box(self) -> dict[str, str]:
        return {det_id: r["frame_id"] for r in self.rows for det_id in r.get("open", ())}


class Journal:
    """One journal block: a TinyDB file with the table ``events``."""

    def __init__(self, tables: dict):
        self.events: dict[str, dict] = tables.get("events", {})

    def copy(self) -> Journal:
        return Journal({"events": dict(self.events)})

    def tables(self) -> dict:
        return {"events": self.events}

    def docs(self) -> list[dict]:
        return [self.events[k] for k in sorted(self.events, key=int)]

    def append(self, event: dict) -> None:
        self.events[str(_next_key(self.events))] = event

    def mark(self, event_id: str, fields: dict) -> bool:
        for key, doc in self.events.items():
            if doc.get("event_id") == event_id:
                self.events[key] = {**doc, **fields}
                return True
        return False


def split_whole_log(log: dict) -> tuple[list[Block], list[Journal]]:
    """A whole-file log (schema 2) cut into blocks and journal blocks, in recording order. A
    detection whose frame is not in the log (a hand-edited file) stays, in the last block."""
    frames = [log["frames"][k] for k in sorted(log.get("frames", {}), key=int)]
    dets_of: dict[str, list[dict]] = {}
    for key in sorted(log.get("detections", {}), key=int):
        det = log["detections"][key]
        dets_of.setdefault(det.get("frame_id"), []).append(det)
    blocks: list[Block] = []
    size = SEGMENT_FRAMES
    for start in range(0, len(frames), size):
        block = Block({"frames": {}, "detections": {}})
        for doc in frames[start:start + size]:
            block.add_frame(doc)
            for det in dets_of.pop(doc.get("frame_id"), []):
                block.put_detection(det)
        blocks.append(block)
    stray = [d for ds in dets_of.values() for d in ds]
    if stray:
        if not blocks:
            blocks.append(Block({"frames": {}, "detections": {}}))
        for det in stray:
            blocks[-1].put_detection(det)
    events = [log["events"][k] for k in sorted(log.get("events", {}), key=int)]
    journals = []
    for start in range(0, len(events), JOURNAL_EVENTS):
        journal = Journal({"events": {}})
        for event in events[start:start + JOURNAL_EVENTS]:
            journal.append(event)
        journals.append(journal)
    return blocks, journals
