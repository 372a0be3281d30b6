"""``harvest export``: reviewed missions -> a YOLO dataset the Ultralytics trainer takes as it is, or
(``format="coco"``, harvest.dataset.export_coco) the same images and labels as COCO for RF-DETR,
MMDetection and Detectron2.

YOLO layout: ``images/{train,val[,test]}``, ``labels/...`` (one txt per image, empty for backgrounds),
``data.yaml`` (absolute ``path``, ``names`` 0..n-1 from labels/classes.yaml) and ``manifest.json``
(every file's sha256, the frame and detection ids behind each label file, the parameters, and the
export's own hash over all of that). Both formats share everything but the writing: the selection,
the label rule, the split, the tiles and the manifest are computed here once; a layout (YOLO's below,
COCO's in export_coco) only names the files and writes the labels.

* Labels: a label is what a person made or confirmed, never a prediction nobody looked at. A
  frame's labels are its human boxes (drawn in review, or ingested ground truth) and the merged boxes
  an operator accepted, moved or relabelled (:func:`label_boxes`). A pending prediction is never a
  label, whatever the frame's status: ingesting labels onto recorded frames marks them reviewed, and
  their predictions stay predictions. Only reviewed frames are exported. ``include_unreviewed`` adds
  the frames nobody reviewed, with their pending merged predictions as pseudo-labels, flagged per
  file and per detection in the manifest (evaluate never takes them as truth).
* The split is deterministic and grouped: consecutive frames of a mission that look alike (grey
  thumbnails correlating 0.9 or more) or are neighbours in one numbered sequence (a video's frames,
  ``..._000123.jpg`` files) form one group, and a group goes wholly to train or to val, so
  near-identical video frames never straddle the split. A group's split is a hash of the seed and
  its first frame's id (the sha256 of its bytes), so the split follows the frames' content: the
  same frames recorded or ingested under another mission name split the same way. (Before, the key
  was ``mission/n/first-frame-id`` and a renamed mission split differently.)
* Written to a temporary folder beside the target, then renamed into place (the tests judge
  exports with Ultralytics' own check_det_dataset and dataloader, not with a re-read of our own); an existing
  export is replaced only with ``force`` (and stays intact if anything fails). The same input gives
  byte-identical output: names, order and the manifest are deterministic, with no timestamps.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from PIL import Image

from harvest.atomic import atomic_write_bytes, atomic_write_text
from harvest.classes import Taxonomy
from harvest.dataset.export_coco import CocoLayout, coco_next_step
from harvest.dataset.export_once import once_per_frame
from harvest.dataset.export_tiles import MIN_VISIBLE, FrameImages, plan_pieces
from harvest.dataset.export_yolo import YoloLayout
from harvest.likeness import (  # the grouping rule lives there; its names stay importable from here
    FILE_GAP,
    SIMILAR,
    VIDEO_GAP,
    normalised,
    same_group,
    sequence_position,  # noqa: F401
)
from harvest.media import GREY16_MODES, as_rgb, sha256_bytes
from harvest.store import MissionStore
from harvest.types import Detection, Frame, FrameStatus, Kind, Provenance, provenance


class ExportError(RuntimeError):
    """The export cannot be made; the message says why. Nothing was written to the target."""


FORMATS = ("yolo", "coco")
"""What ``harvest export --format`` writes: YOLO (Ultralytics, ``harvest train``) or COCO (RF-DETR, Roboflow,
MMDetection, Detectron2)."""


@dataclass(frozen=True)
class ExportOptions:
    format: str = "yolo"  # one of FORMATS
    val: float = 0.2
    test: float = 0.0
    include_unreviewed: bool = False
    force: bool = False
    seed: int = 0
    geojson: bool = False
    tile: int | None = None  # export tiles of this size (harvest.dataset.export_tiles) instead of whole frames
    tile_overlap: float = 0.2
    background_ratio: float = 0.1  # tiles without labels kept per tile with labels


@dataclass
class ExportSummary:
    path: Path
    images: dict[str, int] = field(default_factory=dict)
    boxes: int = 0
    backgrounds: int = 0
    pseudo: int = 0  # images with pseudo-labels (include_unreviewed)
    pseudo_boxes: int = 0
    unconfirmed: int = 0  # predictions on reviewed frames that nobody confirmed: left out
    export_hash: str = ""
    placed: int | None = None  # detections with a ground position (with geojson)
    duplicates: int = 0  # copies of a frame left out: another mission's copy is exported (export_once)
    conflicts: int = 0  # of them, copies whose labels differ from the exported one
    format: str = "yolo"

    def next_step(self) -> str:
        """What to run on the export (the CLI prints it, the app shows it)."""
        if self.format == "coco":
            return coco_next_step(self.path)
        return f"harvest train {self.path} --model yolov8n.yaml --epochs 30"

    def line(self) -> str:
        split = ", ".join(f"{k} {v}" for k, v in self.images.items())
        pseudo = f", {self.pseudo} with pseudo-labels ({self.pseudo_boxes} boxes)" if self.pseudo else ""
        if self.unconfirmed:
            pseudo += f", {self.unconfirmed} unconfirmed predictions on reviewed frames left out (not labels)"
        if self.duplicates:
            pseudo += (f", {self.duplicates} frames also in another mission exported once (from the first listed"
                       + (f"; {self.conflicts} labelled differently there: manifest 'duplicates')" if self.conflicts
                          else ")"))
        if self.placed is not None:
            pseudo += f", {self.placed} boxes placed on the map (detections.geojson, detections.csv)"
        return (f"{sum(self.images.values())} images ({split}), {self.boxes} boxes, "
                f"{self.backgrounds} backgrounds{pseudo}; export {self.export_hash[:12]}")


@dataclass(frozen=True)
class _Item:
    mission: str
    frame: Frame
    dets: list[Detection]
    pseudo: bool  # the frame was never reviewed: its boxes are pseudo-labels
    group: str  # the id of the group's first frame (the split's key)
    unconfirmed: int = 0  # pending predictions of a reviewed frame, which are not labels


def is_label(det: Detection) -> bool:
    """A human box that is not rejected, or a merged prediction a person accepted, moved or relabelled."""
    return provenance(det) in (Provenance.HUMAN, Provenance.CONFIRMED)


def is_unconfirmed(det: Detection) -> bool:
    """A merged prediction nobody has looked at yet: never a label, at most a pseudo-label."""
    return det.kind == Kind.MERGED and provenance(det) == Provenance.PREDICTION


def label_boxes(view, frame_id: str) -> list[Detection]:
    """A frame's labels: what a person made or confirmed (export's labels, evaluate's ground truth)."""
    return [d for d in view.detections(frame_id) if is_label(d)]


def pseudo_boxes(view, frame_id: str) -> list[Detection]:
    """A frame's unconfirmed merged predictions (pseudo-labels, with ``include_unreviewed`` only)."""
    return [d for d in view.detections(frame_id) if is_unconfirmed(d)]


def signature(path: Path) -> np.ndarray:
    """A frame's look: its 32x18 grey thumbnail, zero mean, unit length (dot product = correlation)."""
    with Image.open(path) as im:
        im.draft("L", (128, 72))  # JPEG: decode at reduced size, much faster for 4K frames
        # 16-bit grey as the model sees it; EXIF rotation is left out: one camera's frames all share it
        seen = as_rgb(im, str(path)) if im.mode in GREY16_MODES else im
        small = np.asarray(seen.convert("L").resize((32, 18), Image.Resampling.BILINEAR), dtype=np.float64)
    return normalised(small)


def _same_group(prev: dict | None, frame: dict, prev_sig, sig) -> bool:
    """Consecutive frames that look alike, or that are neighbours in one numbered sequence
    (harvest.likeness, the rule the recorder stores each frame's group by)."""
    if prev is None:
        return False
    return same_group((prev.source_names or [""])[0], prev_sig, (frame.source_names or [""])[0], sig)


def _select(stores: list[MissionStore], taxonomy: Taxonomy, options: ExportOptions) -> list[_Item]:
    items: list[_Item] = []
    unknown: set[str] = set()
    for store in stores:
        view = store.view()
        name = store.name
        group, last, prev = None, None, None
        for frame in view.frames():
            reviewed = frame.status == FrameStatus.REVIEWED
            if not reviewed and not options.include_unreviewed:
                continue
            dets = label_boxes(view, frame.frame_id)
            guesses = pseudo_boxes(view, frame.frame_id)
            if not reviewed:  # nobody finished this frame: what people did, plus the model's guesses
                dets += guesses
            for d in dets:
                if taxonomy.lookup(d.class_name) is None:
                    unknown.add(d.class_name)
            sig = signature(store.root / frame.original)
            if not _same_group(prev, frame, last, sig):
                group = frame.frame_id  # the content, not the mission's name: see the module docstring
            last, prev = sig, frame
            items.append(_Item(name, frame, dets, not reviewed, group, 0 if not reviewed else len(guesses)))
    if unknown:
        raise ExportError(
            f"classes not in the taxonomy ({taxonomy.source}): {', '.join(sorted(unknown))}; add them or relabel"
        )
    return items


def _split_of(group: str, options: ExportOptions) -> str:
    digest = hashlib.sha256(f"{options.seed}:{group}".encode()).digest()
    u = int.from_bytes(digest[:8], "big") / 2**64
    if u < options.test:
        return "test"
    if u < options.test + options.val:
        return "val"
    return "train"


def _assign_splits(items: list[_Item], options: ExportOptions) -> dict[str, str]:
    """frame_id -> split, by group; a small export still gets a train split (and a val one when it
    has more than one group), moving whole groups, deterministically."""
    groups = sorted({i.group for i in items})
    of_group = {g: _split_of(g, options) for g in groups}
    if "train" not in of_group.values():
        of_group[groups[0]] = "train"
    if len(groups) > 1 and options.val > 0 and "val" not in of_group.values():
        trains = [g for g in groups if of_group[g] == "train"]
        pool = trains[1:] or [g for g in groups if of_group[g] != "train"]
        if pool:
            of_group[pool[-1]] = "val"
    return {i.frame.frame_id: of_group[i.group] for i in items}


def export_dataset(
    stores: list[MissionStore],
    out: Path,
    taxonomy: Taxonomy,
    options: ExportOptions = ExportOptions(),
    *,
    progress: Callable[[], None] | None = None,
) -> ExportSummary:
    out = Path(out).absolute()
    if out.exists() and not options.force:
        raise ExportError(f"{out}: an export is already there; pass --force to replace it")
    if not stores:
        raise ExportError("no missions selected")
    if options.format not in FORMATS:
        raise ExportError(f"format {options.format!r}: must be one of {', '.join(FORMATS)}")
    if options.tile:
        from harvest.onboard.tiles import TileError, check_tile_settings

        try:
            check_tile_settings(options.tile, options.tile_overlap)
        except TileError as exc:
            raise ExportError(str(exc)) from None
        if options.background_ratio < 0:
            raise ExportError(f"--background-ratio {options.background_ratio}: must be 0 or more")
    items, duplicates = once_per_frame(_select(stores, taxonomy, options))
    if not items:
        total = sum(len(s.view().frames()) for s in stores)
        raise ExportError(
            f"nothing to export: the selected missions have {total} frames and none is reviewed "
            "(review them first, or pass --include-unreviewed to use the merged predictions as pseudo-labels)"
        )
    splits = _assign_splits(items, options)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        summary = _write(tmp, out, stores, items, splits, taxonomy, options, progress, duplicates)
        _swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    summary.path = out
    return summary


class Layout(Protocol):
    """How one format names an export's files and writes its labels (the images are written by
    :func:`_write`: the same frames and tiles in every format)."""

    def image_path(self, split: str, name: str) -> str: ...

    def add(self, tmp: Path, split: str, stem: str, image_rel: str, size: tuple[int, int], boxes: np.ndarray,
            class_ids: list[int]) -> dict: ...  # the image's labels; returns the manifest entry's label fields

    def finish(self, tmp: Path, out: Path, present: list[str]) -> dict: ...  # the manifest body's fields


def _layout(options: ExportOptions, taxonomy: Taxonomy) -> Layout:
    if options.format == "coco":
        return CocoLayout(taxonomy.names, ("train", "val", "test") if options.test > 0 else ("train", "val"))
    return YoloLayout(taxonomy.names)


def file_safe(name: str) -> str:
    """A mission's name as a file name's first part: a folder mission's as it is (letters, digits, '.', '_',
    '-'); a catalogue's, which may be any text, made of those characters and a hash of the whole name, so
    it can never reach outside the export or meet another mission's."""
    import re

    if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}", name):
        return name
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", name).strip("-.")[:40] or "mission"
    return f"{slug}-{hashlib.sha256(name.encode()).hexdigest()[:8]}"


def _write(tmp, out, stores, items, splits, taxonomy, options, progress, duplicates) -> ExportSummary:
    roots = {s.name: s.root for s in stores}
    files: list[dict] = []
    summary = ExportSummary(path=out, duplicates=len(duplicates), conflicts=sum(d.labels_differ for d in duplicates),
                            format=options.format)
    summary.unconfirmed = sum(it.unconfirmed for it in items)
    images = FrameImages(roots, plain_readers=options.format == "coco")
    layout = _layout(options, taxonomy)
    pieces = plan_pieces(sorted(items, key=lambda i: (i.mission, i.frame.frame_id)), options.tile,
                         options.tile_overlap, options.background_ratio, options.seed)
    for piece in pieces:
        it, f = piece.item, piece.item.frame
        split = splits[f.frame_id]
        stem = f"{file_safe(it.mission)}_{f.frame_id[:16]}"
        if piece.window is not None:
            stem += "_{}_{}".format(*piece.window[:2])
        data, ext = images.piece_bytes(piece)
        image_rel = layout.image_path(split, f"{stem}{ext}")
        atomic_write_bytes(tmp / image_rel, data, fsync=False)
        dets = [it.dets[k] for k in piece.det_index]
        ids = [taxonomy.lookup(d.class_name) for d in dets]
        labels = layout.add(tmp, split, stem, image_rel, piece.size, piece.boxes, ids)
        pseudo_ids = [d.det_id for d in dets if is_unconfirmed(d)]
        entry = {
            "image": image_rel, "image_sha256": sha256_bytes(data), **labels,
            "mission": it.mission, "frame_id": f.frame_id, "split": split,
            "detections": [d.det_id for d in dets], "pseudo_labels": it.pseudo or bool(pseudo_ids),
            "pseudo_detections": pseudo_ids,
        }
        if piece.window is not None:  # where the tile sits in its frame
            entry["tile"] = {"window": list(piece.window), "offset": list(piece.window[:2])}
        files.append(entry)
        summary.images[split] = summary.images.get(split, 0) + 1
        summary.boxes += len(dets)
        summary.backgrounds += not dets
        summary.pseudo += it.pseudo or bool(pseudo_ids)
        summary.pseudo_boxes += len(pseudo_ids)
        if progress is not None:
            progress()
    present = [s for s in ("train", "val", "test") if s in summary.images]
    written = layout.finish(tmp, out, present)
    if options.geojson:
        summary.placed = write_geo(tmp, stores, [i for i in items if not i.pseudo])
    parameters = {"missions": sorted(roots), "val": options.val, "test": options.test, "seed": options.seed,
                  "include_unreviewed": options.include_unreviewed, "similar": SIMILAR, "video_gap": VIDEO_GAP, "file_gap": FILE_GAP,
                  "classes": taxonomy.names}
    if options.tile:
        parameters["tiles"] = {"tile": options.tile, "overlap": options.tile_overlap,
                               "background_ratio": options.background_ratio, "min_visible": MIN_VISIBLE}
    body = {"parameters": parameters, "files": files, **written}
    if duplicates:  # (absent when there are none: an export's hash stays what it was)
        body["duplicates"] = [d.record() for d in duplicates]
    export_hash = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    summary.export_hash = export_hash
    manifest = {"export_hash": export_hash, "format": options.format, **body}  # (the format shows in the files'
    # paths and the body's keys, so the hash covers it, and a YOLO export's hash stays what it was)
    atomic_write_text(tmp / "manifest.json", json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    return summary


def geo_rows(stores: list[MissionStore], items) -> list[dict]:
    """One row per exported detection: class, score, frame, time, and its ground position if known."""
    from dataclasses import asdict

    from harvest.catalog import placed_detections

    views = {s.name: s.view() for s in stores}
    rows = []
    ordered = sorted(items, key=lambda i: (i.mission, i.frame.frame_id))
    for mission in sorted({it.mission for it in ordered}):
        pairs = [(it.frame, it.dets) for it in ordered if it.mission == mission]
        rows += [asdict(p) for p in placed_detections(mission, views[mission], pairs)]
    return [{("class" if k == "class_name" else k): v for k, v in r.items()} for r in rows]


def write_geo(folder: Path, stores: list[MissionStore], items) -> int:
    """detections.geojson (a Feature per placed detection) and detections.csv (every detection)."""
    import csv
    import io

    rows = geo_rows(stores, items)
    features = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [r["lon"], r["lat"]]},
                 "properties": {k: v for k, v in r.items() if k not in ("lat", "lon")}}
                for r in rows if r["lat"] is not None]
    atomic_write_text(folder / "detections.geojson",
                      json.dumps({"type": "FeatureCollection", "features": features}, indent=1, sort_keys=True) + "\n")
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else ["mission"], lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(folder / "detections.csv", buf.getvalue())
    return len(features)


def _swap_into_place(tmp: Path, out: Path) -> None:
    """Rename the finished export into place; an old one is moved aside first and removed last."""
    out.parent.mkdir(parents=True, exist_ok=True)
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    if out.exists():
        os.replace(out, old)
    try:
        os.replace(tmp, out)
    except BaseException:
        if old.exists():
            os.replace(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)
