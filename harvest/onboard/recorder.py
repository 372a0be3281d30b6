"""The on-board pipeline: frames -> detector at conf 0.1 -> merge filter -> mission log.

Resumable and idempotent: a frame is the sha256 of its bytes, so running again on the same frames
adds nothing, and a run killed halfway (even with SIGKILL) loses at most the batch it had not
committed yet, which the next run records. Originals (and, with ``crops="onboard"``, crops) are
written (atomically) before the log batch that names them is committed; the log commit is the point
at which a frame exists. By default crops are cut on the ground (harvest.review.crops), and a whole-frame
run decodes a large JPEG reduced (RecordOptions.decode_at_least): a Pi's seconds go to the model.

A commit rewrites only the log blocks its frames fall in (harvest.store.segments), so its cost does
not grow with the mission: commits come every MIN_COMMIT_FRAMES frames, or after MIN_COMMIT_SECONDS
on a slow model, and a SIGKILL loses at most that much work. Every input that cannot be
used is recorded in the mission's ``skipped`` table with the reason, and the run goes on.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import suppress
from dataclasses import dataclass, field, replace
from functools import partial

import numpy as np
from filelock import Timeout

from harvest.atomic import sync_all
from harvest.background import BackgroundWriter, WriteError, prefetch
from harvest.classes import Taxonomy
from harvest.likeness import GroupTracker
from harvest.media import (
    DecodedImage,
    MediaError,
    crop_jpeg,
    decode_image,
    sha256_bytes,
)
from harvest.merge.filter import merge_boxes
from harvest.onboard.detect import Detector, RawDetections
from harvest.onboard.notes import note_model, note_run, open_or_create  # re-exported: the notebook's API
from harvest.onboard.options import RecordOptions, RecordSummary
from harvest.onboard.sources import RecordError, SourceItem, SourceProblem, describe_source, iter_source
from harvest.onboard.tiles import TiledDetector, tile_of, tiled_mask
from harvest.store import MissionStore, StoreError
from harvest.store.intents import note_writes, remove_unfinished
from harvest.store.mission import utc_now
from harvest.types import Detection, Frame, Kind

__all__ = ["RecordError", "RecordOptions", "RecordSummary", "Recorder", "SourceItem", "SourceProblem",
           "describe_source", "iter_source", "note_model", "note_run", "open_or_create"]

MIN_COMMIT_FRAMES = 64
MIN_COMMIT_SECONDS = 5.0
DECODE_WORKERS = min(2, os.cpu_count() or 1)
"""Frames hashed and decoded at once, ahead of the model (harvest.background.prefetch)."""


@dataclass
class _Pending:
    frames: list[Frame] = field(default_factory=list)
    detections: list[Detection] = field(default_factory=list)
    source_names: list[tuple[str, str]] = field(default_factory=list)  # (frame_id, name) of known frames
    problems: list[SourceProblem] = field(default_factory=list)
    recorded_sources: list[str] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.frames or self.source_names or self.problems)


def _in_frame(raw: RawDetections, decoded: DecodedImage) -> RawDetections:
    """The detector's boxes in the frame's pixels: a reduced decode's scaled up (harvest.media)."""
    return replace(raw, boxes=decoded.to_frame(raw.boxes)) if decoded.reduced else raw


class Recorder:
    """Records frames into one mission; see the module docstring for the guarantees."""

    def __init__(
        self,
        store: MissionStore,
        detector: Detector,
        taxonomy: Taxonomy,
        options: RecordOptions = RecordOptions(),
        class_map: dict[str, str] | None = None,
        on_problem: Callable[[SourceProblem], None] | None = None,
        track=None,
        offset: float = 0.0,
    ):
        self.store = store
        self.detector = detector
        self.taxonomy = taxonomy
        self.options = options
        self.on_problem = on_problem or (lambda p: None)
        mapping = taxonomy.map_names(detector.names, class_map)
        self._class_of_model = [mapping[name] for name in detector.names]
        self._protected = taxonomy.protected_ids
        self._names = taxonomy.names
        self.track = track  # a harvest.telemetry.Track: frames get the position at their time
        self.offset = offset
        self._joined_once = False
        self._groups = GroupTracker()  # near-identical consecutive frames share a group (the review order's)
        # a detector that tiles wants every pixel, whatever the options say (a library caller's own)
        self._decode_at_least = None if isinstance(detector, TiledDetector) else options.decode_at_least

    def run(self, items: Iterator[SourceItem | SourceProblem], progress=None,
            stop_source: Callable[[], None] | None = None) -> RecordSummary:
        """Record the items. ``stop_source``: tells a live source to stop waiting for its next frame
        when the run is interrupted (harvest.onboard.live.LiveSource.stop)."""
        summary = RecordSummary(merge_box=self.options.box_rule)
        started = time.perf_counter()
        lock = self.store.writer_lock()
        try:
            lock.acquire()
        except Timeout:
            raise RecordError(
                f"{self.store.root}: another `harvest record` or `harvest ingest` is writing this mission"
            ) from None
        try:
            summary.orphans_removed = remove_unfinished(self.store)
            self._run(items, summary, progress, stop_source)
            remove_unfinished(self.store)  # a noted file no committed record names (a frame another process took)
        except KeyboardInterrupt:  # Ctrl-C, or SIGTERM turned into one: what was taken is committed
            summary.interrupted = True  # (the notes stay: the next run checks them, whatever landed)
        except WriteError as exc:  # a full disk (an SD card on board): stop, keep every commit made
            with suppress(OSError, StoreError):
                remove_unfinished(self.store)  # the files no commit names: room for the next run
            raise RecordError(f"recording stopped: {exc}. The frames committed before it are kept; "
                              f"{exc.advice()}: it goes on where it stopped") from exc
        finally:
            lock.release()
            summary.seconds = time.perf_counter() - started
        return summary

    def _run(self, items, summary: RecordSummary, progress, stop_source=None) -> None:
        start_view = self.store.view()
        rows = start_view.digest_rows()  # the blocks' digests: a start costs little at 100,000 frames
        # A frame is known once the model has run on it. Frames that came in as labelled ground
        # truth (ingest) have no predictions yet: recording them adds the model's boxes as pending
        # predictions beside the labels, which stay the truth.
        known = {r["frame_id"] for r in rows if r.get("predicted", True)}
        self._ground_truth = {r["frame_id"] for r in rows if not r.get("predicted", True)}
        known_at_start = frozenset(known)
        known_sources: set[str] = set()  # names met in this run
        pending = _Pending()
        batch: list[tuple[SourceItem, DecodedImage]] = []
        last_commit = time.perf_counter()
        commit_cost = 0.0
        self._writer = BackgroundWriter()

        def commit_job(batch: _Pending) -> None:
            nonlocal commit_cost
            t0 = time.perf_counter()
            self._commit(batch)
            commit_cost = time.perf_counter() - t0

        def commit() -> None:
            """Hand the batch to the writer thread: it commits after the files the batch names."""
            nonlocal pending, last_commit
            self._writer.call(partial(commit_job, pending))
            last_commit = time.perf_counter()
            summary.commits += 1
            pending = _Pending()

        def due() -> bool:
            if not pending:
                return False
            if len(pending.frames) >= MIN_COMMIT_FRAMES:
                return True
            return time.perf_counter() - last_commit >= max(MIN_COMMIT_SECONDS, 20 * commit_cost)

        def prepare(item):
            """Hash and decode ahead of the model, in the prefetch thread."""
            if isinstance(item, SourceProblem):
                return item, None, None
            decoded = item.image
            sha = decoded.sha256 if decoded is not None else sha256_bytes(item.data)
            if decoded is None and sha not in known_at_start:
                try:
                    decoded = decode_image(item.data, item.name, sha, at_least=self._decode_at_least)
                except MediaError as exc:
                    return item, sha, SourceProblem(item.name, str(exc).removeprefix(f"{item.name}: "))
            return item, sha, decoded

        try:
            for item, sha, decoded in prefetch(items, prepare, depth=2 * self.options.batch, workers=DECODE_WORKERS,
                                                  stop_items=stop_source):
                if progress is not None:
                    progress.update(1)
                if isinstance(item, SourceProblem):
                    self._problem(item, pending, summary)
                    continue
                if sha in known:
                    summary.already += 1
                    if item.name not in known_sources:  # the same bytes under another name: note the name
                        known_sources.add(item.name)
                        had = start_view.frame(sha) if sha in known_at_start else None  # reads its block
                        if had is None or item.name not in had.source_names:
                            pending.source_names.append((sha, item.name))
                    continue
                if isinstance(decoded, SourceProblem):
                    self._problem(decoded, pending, summary)
                    continue
                known.add(sha)
                known_sources.add(item.name)
                batch.append((item, decoded))
                if len(batch) >= self.options.batch:
                    self._process(batch, pending, summary)
                    batch = []
                if due():
                    commit()
            if batch:
                self._process(batch, pending, summary)
        finally:
            try:
                if pending:  # also on Ctrl-C / SIGTERM: keep what was done
                    commit()
            finally:
                self._writer.close()

    def _problem(self, problem: SourceProblem, pending: _Pending, summary: RecordSummary) -> None:
        summary.skipped.append(problem)
        pending.problems.append(problem)
        self.on_problem(problem)
        if self.options.strict:
            raise RecordError(f"{problem.name}: {problem.reason} (--strict)")

    def _process(self, batch, pending: _Pending, summary: RecordSummary) -> None:
        """Detect a batch of frames, merge all of them in one call (a group per frame), keep records."""
        t0 = time.perf_counter()
        results = self.detector.predict([d.rgb for _, d in batch])
        summary.model_seconds += time.perf_counter() - t0
        raws = [self._mapped(_in_frame(raw, d)) for raw, (_, d) in zip(results, batch, strict=True)]
        sizes = [len(r[0]) for r in raws]
        offsets = np.r_[0, np.cumsum(sizes)]
        boxes = np.concatenate([r[0].boxes for r in raws]) if raws else np.zeros((0, 4))
        scores = np.concatenate([r[0].scores for r in raws]) if raws else np.zeros(0)
        classes = np.concatenate([np.asarray(r[1], dtype=np.int64) for r in raws]) if raws else np.zeros(0, int)
        tiled = np.concatenate([tiled_mask(r[0]) for r in raws]) if raws else np.zeros(0, bool)
        m = merge_boxes(
            boxes, scores, classes, groups=np.repeat(np.arange(len(batch)), sizes),
            threshold=self.options.merge_threshold, metric=self.options.metric, protected=self._protected,
            box=self.options.box_rule, tiled=tiled,
        )
        rows_of = np.split(np.arange(len(m)), np.searchsorted(m.groups, np.arange(1, len(batch))))
        members, class_scores, flagged = m.members, m.class_scores, m.flagged
        now = utc_now()
        positions = self._positions(batch)
        on_board = self.options.crops == "onboard"
        for k, ((item, decoded), (raw, class_ids)) in enumerate(zip(batch, raws, strict=True)):
            frame = self._frame(item, decoded, now, positions[k])
            raw_ids = [str(uuid.uuid4()) for _ in range(len(raw))]
            dets = [
                Detection(
                    det_id=raw_ids[i], frame_id=frame.frame_id, box=tuple(raw.boxes[i].tolist()),
                    class_id=class_ids[i], class_name=self._names[class_ids[i]], score=float(raw.scores[i]),
                    kind=Kind.RAW, tile=tile_of(raw, i),
                )
                for i in range(len(raw))
            ]
            merged_ids = [str(uuid.uuid4()) for _ in rows_of[k]]
            files = [frame.original, *(f"crops/{d}.jpg" for d in merged_ids if on_board)]
            self._writer.call(partial(note_writes, self.store.root, frame.frame_id, files))  # before the files
            self._writer.write(self.store.root / frame.original, decoded.data)
            for det_id, row in zip(merged_ids, rows_of[k].tolist(), strict=True):
                crop = f"crops/{det_id}.jpg" if on_board else None  # else cut on the ground (harvest.review.crops)
                box = m.boxes[row].copy()
                if on_board:
                    self._writer.write(self.store.root / crop, partial(crop_jpeg, decoded.rgb, box))
                dets.append(Detection(
                    det_id=det_id, frame_id=frame.frame_id, box=tuple(box.tolist()),
                    class_id=int(m.class_ids[row]), class_name=self._names[int(m.class_ids[row])],
                    score=float(m.scores[row]), kind=Kind.MERGED,
                    members=tuple(raw_ids[i - offsets[k]] for i in members[row].tolist()),
                    class_scores={self._names[c]: s for c, s in class_scores[row].items()},
                    flagged=bool(flagged[row]), crop=crop,
                ))
            pending.frames.append(frame)
            pending.detections.extend(dets)
            pending.recorded_sources.append(item.name)
            summary.frames += 1
            summary.placed += frame.position is not None
            summary.ground_truth += frame.frame_id in self._ground_truth
            summary.raw += len(raw)
            summary.merged += len(rows_of[k])

    def _mapped(self, raw: RawDetections) -> tuple[RawDetections, list[int]]:
        """The raw boxes with taxonomy class ids; classes the class map sends to '-' are dropped."""
        mapped = [self._class_of_model[c] for c in raw.class_ids.tolist()]
        keep = [k for k, c in enumerate(mapped) if c is not None]
        if len(keep) < len(mapped):
            raw = raw.select(keep)
        return raw, [mapped[k] for k in keep]

    def _positions(self, batch) -> list[dict | None]:
        """Telemetry positions of a batch's frames; the first batch must overlap the log at all."""
        if self.track is None:  # without a log, a frame's own EXIF GPS is its position
            return [decoded.gps for _, decoded in batch]
        from harvest.telemetry import TelemetryError, join_positions, parse_time

        if getattr(self.track, "clock", "utc") == "video":  # a DJI .SRT: frames timed by their place in its video
            times = [item.video_s for item, _ in batch]
        else:
            times = []
            for item, decoded in batch:
                when = item.taken_at or decoded.taken_at
                times.append(parse_time(when) if when else item.file_time)
        if hasattr(self.track, "positions_at"):  # a live link: it grows, and silence is no error
            return self.track.positions_at([None if t is None else t + self.offset for t in times])
        try:
            positions = join_positions(self.track, times, self.offset)
        except TelemetryError as exc:
            if not self._joined_once:
                raise RecordError(str(exc)) from None
            positions = [None] * len(batch)
        self._joined_once = True
        return positions

    def _frame(self, item: SourceItem, decoded: DecodedImage, now: str, position: dict | None = None) -> Frame:
        """The frame record; its original goes under its sha256 (a frame seen before never gets
        here, and rewriting identical bytes atomically would be harmless anyway)."""
        original = f"originals/{decoded.sha256}{decoded.ext}"
        return Frame(
            frame_id=decoded.sha256, original=original, source_names=(item.name,), width=decoded.width,
            height=decoded.height, taken_at=item.taken_at or decoded.taken_at, recorded_at=now, position=position,
            group=self._groups.group_of(decoded.sha256, item.name, decoded.rgb), video_s=item.video_s,
        )

    def _commit(self, pending: _Pending) -> None:
        sync_all(self.store.root)  # the images a batch names reach the disk before the log that names them
        by_frame: dict[str, list[Detection]] = {}
        for det in pending.detections:
            by_frame.setdefault(det.frame_id, []).append(det)
        with self.store.transaction() as tx:
            for frame in pending.frames:
                if tx.has_frame(frame.frame_id):
                    if tx.frame(frame.frame_id).predicted:
                        continue  # another process recorded it meanwhile
                    grouped = {} if tx.frame(frame.frame_id).group else {"group": frame.group}
                    tx.set_frame_fields(frame.frame_id, predicted=True, **grouped)  # ingested labels get predictions
                    for name in frame.source_names:
                        tx.add_source_name(frame.frame_id, name)
                else:
                    tx.add_frame(frame)
                tx.add_detections(by_frame.get(frame.frame_id, []))
            for frame_id, name in pending.source_names:
                if tx.has_frame(frame_id):
                    tx.add_source_name(frame_id, name)
            for problem in pending.problems:
                tx.record_skip(problem.name, problem.reason)
            tx.clear_skips(pending.recorded_sources)
