"""The ground side's door: mission folders recorded elsewhere, and labelled image folders.

Two kinds of PATH:

* a **mission folder** (it holds ``log.json``): the log is validated, every original is checked
  against its sha256, paths that lead out of the folder are refused; valid frames are copied into
  the workspace mission with their detections, crops and events.
* a **labelled image folder** (harvest.dataset.ingest_labels): images with YOLO txt (found where Ultralytics finds them: the last
  ``/images/`` becomes ``/labels/``), COCO json or Pascal VOC xml labels. Labels are human ground
  truth: boxes of kind ``human``, status ``accepted``, frames ``reviewed``. Class names come from a
  data.yaml / classes.txt (YOLO), the categories (COCO) or the xml (VOC), and are mapped onto
  labels/classes.yaml through its aliases and ``--class-map``; names that map nowhere stop the
  import before anything is written, listed in one error.

Either way, re-ingesting adds nothing (frames are their sha256), and an input that cannot be used is
reported with its file and reason, recorded as skipped, and the rest goes on.
"""

from __future__ import annotations

from contextlib import suppress
from pathlib import Path

import numpy as np
from filelock import Timeout

from harvest.atomic import atomic_write_bytes, sync_all
from harvest.background import WriteError
from harvest.classes import Taxonomy
from harvest.dataset.ingest_common import (  # noqa: F401  (re-exported: the ingest API)
    FORMATS,
    IngestError,
    IngestSummary,
    Reporter,
    known_frames,
    open_target,
    skip,
)
from harvest.media import MediaError, inside, sha256_bytes
from harvest.store import MissionStore, StoreError
from harvest.store.intents import note_writes, remove_unfinished
from harvest.types import Detection, Frame, Kind


def is_mission_folder(path: Path) -> bool:
    return (path / MissionStore.LOG_NAME).is_file()


def ingest(
    path: Path,
    target: Path,
    taxonomy: Taxonomy,
    *,
    label_format: str = "auto",
    class_map: dict[str, str] | None = None,
    names: list[str] | None = None,
    report: Reporter | None = None,
    progress=None,
    track=None,
    offset: float = 0.0,
) -> IngestSummary:
    """Import PATH into ``target`` (see the module docstring). ``names``: YOLO class names by id,
    when the folder has no data.yaml or classes.txt. The target mission folder is created only when
    there is something valid to write into it."""
    path = Path(path)
    report = report or (lambda name, reason: None)
    if not path.exists():
        raise IngestError(f"{path}: no such file or folder")
    if not is_mission_folder(path) and not path.is_dir():
        raise IngestError(f"{path}: not a folder (expected a mission folder or an image folder with labels)")
    lock = MissionStore(target).writer_lock()
    try:
        lock.acquire()
    except Timeout:
        raise IngestError(f"{target}: another `harvest record` or `harvest ingest` is writing this mission") from None
    try:
        if (target / MissionStore.LOG_NAME).is_file():
            remove_unfinished(MissionStore(target))  # what a killed ingest or record left uncommitted
        if is_mission_folder(path):
            summary = _ingest_mission(path, target, report, progress)
        else:
            from harvest.dataset.ingest_labels import ingest_labelled

            summary = ingest_labelled(path, target, taxonomy, label_format, class_map or {}, names, report,
                                      progress, track, offset)
        remove_unfinished(MissionStore(target))  # noted files no committed record names (a frame taken meanwhile)
        return summary
    except OSError as exc:  # a file could not be written (a full disk): an import commits once, at the end
        with suppress(OSError, StoreError):
            if (target / MissionStore.LOG_NAME).is_file():
                remove_unfinished(MissionStore(target))  # the files no commit names: room for the next try
        failed = WriteError.of(exc)
        raise IngestError(f"ingest stopped: {failed}. Nothing of this import was committed and its files are "
                          f"removed; {failed.advice()}") from exc
    finally:
        lock.release()


# --- mission folders ------------------------------------------------------------------------------






def _ingest_mission(src: Path, target_root: Path, report: Reporter, progress) -> IngestSummary:
    summary = IngestSummary(kind="mission")
    log_path = src / MissionStore.LOG_NAME
    try:  # read as it is: the source folder is never written (an older layout is converted in memory)
        source = MissionStore(src).view()
        entries = list(source.each_frame())
        source_events = source.events()
    except StoreError as exc:
        raise IngestError(str(exc)) from None
    same_folder = src.resolve() == target_root.resolve()
    known = known_frames(target_root)
    good: list[tuple[Frame, list[Detection]]] = []
    for name, frame, dets, problem in entries:
        if progress is not None:
            progress.update(1)
        try:
            if problem is not None:
                raise ValueError(problem)
            frame_id = _check_frame(src, frame, dets)
        except (MediaError, StoreError, KeyError, TypeError, ValueError) as exc:
            summary.skipped.append((f"{log_path} frame {name}", str(exc)))
            report(f"{log_path} frame {name}", str(exc))
            continue
        if frame_id in known:
            summary.already += 1
            continue
        good.append((frame, dets))
    if same_folder:
        summary.already += len(good)
        good = []
    if not good and not summary.skipped:
        return summary
    target = open_target(target_root)
    for frame, dets in good:
        files = [frame.original, *[d.crop for d in dets if d.crop]]
        note_writes(target.root, frame.frame_id, files)
        for rel in files:
            source_file = inside(src, rel)
            if source_file.is_file():
                atomic_write_bytes(inside(target.root, rel), source_file.read_bytes(), fsync=False)
    sync_all(target.root)
    with target.transaction() as tx:
        events = _events_to_copy(source_events, {f.frame_id for f, _ in good}, tx)
        if not tx.mission.get("model") and source.mission:
            keep = {k: v for k, v in source.mission.items() if k in ("model", "parameters", "vehicle", "runs")}
            if keep:
                tx.update_mission(**keep)
        for frame, dets in good:
            if tx.has_frame(frame.frame_id):
                continue
            tx.add_frame(frame)
            tx.add_detections(dets)
            summary.frames += 1
            summary.boxes += sum(1 for d in dets if d.kind != Kind.RAW)
        if events:
            tx.add_events(events)
        for name, reason in summary.skipped:
            tx.record_skip(name, reason)
    return summary


def _events_to_copy(source_events: list[dict], imported: set[str], tx) -> list[dict]:
    """The audit events that come along: each one that touches an imported frame and whose frames are
    all in the target once the import is done. A bulk action (a gallery relabel of many frames) has
    no single ``frame_id``; its ``frame_ids`` say which frames it spans. An event touching a frame
    that was skipped stays behind, since undoing it would write boxes of a frame that is not there."""
    known = {e.get("event_id") for e in tx.events()}
    out = []
    for event in source_events:
        frames = set(event.get("frame_ids") or ([event["frame_id"]] if event.get("frame_id") else []))
        if event.get("event_id") in known or not frames & imported:
            continue
        if all(f in imported or tx.has_frame(f) for f in frames):
            out.append(event)
    return out


def _check_frame(src: Path, frame: Frame, dets: list[Detection]) -> str:
    """The frame's id when its original is present, inside the folder and matches its sha256."""
    frame_id = str(frame.frame_id)
    original = inside(src, frame.original)
    if not original.is_file():
        raise MediaError(f"original {frame.original} is missing")
    actual = sha256_bytes(original.read_bytes())
    if actual != frame_id:
        raise MediaError(f"original {frame.original} does not match its sha256 (file changed or corrupt)")
    for det in dets:
        if det.crop:
            inside(src, det.crop)
        box = det.box
        if len(box) != 4 or not np.isfinite(np.asarray(box, dtype=float)).all():
            raise MediaError(f"detection {det.det_id} has a malformed box {list(box)}")
    return frame_id


# --- labelled image folders -----------------------------------------------------------------------

