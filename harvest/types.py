"""The records of a mission log, as frozen dataclasses with plain-JSON round trips.

Ids are ours, never TinyDB's: a frame is the sha256 of its original bytes, a detection a uuid.
Boxes are pixel ``x1, y1, x2, y2`` in the original frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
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

    def to_doc(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["source_names"] = list(self.source_names)
        doc["status"] = str(self.status)
        return doc

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> Frame:
        fields = {k: doc.get(k) for k in cls.__dataclass_fields__ if k in doc}
        fields["source_names"] = tuple(doc.get("source_names") or ())
        return cls(**fields)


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

    def to_doc(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["box"] = [float(v) for v in self.box]
        doc["members"] = list(self.members)
        doc["kind"] = str(self.kind)
        doc["status"] = str(self.status)
        return doc

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> Detection:
        fields = {k: doc.get(k) for k in cls.__dataclass_fields__ if k in doc}
        fields["box"] = tuple(float(v) for v in doc["box"])
        fields["members"] = tuple(doc.get("members") or ())
        fields["class_scores"] = dict(doc.get("class_scores") or {})
        return cls(**fields)
