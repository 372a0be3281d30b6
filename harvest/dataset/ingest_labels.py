"""Labelled image folders into a mission: images with YOLO txt, COCO json or Pascal VOC xml labels.

Labels are human ground truth: boxes of kind ``human``, status ``accepted``, frames ``reviewed`` and
``predicted=False`` (a later ``harvest record`` adds the model's boxes to them). YOLO labels are
found where Ultralytics finds them (the last ``/images/`` becomes ``/labels/``). Class names come
from a data.yaml / classes.txt (YOLO), the categories (COCO) or the xml (VOC), and are mapped onto
labels/classes.yaml through its aliases and ``--class-map``; names that map nowhere stop the import
before anything is written, listed in one error. Frames recorded before get their labels attached.
Only what lies in the folder is read: a symbolic link out of it (an image, a label file, a folder) is
not followed, and is named in the skipped list (images, labels) or the notes (other files).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from harvest.atomic import atomic_write_bytes, sync_all
from harvest.clock import utc_iso
from harvest.dataset.ingest_common import FORMATS, IngestError, IngestSummary, known_frames, open_target, skip
from harvest.dataset.label_formats import (
    CocoSet,
    LabelFileError,
    dataset_link_out,
    find_class_names_file,
    find_coco_files,
    read_class_names,
    read_coco,
    read_voc,
    voc_label_path,
    yolo_label_path,
)
from harvest.geometry import xywhn_to_xyxy
from harvest.likeness import GroupTracker
from harvest.media import IMAGE_EXTENSIONS, MediaError, crop_jpeg, decode_image, link_out_of, sha256_bytes
from harvest.store import MissionStore
from harvest.store.intents import note_writes
from harvest.store.mission import utc_now
from harvest.telemetry import TelemetryError, coco_meta_position, join_positions, parse_time
from harvest.types import Detection, Frame, FrameStatus, Kind, Status
from harvest.yolo_format import LabelError, parse_yolo_txt


@dataclass(frozen=True)
class _LabelSource:
    """How to find the labels of each image, once the format is known."""

    fmt: str
    names: list[str] | None = None  # YOLO class names by id
    coco: CocoSet | None = None


def _images_under(folder: Path, summary: IngestSummary, report) -> list[Path]:
    """The images under the folder. A symbolic link that leaves it is skipped and named: an image
    link in the skipped list, any other (a label file, a folder) in the notes."""
    images, others = [], []
    for p in sorted(folder.rglob("*")):
        real = link_out_of(folder, p) if p.is_symlink() else None
        is_image = p.suffix.lower() in IMAGE_EXTENSIONS
        if real is not None and is_image:
            skip(summary, report, str(p), f"a link to {real}, outside {folder}: not followed")
        elif real is not None:
            others.append(f"{p} (to {real})")
        elif is_image and p.is_file():
            images.append(p)
    if others:
        summary.notes.append(f"links out of {folder}, not followed: {', '.join(others)}")
    return images


def _label_file(folder: Path, label: Path) -> Path:
    """A label file, refused when a link takes it out of the dataset: the folder, or for the
    Ultralytics layout given its images/ folder, the folder holding both images/ and labels/."""
    out = dataset_link_out(folder, label)
    if out is not None:
        raise LabelFileError(f"{label}: a link to {out[1]}, outside {out[0]}: not followed")
    return label


def _choose_format(folder: Path, images: list[Path], wanted: str, summary: IngestSummary,
                   names: list[str] | None = None) -> _LabelSource:
    if wanted not in FORMATS:
        raise IngestError(f"unknown label format {wanted!r}; expected one of {', '.join(FORMATS)}")
    has_yolo = any(yolo_label_path(p).is_file() for p in images)
    coco_files = find_coco_files(folder) if wanted in ("auto", "coco") else []
    has_voc = any(voc_label_path(p, folder) for p in images[:50]) if wanted in ("auto", "voc") else False
    fmt = wanted
    if wanted == "auto":
        fmt = "yolo" if has_yolo else "coco" if coco_files else "voc" if has_voc else ""
        if not fmt:
            raise IngestError(f"{folder}: found no YOLO txt, COCO json or VOC xml labels for its {len(images)} images")
    if fmt == "yolo" and names:
        summary.notes.append(f"class names given: {', '.join(names)}")
        return _LabelSource("yolo", names=list(names))
    if fmt == "yolo":
        names_file = find_class_names_file(folder, images)
        if names_file is None:
            raise IngestError(
                f"{folder}: YOLO labels need class names: put a data.yaml or classes.txt in the folder, "
                "or pass --names 'swimmer,boat,...' (in id order)"
            )
        try:
            names = read_class_names(names_file)
        except LabelFileError as exc:
            raise IngestError(str(exc)) from None
        summary.notes.append(f"class names from {names_file}")
        return _LabelSource("yolo", names=names)
    if fmt == "coco":
        if not coco_files:
            raise IngestError(f"{folder}: no COCO json file found")
        try:
            coco = CocoSet(tuple(read_coco(path) for path in coco_files))
        except LabelFileError as exc:
            raise IngestError(str(exc)) from None
        summary.notes.append(f"labels from {', '.join(map(str, coco_files))}")
        return _LabelSource("coco", coco=coco)
    return _LabelSource("voc")


def _read_labels(image: Path, folder: Path, source: _LabelSource, width: int, height: int, summary):
    """(boxes xyxy, source class names) of one image; empty when it has no labels (a background)."""
    if source.fmt == "yolo":
        label = yolo_label_path(image)
        if not label.is_file():
            return np.zeros((0, 4)), []
        _label_file(folder, label)
        try:
            parsed = parse_yolo_txt(label.read_text(encoding="utf-8-sig"))
        except (LabelError, UnicodeDecodeError) as exc:
            raise LabelFileError(f"{label}: {exc}") from None
        if len(parsed.class_ids) and parsed.class_ids.max() >= len(source.names):
            raise LabelFileError(f"{label}: class id {int(parsed.class_ids.max())} has no name ({len(source.names)} names)")
        boxes = np.clip(xywhn_to_xyxy(parsed.xywhn, width, height), 0, [width, height, width, height])
        return boxes, [source.names[c] for c in parsed.class_ids]
    if source.fmt == "coco":
        coco, record, by_stem = source.coco.lookup(image)
        if record is None:
            raise LabelFileError(f"{image.name}: no image record in {source.coco.describe()}")
        if by_stem:
            summary.stem_matches += 1
        labels = coco.labels(record)
        _check_size(image, labels, width, height, coco.path)
        summary.meta_positions[image] = coco_meta_position(record)
        return labels.boxes, labels.names
    xml = voc_label_path(image, folder)
    if xml is None:
        return np.zeros((0, 4)), []
    labels = read_voc(_label_file(folder, xml))
    _check_size(image, labels, width, height, xml)
    return labels.boxes, labels.names


def _check_size(image: Path, labels, width: int, height: int, label_file: Path) -> None:
    if labels.width and labels.height and (labels.width, labels.height) != (width, height):
        raise LabelFileError(
            f"{label_file}: says {image.name} is {labels.width}x{labels.height}, the image is {width}x{height}"
        )


def ingest_labelled(folder, target_root, taxonomy, label_format, class_map, names, report, progress,
                     track=None, offset: float = 0.0) -> IngestSummary:
    summary = IngestSummary(kind="labelled")
    images = _images_under(folder, summary, report)
    if not images:
        outside = f"; {len(summary.skipped)} links out of it not followed" if summary.skipped else ""
        raise IngestError(f"{folder}: no images ({', '.join(sorted(IMAGE_EXTENSIONS))}){outside}")
    try:
        source = _choose_format(folder, images, label_format, summary, names)
    except IngestError as exc:  # a label file that is a link out of the folder may be why: say so
        links = [n for n in summary.notes if n.startswith("links out of")]
        raise IngestError("; ".join([str(exc), *links])) from None
    summary.label_format = source.fmt
    used = _names_used(folder, images, source)
    mapping = taxonomy.map_names(sorted(used), class_map)  # TaxonomyError before anything is written
    if track is not None:  # clocks that do not overlap: refuse before anything is written
        join_positions(track, [_quick_time(p) for p in images], offset)

    known = known_frames(target_root)
    target: MissionStore | None = None
    frames: list[Frame] = []
    detections: list[Detection] = []
    seen: dict[str, bool] = {}
    groups = GroupTracker()  # near-identical consecutive images share a group (the review order's)
    frame_times: list[float | None] = []
    attach: set[str] = set()  # recorded frames that get their labels now
    extra_names: list[tuple[str, str]] = []
    recorded_at = utc_now()
    for image in images:
        if progress is not None:
            progress.update(1)
        try:
            data = image.read_bytes()
        except OSError as exc:
            skip(summary, report, str(image), f"cannot read ({exc.strerror or exc})")
            continue
        sha = sha256_bytes(data)
        if sha in seen or known.get(sha):  # this file, or one with its bytes and labels, is in already
            summary.already += 1
            extra_names.append((sha, str(image)))
            continue
        try:
            decoded = decode_image(data, str(image))
            boxes, names = _read_labels(image, folder, source, decoded.width, decoded.height, summary)
        except (MediaError, LabelFileError) as exc:
            skip(summary, report, str(image), str(exc).removeprefix(f"{image}: "))
            continue
        if target is None:
            target = open_target(target_root)
        if sha in known:  # recorded before, now its ground truth arrives: attach the labels
            attach.add(sha)
            extra_names.append((sha, str(image)))
        else:
            original = f"originals/{sha}{decoded.ext}"
            note_writes(target.root, sha, [original])
            atomic_write_bytes(target.root / original, data, fsync=False)
            position = summary.meta_positions.get(image) or decoded.gps
            taken_at = decoded.taken_at or (utc_iso(position["time"]) if position and position.get("time") else None)
            frame = Frame(frame_id=sha, original=original, source_names=(str(image),), width=decoded.width,
                          height=decoded.height, taken_at=taken_at, status=FrameStatus.REVIEWED,
                          recorded_at=recorded_at, position=position, predicted=False,
                          group=groups.group_of(sha, str(image), decoded.rgb))
            frames.append(frame)
            frame_times.append(_time_of(frame, image))
        seen[sha] = True
        for box, name in zip(boxes.tolist(), names, strict=True):
            class_id = mapping[name]
            if class_id is None:
                summary.dropped += 1
                continue
            det_id = str(uuid.uuid4())
            crop = f"crops/{det_id}.jpg"
            note_writes(target.root, sha, [crop])
            atomic_write_bytes(target.root / crop, crop_jpeg(decoded.rgb, box), fsync=False)
            detections.append(Detection(
                det_id=det_id, frame_id=sha, box=tuple(box), class_id=class_id,
                class_name=taxonomy.name(class_id), score=1.0, kind=Kind.HUMAN, status=Status.ACCEPTED,
                class_scores={taxonomy.name(class_id): 1.0}, crop=crop,
            ))
    if summary.stem_matches:
        summary.notes.append(
            f"{summary.stem_matches} images matched their COCO record by file stem only (the file_name there differs)"
        )
    if target is None:
        if not summary.skipped and not extra_names:
            return summary
        target = open_target(target_root)
    if track is not None and frames:
        positions = join_positions(track, frame_times, offset)  # TelemetryError: clocks do not overlap
        frames = [replace(f, position=p) if p else f for f, p in zip(frames, positions, strict=True)]
    summary.positioned = sum(1 for f in frames if f.position)
    sync_all(target.root)
    by_frame: dict[str, list[Detection]] = {}
    for d in detections:
        by_frame.setdefault(d.frame_id, []).append(d)
    with target.transaction() as tx:
        for frame in frames:
            if tx.has_frame(frame.frame_id):
                summary.already += 1
                continue
            tx.add_frame(frame)
            tx.add_detections(by_frame.get(frame.frame_id, []))
            summary.frames += 1
            summary.boxes += len(by_frame.get(frame.frame_id, []))
        for sha in sorted(attach):
            if tx.has_frame(sha) and tx.frame(sha).status != FrameStatus.REVIEWED:
                tx.add_detections(by_frame.get(sha, []))
                tx.set_frame_status(sha, FrameStatus.REVIEWED)
                summary.labelled += 1
                summary.boxes += len(by_frame.get(sha, []))
        for sha, name in extra_names:
            if tx.has_frame(sha):
                tx.add_source_name(sha, name)
        for name, reason in summary.skipped:
            tx.record_skip(name, reason)
        tx.clear_skips(name for frame in frames for name in frame.source_names)
    return summary


def _quick_time(image: Path) -> float | None:
    """An image's time without decoding it: EXIF DateTimeOriginal/DateTime, else the file time."""
    from PIL import ExifTags, Image

    try:
        with Image.open(image) as im:
            exif = im.getexif()
            value = exif.get_ifd(ExifTags.IFD.Exif).get(ExifTags.Base.DateTimeOriginal) or exif.get(ExifTags.Base.DateTime)
        if value:
            return parse_time(str(value))
    except Exception:  # unreadable images are reported by the import itself
        pass
    try:
        return image.stat().st_mtime
    except OSError:
        return None


def _time_of(frame: Frame, image: Path) -> float | None:
    """A frame's time for the telemetry join: EXIF or COCO meta time, else the file's modification time."""
    if frame.taken_at:
        try:
            return parse_time(frame.taken_at)
        except TelemetryError:
            pass
    try:
        return image.stat().st_mtime
    except OSError:
        return None


def _names_used(folder: Path, images: list[Path], source: _LabelSource) -> set[str]:
    """The source class names that boxes actually use (a name nobody uses needs no mapping)."""
    if source.fmt == "yolo":
        used_ids: set[int] = set()
        for image in images:
            label = yolo_label_path(image)
            if not label.is_file():
                continue
            try:
                used_ids.update(parse_yolo_txt(_label_file(folder, label).read_text(encoding="utf-8-sig")).class_ids.tolist())
            except (LabelError, LabelFileError, UnicodeDecodeError, OSError):
                continue  # reported per image later
        return {source.names[i] for i in used_ids if i < len(source.names)}
    if source.fmt == "coco":
        return source.coco.used_names()
    used: set[str] = set()
    for image in images:
        xml = voc_label_path(image, folder)
        if xml is None:
            continue
        try:
            used.update(read_voc(_label_file(folder, xml)).names)
        except LabelFileError:
            continue  # reported per image later
    return used
