"""Tracks: a mission's boxes linked across the frames of one video, so a person reviews an object once.

A mission is video: the same boat stays in view for dozens of frames, and where the model is weak it
makes the same mistake on it frame after frame. Linking the merged boxes into tracks lets one action
confirm, relabel or reject an object across all its frames (harvest.review.track_actions).

* **Sequences.** Frames are linked only within one sequence: the near-identical group harvest.likeness
  gave each frame when it was recorded or ingested (a video, numbered stills, frames that look alike),
  in the order they were stored (a video's frames, a folder's files sorted by name, as the recorder
  reads them). Frames of different sequences are never linked; a frame with no group is no sequence
  (each of its boxes is a track of one frame).
* **The tracker** is a maintained one, Ultralytics' own, run on the boxes the log holds (no model
  runs), with the camera's motion from the frames for BoT-SORT (harvest.review.tracker). The
  recorder's boxes score from 0.1 (conf 0.1), so the thresholds are lowered (harvest.review.tracker:
  with the trackers' own 0.25 and their fusing of IoU with the score, a low box is never matched).
* **Reviews are never undone.** A box a person acted on (confirmed, relabelled, drawn) or whose track a
  person set (a split) keeps its track; the tracker places only the boxes nobody touched, and a
  track keeps its id when it is recomputed. Track ids are written to the log (``Detection.track_id``)
  outside the review lock: computed from a view, written only to boxes that are still as read.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections import Counter
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from harvest.review.actions import EDITABLE
from harvest.review.tracker import DEFAULT_TRACKER, TrackerSettings, link, reduced_frame
from harvest.store import MissionStore, MissionView
from harvest.store.mission import utc_now
from harvest.store.retry import retried
from harvest.types import Detection, Frame, Kind, Status

log = logging.getLogger(__name__)


# --- sequences ------------------------------------------------------------------------------------


def _groups(digest) -> dict[str, list[str]]:
    """One block's group -> its frame ids, memoised in the digest (which never changes)."""
    memo = digest.memos.get("groups")
    if memo is None:
        memo = digest.memos["groups"] = {}
        for row in digest.rows:
            if row.get("group"):
                memo.setdefault(row["group"], []).append(row["frame_id"])
    return memo


def group_frame_ids(view: MissionView, group: str) -> list[str]:
    """One sequence's frame ids in the order they were stored (a video's frames and a sorted folder's
    files as they came), from a memo per block digest: the review page asks at every run."""
    return [fid for digest in view.digests() for fid in _groups(digest).get(group, ())]


def sequences(view: MissionView) -> dict[str, list[Frame]]:
    """group -> its frames in the order they were stored; frames with no group left out. One pass over
    the blocks, whatever the number of groups (a mission of stills has one a frame)."""
    ids: dict[str, list[str]] = {}
    for digest in view.digests():
        for group, fids in _groups(digest).items():
            ids.setdefault(group, []).extend(fids)
    return {g: [f for fid in fids if (f := view.frame(fid)) is not None] for g, fids in ids.items()}


def frames_of_group(view: MissionView, group: str) -> list[Frame]:
    """One sequence's frames in order."""
    return [f for fid in group_frame_ids(view, group) if (f := view.frame(fid)) is not None]


# --- assigning ------------------------------------------------------------------------------------


def tracked_boxes(view: MissionView, frame_id: str) -> list[Detection]:
    """The boxes a track holds: merged and human, not rejected (raw boxes are never reviewed)."""
    return [d for d in view.detections(frame_id) if d.kind in EDITABLE and d.status != Status.REJECTED]


def pinned(det: Detection) -> bool:
    """A box whose track the tracker never moves: a person acted on it, or set its track."""
    return det.track_fixed or det.kind == Kind.HUMAN or det.status != Status.PENDING


def track_ids(group: str, boxes: list[list[Detection]], linked: list[list[int | None]]) -> dict[str, str]:
    """det_id -> its track id for one sequence. Pinned boxes keep theirs; a box the tracker linked
    takes its tracker track's nearest pinned box's id (by frame), else the id most of the track's boxes
    had (a recomputed track keeps its id), else a new one; a box no track took is a track of its own."""
    used = {d.track_id for frame in boxes for d in frame if d.track_id}
    counter = itertools.count(1 + last_number(group, used))
    out: dict[str, str] = {}
    by_tracker: dict[int, list[tuple[int, Detection]]] = {}
    for pos, (frame, ids) in enumerate(zip(boxes, linked, strict=True)):
        for det, tid in zip(frame, ids, strict=True):
            if pinned(det) and det.track_id:
                out[det.det_id] = det.track_id
            elif tid is not None:
                by_tracker.setdefault(tid, []).append((pos, det))
    taken: set[str] = set(out.values())
    for tid in sorted(by_tracker, key=lambda t: -len(by_tracker[t])):  # the longest keeps its old id first
        members = by_tracker[tid]
        anchors = [(pos, out[d.det_id]) for pos, d in members if d.det_id in out]
        old = Counter(d.track_id for _, d in members if d.track_id and d.det_id not in out)
        inherited = next((t for t, _ in old.most_common() if t not in taken), None)
        fresh = inherited or f"{group}-{next(counter)}"
        taken.add(fresh)
        for pos, det in members:
            if det.det_id in out:
                continue
            out[det.det_id] = min(anchors, key=lambda a: abs(a[0] - pos))[1] if anchors else fresh
    for frame in boxes:
        for det in frame:
            if det.det_id not in out:
                keep = det.track_id if det.track_id and det.track_id not in taken else None
                out[det.det_id] = keep or f"{group}-{next(counter)}"
                taken.add(out[det.det_id])
    return out


@dataclass(frozen=True)
class TrackRun:
    """What one (re)computation did: sequences linked, tracks they hold, boxes whose track changed,
    boxes left as they were because someone changed them while the tracker ran."""

    sequences: int
    tracks: int
    changed: int
    skipped: int
    settings: dict = field(default_factory=dict)


def assign_tracks(store: MissionStore, settings: TrackerSettings = DEFAULT_TRACKER, *,
                  only_missing: bool = False) -> TrackRun:
    """Link every sequence's boxes and write each box's track id. ``only_missing``: only sequences
    with a box that has none yet (a mission recorded before tracks, frames recorded since): what the
    review page and ``harvest tracks`` call, so a mission opened again costs no tracker run."""
    view = store.view()
    n_frames = view.counts()["frames"]
    wanted: dict[str, Detection] = {}
    n_seq = n_tracks = 0
    for group, frames in sequences(view).items():
        boxes = [tracked_boxes(view, f.frame_id) for f in frames]
        if only_missing and all(d.track_id for frame in boxes for d in frame):
            continue
        linked = (link(boxes, settings, [reduced_frame(store, f) for f in frames]) if len(frames) > 1
                  else [[None] * len(boxes[0])])  # one frame: each box a track of its own, no tracker run
        ids = track_ids(group, boxes, linked)
        n_seq += 1
        n_tracks += len(set(ids.values()))
        for frame in boxes:
            for det in frame:
                if det.track_id != ids[det.det_id]:
                    wanted[det.det_id] = replace(det, track_id=ids[det.det_id])
    skipped = 0
    if wanted or not only_missing:
        def write(tx) -> int:  # run again, reading the boxes anew, when it lost a deadlock (harvest.store.retry)
            tx.hold(lambda _: {d.frame_id for d in wanted.values()})  # all at once, in the catalogue's order
            put = [new for det_id, new in wanted.items()
                   if (now := tx.detection(det_id)) is not None and replace(now, track_id=new.track_id) == new]
            tx.add_detections(put)  # the others changed while the tracker ran: skipped
            tx.update_mission(tracks={"tracker": asdict(settings), "at": utc_now(), "frames": n_frames})
            return len(wanted) - len(put)

        skipped = retried(store, write)
    return TrackRun(n_seq, n_tracks, len(wanted) - skipped, skipped, asdict(settings))


def needs_tracks(view: MissionView) -> bool:
    """Whether frames came in since tracks were last linked (or never were): from the mission record."""
    done = view.mission.get("tracks") or {}
    return done.get("frames") != view.counts()["frames"]


_LINKING: set[str] = set()
_LINKING_LOCK = threading.Lock()


def link_in_background(store: MissionStore) -> bool:
    """Link the sequences that lack tracks on a thread of its own (the review page never waits for a
    tracker); True while it runs. A failure is logged and tried again at the next call."""
    view = store.view()
    if not needs_tracks(view):
        return False
    key = view.state[0]  # the mission: a folder's root; a catalogue's missions share one root, not this
    with _LINKING_LOCK:
        if key in _LINKING:
            return True
        _LINKING.add(key)

    def run():
        try:
            assign_tracks(store, only_missing=True)
        except Exception:  # noqa: BLE001 - a page's helper thread: said, and tried again next time
            log.exception("%s: linking tracks failed", store.root)
        finally:
            with _LINKING_LOCK:
                _LINKING.discard(key)

    threading.Thread(target=run, daemon=True, name="harvest-tracks").start()
    return True


# --- reading --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrackBox:
    """One box of a track, where the strip shows it: its frame, its place in the sequence, its score."""

    frame_id: str
    det_id: str
    position: int  # the frame's place in its sequence
    score: float
    class_name: str
    status: str
    kind: str


@dataclass(frozen=True)
class Track:
    """An object across the frames of one sequence: its boxes in frame order and what they say."""

    track_id: str
    group: str
    boxes: tuple[TrackBox, ...]
    records: tuple[Detection, ...] = field(default=(), compare=False, repr=False)  # as read, when kept

    @property
    def frames(self) -> int:
        return len({b.frame_id for b in self.boxes})

    @property
    def class_name(self) -> str:
        """The class its boxes say, weighed by their scores (a person's box weighs 1)."""
        votes: Counter = Counter()
        for b in self.boxes:
            votes[b.class_name] += b.score
        return votes.most_common(1)[0][0] if votes else ""

    @property
    def pending(self) -> int:
        return sum(1 for b in self.boxes if b.status == Status.PENDING and b.kind == Kind.MERGED)

    @property
    def mean_score(self) -> float:
        return float(np.mean([b.score for b in self.boxes])) if self.boxes else 0.0

    def as_json(self) -> dict:
        return {"track_id": self.track_id, "class_name": self.class_name, "frames": self.frames,
                "pending": self.pending, "mean_score": round(self.mean_score, 3),
                "boxes": [{"frame_id": b.frame_id, "det_id": b.det_id} for b in self.boxes]}


def last_number(group: str, track_ids) -> int:
    """The highest number among a sequence's track ids (``<group>-<n>``); 0 when there is none."""
    tails = (t[len(group) + 1:] for t in track_ids if t and t.startswith(f"{group}-"))
    return max((int(n) for n in tails if n.isdigit()), default=0)


def group_of_track(track_id: str) -> str:
    return track_id.rsplit("-", 1)[0]


def _tracks_in(view: MissionView, group: str, frames: list[Frame],
               records: dict[str, list[Detection]] | None = None) -> dict[str, list[TrackBox]]:
    """track id -> its boxes in these frames (and, given ``records``, their records by track id)."""
    found: dict[str, list[TrackBox]] = {}
    for pos, frame in enumerate(frames):
        for d in tracked_boxes(view, frame.frame_id):
            if d.track_id:
                found.setdefault(d.track_id, []).append(
                    TrackBox(d.frame_id, d.det_id, pos, float(d.score), d.class_name, str(d.status), str(d.kind)))
                if records is not None:
                    records.setdefault(d.track_id, []).append(d)
    return found


def mission_tracks(view: MissionView) -> list[Track]:
    """Every track of the mission, longest and least certain first (where one action saves most)."""
    out = []
    for group, frames in sequences(view).items():
        out.extend(Track(tid, group, tuple(boxes)) for tid, boxes in _tracks_in(view, group, frames).items())
    out.sort(key=lambda t: (-t.frames, t.mean_score, t.track_id))
    return out


def track_of(view: MissionView, track_id: str) -> Track | None:
    """One track, read from its own sequence only (the review page asks for the shown boxes' tracks)."""
    group = group_of_track(track_id)
    boxes = _tracks_in(view, group, frames_of_group(view, group)).get(track_id)
    return Track(track_id, group, tuple(boxes)) if boxes else None


STRIP_WINDOW = 400
"""Frames either side of the shown one that the review page reads for its strips: a track is where its
boxes are (a tracker loses a track after ``buffer`` frames), and a 100,000-frame video is no page's
read. A track longer than the window shows only its part; an action on it is then refused as stale
(it would touch boxes the strip did not show), and ``harvest tracks`` lists it whole."""


def tracks_near(view: MissionView, frame_id: str, window: int = STRIP_WINDOW) -> dict[str, Track]:
    """The tracks of the frames around ``frame_id`` in its sequence (one pass for all of them)."""
    frame = view.frame(frame_id)
    if frame is None or not frame.group:
        return {}
    ids = group_frame_ids(view, frame.group)
    at = ids.index(frame_id)
    lo = max(0, at - window)
    frames = [f for fid in ids[lo: at + window + 1] if (f := view.frame(fid)) is not None]
    records: dict[str, list[Detection]] = {}
    found = _tracks_in(view, frame.group, frames, records)
    return {tid: Track(tid, frame.group, tuple(replace(b, position=b.position + lo) for b in boxes),
                       tuple(records[tid])) for tid, boxes in found.items()}


def track_detections(view: MissionView, track: Track) -> list[Detection]:
    """The records of a track's boxes, in frame order (those read with it, when it kept them)."""
    if track.records:
        return list(track.records)
    return [d for b in track.boxes if (d := view.detection(b.det_id)) is not None]
