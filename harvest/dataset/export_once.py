"""One copy of each frame in an export, whichever missions hold it.

Why: a frame's id is the sha256 of its bytes, so the same picture in two missions is one frame. That
happens in practice: a mission folder imported from another laptop and also recorded here, a folder
ingested into two missions, the same flight recorded twice. Exported from both missions, the frame
landed twice, often in two splits, and the same image in train and in val makes the validation
figures lie.

The rules:
* The first mission listed wins.
* A reviewed copy wins over one nobody reviewed: a person's labels beat pseudo-labels.
* Copies whose labels differ are listed in the manifest, so that someone looks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from harvest.types import Detection, Frame


class _Exported(Protocol):
    mission: str
    frame: Frame
    dets: list[Detection]
    pseudo: bool


@dataclass(frozen=True)
class Duplicate:
    """A frame left out of an export because another mission's copy of it is exported."""

    frame_id: str
    kept: str  # the mission whose copy is exported
    left_out: str  # the mission whose copy is not
    labels_differ: bool

    def record(self) -> dict:
        return {"frame_id": self.frame_id, "kept": self.kept, "left_out": self.left_out,
                "labels_differ": self.labels_differ}


def _labels(item: _Exported) -> list[tuple]:
    """What a copy says about its frame: classes and boxes (to a tenth of a pixel)."""
    return sorted((d.class_name, *(round(float(v), 1) for v in d.box)) for d in item.dets)


def once_per_frame(items: list[_Exported]) -> tuple[list[_Exported], list[Duplicate]]:
    """``items`` (in mission order) with each frame once, and the copies left out."""
    copies: dict[str, list[_Exported]] = {}
    for item in items:
        copies.setdefault(item.frame.frame_id, []).append(item)
    out: list[_Exported] = []
    duplicates: list[Duplicate] = []
    for frame_id, its in copies.items():  # dicts keep the order frames were first met in
        winner = next((c for c in its if not c.pseudo), its[0])
        out.append(winner)
        duplicates += [Duplicate(frame_id, winner.mission, c.mission, _labels(c) != _labels(winner))
                       for c in its if c is not winner and c.mission != winner.mission]
    return out, duplicates
