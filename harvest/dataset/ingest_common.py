"""What both kinds of import share: the summary, the error, the target mission and the skip rule.

A mission folder (harvest.dataset.ingest) and a labelled image folder (harvest.dataset.ingest_labels)
are imported by different code that reports in one way; this module is what both import, so neither
imports the other's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from harvest.store import MissionStore
from harvest.types import FrameStatus, Kind

FORMATS = ("auto", "yolo", "coco", "voc")


class IngestError(RuntimeError):
    """Nothing can be imported from PATH; the message says why."""


@dataclass
class IngestSummary:
    kind: str = ""
    label_format: str = ""
    frames: int = 0
    already: int = 0
    boxes: int = 0
    dropped: int = 0  # boxes of classes mapped to '-'
    skipped: list[tuple[str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    stem_matches: int = 0  # COCO records found by file stem only
    positioned: int = 0  # frames that got a position (COCO meta or --telemetry)
    meta_positions: dict = field(default_factory=dict, repr=False)
    labelled: int = 0  # frames recorded before that got their ground truth from this import

    def line(self) -> str:
        what = "a mission folder" if self.kind == "mission" else f"{self.label_format.upper()} labels"
        dropped = f", {self.dropped} dropped by the class map" if self.dropped else ""
        attached = f", labels attached to {self.labelled} recorded frames" if self.labelled else ""
        attached += f", {self.positioned} with a position" if self.positioned else ""
        return (f"{self.frames} frames imported from {what} ({self.already} already there){attached}, "
                f"{self.boxes} boxes{dropped}, {len(self.skipped)} skipped")


Reporter = Callable[[str, str], None]



def known_frames(target: Path) -> dict[str, bool]:
    """The target's frames, each with whether it has ground truth already (reviewed, or human boxes)."""
    if not (target / MissionStore.LOG_NAME).is_file():
        return {}
    view = MissionStore.open(target).view()
    return {
        f.frame_id: f.status == FrameStatus.REVIEWED or bool(view.detections(f.frame_id, kind=Kind.HUMAN))
        for f in view.frames()
    }


def open_target(target: Path) -> MissionStore:
    from harvest.onboard.notes import open_or_create

    return open_or_create(target)


def skip(summary: IngestSummary, report: Reporter, name: str, reason: str) -> None:
    summary.skipped.append((name, reason))
    report(name, reason)

