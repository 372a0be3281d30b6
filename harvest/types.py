"""The records of a mission log, as frozen dataclasses with plain-JSON round trips.

Ids are ours, never TinyDB's: a frame is the sha256 of its original bytes, a detection a uuid.
Boxes are pixel ``x1, y1, x2, y2`` in the original frame.
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field
from enum import StrEnum
from typing import Any


class Kind(StrEnum):
    RAW = "raw"  # what the detector fired
    MERGED = "merged"  # what the merge filter made of it
    HUMAN = "human"  # drawn or accepted by a person (ingested labels count as human)


class Status(StrEnum):
    PENDING = "pending"
    ACCEPTED = "accepted"
    RELABELLED = "relabelled"
    REJECTED = "rejected"


CONFIRMED = frozenset({Status.ACCEPTED, Status.RELABELLED})
"""Statuses of a merged prediction that a person confirmed (a move sets ACCEPTED): it is a label."""


class Provenance(StrEnum):
    """Who stands behind a box, as review shows it (line style) and export counts it (labels)."""

    HUMAN = "human"  # drawn in review, or ingested ground truth
    CONFIRMED = "confirmed"  # a prediction a person accepted, moved or relabelled
    PREDICTION = "prediction"  # a prediction nobody confirmed: never a label
    REJECTED = "rejected"


def provenance(det: Detection) -> Provenance:
    if det.status == Status.REJECTED:
        return Provenance.REJECTED
    if det.kind == Kind.HUMAN:
        return Provenance.HUMAN
    if det.kind == Kind.MERGED and det.status in CONFIRMED:
        return Provenance.CONFIRMED
    return Provenance.PREDICTION


class FrameStatus(StrEnum):
    PENDING = "pending"  # recorded, not reviewed
    REVIEWED = "reviewed"  # a person accepted the frame (or its labels were imported as ground truth)


@dataclass(frozen=True)
class Frame:
    frame_id: str
    original: str  # path relative to the mission folder: originals/<sha256>.<ext>
    source_names: tuple[str, ...]
    width: int
    height: int
    taken_at: str | None = None
    position: dict[str, Any] | None = None
    status: str = FrameStatus.PENDING
    recorded_at: str | None = None
    predicted: bool = True  # the model has run on it (False: ingested ground truth, awaiting a record)
    group: str | None = None  # near-identical consecutive frames share one (harvest.likeness, given when stored)
    video_s: float | None = None  # a video file's frame: seconds into its video (what a person finds it by)
    extra: dict[str, Any] = field(default_factory=dict)  # keys this harvest does not know: written back as read

    def to_doc(self) -> dict[str, Any]:
        doc = {
            "frame_id": self.frame_id,
            "original": self.original,
            "source_names": list(self.source_names),
            "width": int(self.width),
            "height": int(self.height),
            "taken_at": self.taken_at,
            "position": dict(self.position) if self.position else None,
            "status": str(self.status),
            "recorded_at": self.recorded_at,
            "predicted": bool(self.predicted),
        }
        if self.group is not None:
            doc["group"] = self.group
        if self.video_s is not None:
            doc["video_s"] = round(float(self.video_s), 4)
        if self.extra:
            doc.update({k: v for k, v in self.extra.items() if k not in doc})
        return doc

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> Frame:
        """The record of a stored frame; keys it does not know go to ``extra`` (a log written by a newer
        harvest, or edited by hand, loses nothing when a record is written back)."""
        fields, extra = _split_doc(doc, _FRAME_FIELDS, _FRAME_REQUIRED, cls)
        fields["source_names"] = tuple(fields.get("source_names") or ())
        position = fields.get("position")
        if position:  # a record's dicts are its own: changing one leaves the cached block alone
            fields["position"] = dict(position)
        fields["extra"] = extra
        return _built(cls, fields)


@dataclass(frozen=True)
class Detection:
    det_id: str
    frame_id: str
    box: tuple[float, float, float, float]
    class_id: int
    class_name: str
    score: float
    kind: str
    status: str = Status.PENDING
    members: tuple[str, ...] = ()  # raw det_ids a merged box came from
    class_scores: dict[str, float] = field(default_factory=dict)  # best score per class among members
    flagged: bool = False  # a protected class met another class in this merge
    crop: str | None = None  # crops/<det_id>.jpg
    tile: tuple[int, int, int, int] | None = None  # a raw box's pass: its tile's window; None: the full frame
    moved: bool = False  # a person moved or resized the box (review.move)
    split: bool = False  # a merge a person split into its members (review.split; it is rejected)
    split_from: str | None = None  # the merge this box was split out of
    track_id: str | None = None  # the object it is across a video's frames (harvest.review.tracks)
    track_fixed: bool = False  # a person set its track (a split): the tracker never moves it again
    extra: dict[str, Any] = field(default_factory=dict)  # keys this harvest does not know: written back as read

    def to_doc(self) -> dict[str, Any]:
        """The stored JSON. A field at its default that older logs never had (tile, moved, split,
        split_from, track_id, track_fixed, extra) is left out, so a log of today's records is no bigger
        than before."""
        doc = {
            "det_id": self.det_id,
            "frame_id": self.frame_id,
            "box": [float(v) for v in self.box],
            "class_id": int(self.class_id),
            "class_name": self.class_name,
            "score": float(self.score),
            "kind": str(self.kind),
            "status": str(self.status),
            "members": list(self.members),
            "class_scores": {str(k): float(v) for k, v in self.class_scores.items()},
            "flagged": bool(self.flagged),
            "crop": self.crop,
        }
        if self.tile is not None:  # stored only for tiled passes: untiled logs stay as small as before
            doc["tile"] = [int(v) for v in self.tile]
        if self.moved:
            doc["moved"] = True
        if self.split:
            doc["split"] = True
        if self.split_from is not None:
            doc["split_from"] = self.split_from
        if self.track_id is not None:
            doc["track_id"] = self.track_id
        if self.track_fixed:
            doc["track_fixed"] = True
        if self.extra:
            doc.update({k: v for k, v in self.extra.items() if k not in doc})
        return doc

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> Detection:
        """The record of a stored detection; keys it does not know go to ``extra``. Cheap on purpose
        (a whole-mission read makes 600,000 of these): one copy of the doc, no deep copies; the JSON
        lists become tuples so a record cannot be changed in place."""
        fields, extra = _split_doc(doc, _DETECTION_FIELDS, _DETECTION_REQUIRED, cls)
        fields["box"] = tuple(fields["box"])
        tile = fields.get("tile")
        if tile is not None:
            fields["tile"] = tuple(tile)
        members = fields.get("members")
        fields["members"] = tuple(members) if members else ()
        scores = fields.get("class_scores")
        fields["class_scores"] = dict(scores) if scores else {}
        fields["extra"] = extra
        return _built(cls, fields)


def _required(cls) -> frozenset[str]:
    return frozenset(k for k, f in cls.__dataclass_fields__.items()
                     if f.default is MISSING and f.default_factory is MISSING)


def _split_doc(doc: dict[str, Any], known: frozenset[str], required: frozenset[str], cls) -> tuple[dict, dict]:
    """A copy of the doc's known fields, and its unknown keys (the usual doc has none: one C-level check)."""
    fields = dict(doc)
    extra = {}
    if not fields.keys() <= known:
        extra = {k: fields.pop(k) for k in fields.keys() - known}
    if not required <= fields.keys():
        missing = ", ".join(sorted(required - fields.keys()))
        raise TypeError(f"{cls.__name__} record without {missing}")
    return fields, extra


def _built(cls, fields: dict[str, Any]):
    """A record from its fields without the dataclass ``__init__``, which sets each field through
    ``object.__setattr__`` and doubles the cost of a whole-mission read. The fields left out have a
    class-level default (the default_factory ones, ``class_scores`` and ``extra``, are always given)."""
    record = object.__new__(cls)
    record.__dict__.update(fields)
    return record


_FRAME_FIELDS = frozenset(Frame.__dataclass_fields__) - {"extra"}
_FRAME_REQUIRED = _required(Frame)
_DETECTION_FIELDS = frozenset(Detection.__dataclass_fields__) - {"extra"}
_DETECTION_REQUIRED = _required(Detection)
