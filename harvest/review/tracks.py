"""Tracks: a mission's boxes linked across the frames of one video, so a person reviews an object once.

A mission is video: the same boat stays in view for dozens of frames, and where the model is weak it
makes the same mistake on it frame after frame. Linking the merged boxes into tracks lets one action
confirm, relabel or reject an object across all its frames (harvest.review.track_actions).

* **Sequences.** Frames are linked only within one sequence: the near-identical group harvest.likeness
  gave each frame when it was recorded or ingested (a video, numbered stills, frames that look alike),
  ordered by their number in the sequence (a video's frame index, a numbered file), else their time,
  else as recorded. Frames of different sequences are never linked; a frame with no group is no
  sequence (each of its boxes is a track of one frame).
* **The tracker** is a maintained one, Ultralytics' own (``ultralytics.trackers``: ByteTrack, BoT-SORT
  without its image-based motion compensation, OC-SORT), run on the boxes the log holds: no image is
  read and no model runs. ``TrackerSettings`` are the thresholds; the defaults are the choice of
  ``make bench-tracks`` on the held-out part's val half. The recorder's boxes score from 0.1 (conf
  0.1), so the trackers' own activation threshold of 0.25 would leave most of them untracked.
* **Reviews are never undone.** A box a person acted on (confirmed, relabelled, drawn) or whose track a
  person set (a split) keeps its track; the tracker places only the boxes nobody touched, and a
  track keeps its id when it is recomputed. Track ids are written to the log (``Detection.track_id``)
  outside the review lock: computed from a view, written only to boxes that are still as read.
"""

from __future__ import annotations

import itertools
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from types import SimpleNamespace

import numpy as np

from harvest.likeness import sequence_position
from harvest.review.actions import EDITABLE
from harvest.store import MissionStore, MissionView
from harvest.store.mission import utc_now
from harvest.types import Detection, Frame, Kind, Status

TRACKERS = ("bytetrack", "botsort", "ocsort")


@dataclass(frozen=True)
class TrackerSettings:
    """Which of Ultralytics' trackers links the boxes, and its thresholds (its yaml's names in brackets).
    ``high`` (track_high_thresh): boxes matched first; ``low`` (track_low_thresh): the second, low-score
    match; ``new`` (new_track_thresh): a box that starts a track; ``match`` (match_thresh): the largest
    association cost (1 - IoU, fused with the score) a match may have; ``buffer`` (track_buffer): frames
    a lost track waits to be found again; ``fuse_score``: the similarity is IoU times the score (the
    trackers' default), which at scores of 0.1-0.3 leaves no match under any threshold, so off.

    The defaults are ``make bench-tracks``' choice on the held-out part's val half (by the simulated
    operator's seconds, ByteTrack / BoT-SORT / OC-SORT over high, new, match and buffer): ``new`` 0.25,
    so a box under 0.25 never starts a track (a strip nobody needs to look at), saved 3 s of 354 on
    val and 3 of 730 on the test half; match and buffer changed nothing there (the drone's sway moves
    the objects further than their size between frames, so most tracks break whatever the threshold:
    README "Review by track, measured")."""

    kind: str = "bytetrack"
    high: float = 0.1
    low: float = 0.05
    new: float = 0.25
    match: float = 0.8
    buffer: int = 30
    fuse_score: bool = False

    def __post_init__(self):
        if self.kind not in TRACKERS:
            raise ValueError(f"tracker {self.kind!r} is none of {', '.join(TRACKERS)}")

    def args(self) -> SimpleNamespace:
        """The namespace Ultralytics' trackers read (their yaml's keys)."""
        return SimpleNamespace(
            tracker_type=self.kind, track_high_thresh=self.high, track_low_thresh=self.low,
            new_track_thresh=self.new, track_buffer=self.buffer, match_thresh=self.match, fuse_score=self.fuse_score,
            gmc_method="none", proximity_thresh=0.5, appearance_thresh=0.8, with_reid=False, model="auto",
            delta_t=3, inertia=0.2, use_byte=False)


DEFAULT_TRACKER = TrackerSettings()


class _Boxes:
    """The results-like object Ultralytics' trackers take: ``conf``, ``cls``, centre ``xywh``, boolean
    indexing."""

    def __init__(self, xyxy: np.ndarray, conf: np.ndarray, cls: np.ndarray):
        self.xyxy, self.conf, self.cls = xyxy, conf, cls

    @classmethod
    def of(cls, dets: Sequence[Detection]) -> _Boxes:
        xyxy = np.asarray([d.box for d in dets], dtype=np.float32).reshape(-1, 4)
        return cls(xyxy, np.asarray([d.score for d in dets], dtype=np.float32),
                   np.asarray([d.class_id for d in dets], dtype=np.float32))

    @property
    def xywh(self) -> np.ndarray:
        wh = self.xyxy[:, 2:] - self.xyxy[:, :2]
        return np.concatenate([self.xyxy[:, :2] + wh / 2, wh], axis=1)

    def __len__(self) -> int:
        return len(self.conf)

    def __getitem__(self, keep) -> _Boxes:
        return _Boxes(self.xyxy[keep], self.conf[keep], self.cls[keep])


def _tracker(settings: TrackerSettings):
    from harvest.onboard.detect import configure_offline

    configure_offline()  # Ultralytics reads its settings at import: never a download
    if settings.kind == "botsort":
        from ultralytics.trackers.bot_sort import BOTSORT as Tracker
    elif settings.kind == "ocsort":
        from ultralytics.trackers.oc_sort import OCSORT as Tracker
    else:
        from ultralytics.trackers.byte_tracker import BYTETracker as Tracker
    return Tracker(settings.args())


def link(frames: Sequence[Sequence[Detection]], settings: TrackerSettings = DEFAULT_TRACKER) -> list[list[int | None]]:
    """The tracker's id of each box of each frame of one sequence, in order (None: no track took it).

    A track begun after the first frame is unconfirmed until its second box: the trackers leave it out
    of that frame's output, so the box that began it is given its track once the track is confirmed."""
    tracker = _tracker(settings)
    out: list[list[int | None]] = []
    begun: dict[int, tuple[int, int]] = {}  # an unconfirmed track's id -> (frame, box) that began it
    for pos, dets in enumerate(frames):
        ids: list[int | None] = [None] * len(dets)
        rows = tracker.update(_Boxes.of(dets), None)
        for row in rows if len(dets) else ():
            idx, tid = int(row[-1]), int(row[4])
            if 0 <= idx < len(dets) and ids[idx] is None:
                ids[idx] = tid
            first = begun.pop(tid, None)
            if first is not None and out[first[0]][first[1]] is None:
                out[first[0]][first[1]] = tid
        for track in tracker.tracked_stracks:
            if not track.is_activated and track.start_frame == tracker.frame_id and 0 <= track.idx < len(dets):
                begun[track.track_id] = (pos, int(track.idx))
        out.append(ids)
    return out


# --- sequences ------------------------------------------------------------------------------------


def sequences(view: MissionView) -> dict[str, list[Frame]]:
    """group -> its frames in sequence order (see the module's doc); frames with no group left out."""
    members: dict[str, list[str]] = {}
    for row in view.digest_rows():
        if row.get("group"):
            members.setdefault(row["group"], []).append(row["frame_id"])
    out = {}
    for group, ids in members.items():
        frames = [f for fid in ids if (f := view.frame(fid)) is not None]
        out[group] = _in_order(frames)
    return out


def _in_order(frames: list[Frame]) -> list[Frame]:
    numbers = [sequence_position(f.source_names[0]) if f.source_names else None for f in frames]
    if all(n is not None for n in numbers) and len({n[0] for n in numbers}) == 1:
        return [f for _, f in sorted(zip((n[1] for n in numbers), frames, strict=True), key=lambda p: p[0])]
    if all(f.taken_at for f in frames):
        return sorted(frames, key=lambda f: f.taken_at)
    return frames  # as recorded


def frames_of_group(view: MissionView, group: str) -> list[Frame]:
    """One sequence's frames in order (a track's strip reads only its own sequence)."""
    ids = [r["frame_id"] for r in view.digest_rows() if r.get("group") == group]
    return _in_order([f for fid in ids if (f := view.frame(fid)) is not None])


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
    counter = itertools.count(1 + max((int(t.rsplit("-", 1)[1]) for t in used
                                       if t.startswith(f"{group}-") and t.rsplit("-", 1)[1].isdigit()), default=0))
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
    wanted: dict[str, Detection] = {}
    n_seq = n_tracks = 0
    for group, frames in sequences(view).items():
        boxes = [tracked_boxes(view, f.frame_id) for f in frames]
        if only_missing and all(d.track_id for frame in boxes for d in frame):
            continue
        ids = track_ids(group, boxes, link(boxes, settings))
        n_seq += 1
        n_tracks += len(set(ids.values()))
        for frame in boxes:
            for det in frame:
                if det.track_id != ids[det.det_id]:
                    wanted[det.det_id] = replace(det, track_id=ids[det.det_id])
    skipped = 0
    if wanted or not only_missing:
        with store.transaction() as tx:
            put = []
            for det_id, new in wanted.items():
                now = tx.detection(det_id)
                if now is None or replace(now, track_id=new.track_id) != new:  # changed while we ran
                    skipped += 1
                    continue
                put.append(new)
            tx.add_detections(put)
            tx.update_mission(tracks={"tracker": asdict(settings), "at": utc_now()})
    return TrackRun(n_seq, n_tracks, len(wanted) - skipped, skipped, asdict(settings))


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


def group_of_track(track_id: str) -> str:
    return track_id.rsplit("-", 1)[0]


def _tracks_in(view: MissionView, group: str, frames: list[Frame]) -> dict[str, list[TrackBox]]:
    found: dict[str, list[TrackBox]] = {}
    for pos, frame in enumerate(frames):
        for d in tracked_boxes(view, frame.frame_id):
            if d.track_id:
                found.setdefault(d.track_id, []).append(
                    TrackBox(d.frame_id, d.det_id, pos, float(d.score), d.class_name, str(d.status), str(d.kind)))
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


def track_detections(view: MissionView, track: Track) -> list[Detection]:
    """The records of a track's boxes, in frame order."""
    return [d for b in track.boxes if (d := view.detection(b.det_id)) is not None]
