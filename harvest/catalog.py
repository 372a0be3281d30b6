"""What a workspace holds, as typed rows: its missions with their counts, its exports, and the
detections of a mission placed on the water. ``harvest missions``, the app's Missions, Export and
Map pages, and the notebook all read these, so a number means the same everywhere.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from harvest.accounts import reviewed_by
from harvest.store import StoreError
from harvest.store.pg.url import is_catalogue_url
from harvest.workspace import list_missions, output_dir


@dataclass(frozen=True)
class MissionRow:
    mission: str
    path: str
    model: str | None
    frames: int
    raw: int
    merged: int
    human: int
    skipped: int
    reviewed: int
    by_class: dict[str, int] = field(default_factory=dict)
    reviewers: dict[str, int] = field(default_factory=dict)  # frames each user accepted (harvest.accounts)
    skipped_inputs: list[dict[str, str]] = field(default_factory=list)  # {source, reason} of each skipped input

    @property
    def reviewed_share(self) -> float:
        return self.reviewed / self.frames if self.frames else 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def mission_rows(workspace: str | Path) -> tuple[list[MissionRow], list[str]]:
    """Every mission of the workspace (a folder, or a catalogue's URL) with its counts; a mission whose
    log cannot be read is a problem line (naming its file), and the others are still listed."""
    rows, problems = [], []
    if is_catalogue_url(workspace):
        from harvest.store.pg import catalogue_missions

        found = [(m.name, f"{m.where} mission {m.name}", m) for m in catalogue_missions(str(workspace))]
    else:
        found = [(s.root.name, str(s.root.resolve()), s) for s in list_missions(Path(workspace))]
    for name, path, store in found:
        try:
            view = store.view()
        except StoreError as exc:
            problems.append(str(exc))
            continue
        c = view.counts()
        model = (view.mission.get("model") or {}).get("path", "")
        rows.append(MissionRow(
            mission=name, path=path, model=Path(model).name or None,
            frames=c["frames"], raw=c["raw"], merged=c["merged"], human=c["human"], skipped=c["skipped"],
            reviewed=c["reviewed"], by_class=dict(c["by_class"]), reviewers=reviewed_by(view.events()),
            skipped_inputs=[{"source": str(s.get("source")), "reason": str(s.get("reason"))} for s in view.skipped()],
        ))
    return rows, problems


SKIPS_SHOWN = 5
"""How many skipped inputs a command's summary names one by one (:func:`skip_lines`)."""


def skip_lines(skipped: Iterable[tuple[str, str]], shown: int = SKIPS_SHOWN,
               where: str = "harvest missions --json") -> list[str]:
    """The lines a summary gives its skipped inputs: ``skip: NAME: REASON`` for the first ``shown``,
    then ``and N more: WHERE`` (``harvest missions --json``, whose ``skipped_inputs`` list every one). A summary
    that said only "2 skipped" left the reasons in the log, and a run that skipped thousands of
    frames must not bury its summary under them. ``harvest record`` and ``harvest ingest`` print these."""
    skipped = list(skipped)
    lines = [f"skip: {name}: {reason}" for name, reason in skipped[:shown]]
    if len(skipped) > shown:
        lines.append(f"and {len(skipped) - shown} more: {where}")
    return lines


@dataclass(frozen=True)
class ExportRow:
    export: str
    images: int
    splits: dict[str, int]
    boxes: int
    pseudo_labelled: int
    tile: int | None
    missions: list[str]
    export_hash: str
    format: str = "yolo"  # yolo or coco (manifests written before COCO export name none: YOLO)


def export_rows(workspace: str | Path | None) -> list[ExportRow]:
    """The exports under ``<workspace>/exports/`` (a catalogue's: harvest.workspace.output_dir), read from
    their manifests."""
    rows = []
    for manifest in sorted(output_dir(workspace, "exports").glob("*/manifest.json")):
        try:
            m = json.loads(manifest.read_text())
        except (OSError, ValueError):
            continue  # half-written or foreign folders are not exports
        splits: dict[str, int] = {}
        for f in m.get("files", []):
            splits[f["split"]] = splits.get(f["split"], 0) + 1
        rows.append(ExportRow(
            export=manifest.parent.name, images=len(m.get("files", [])), splits=dict(sorted(splits.items())),
            boxes=sum(len(f["detections"]) for f in m.get("files", [])),
            pseudo_labelled=sum(bool(f.get("pseudo_labels")) for f in m.get("files", [])),
            tile=(m.get("parameters", {}).get("tiles") or {}).get("tile"),
            missions=list(m.get("parameters", {}).get("missions", [])), export_hash=m.get("export_hash", ""),
            format=m.get("format", "yolo"),
        ))
    return rows


@dataclass(frozen=True)
class PlacedDetection:
    """A detection with its frame, and its position on the water where the frame has one."""

    mission: str
    frame_id: str
    det_id: str
    class_name: str
    score: float
    kind: str
    status: str
    time: str | None
    source: str
    lat: float | None
    lon: float | None


def placed_detections(mission: str, view, frames_with_boxes, camera=None) -> list[PlacedDetection]:
    """``frames_with_boxes``: (frame, detections) pairs. Positions come from harvest.geo (box centre,
    altitude, heading and the camera; see its assumptions)."""
    from harvest.geo import Camera, ground_position

    camera = camera or Camera.from_mission(view.mission)
    out = []
    for f, dets in frames_with_boxes:
        pos = f.position
        for d in dets:
            where = ground_position(pos, d.box, f.width, f.height, camera) if pos else None
            out.append(PlacedDetection(
                mission=mission, frame_id=f.frame_id, det_id=d.det_id, class_name=d.class_name,
                score=round(float(d.score), 4), kind=d.kind, status=d.status,
                time=f.taken_at or (pos or {}).get("time"), source=(f.source_names or [""])[0],
                lat=None if where is None else round(where[0], 7), lon=None if where is None else round(where[1], 7),
            ))
    return out


def track(view) -> list[tuple[float, float]]:
    """(lon, lat) of every positioned frame, in recording order."""
    return [(f.position["lon"], f.position["lat"]) for f in view.frames()
            if f.position and f.position.get("lat") is not None]
