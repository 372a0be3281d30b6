"""The tracker: Ultralytics' own (``ultralytics.trackers``: ByteTrack, BoT-SORT, OC-SORT) over a
sequence's boxes, with the camera's motion for BoT-SORT, and the settings it runs with.

Why a module of its own: harvest.review.tracks decides what a track is for review (sequences, pinned
boxes, ids that survive a recompute); this is only how boxes are linked, behind :func:`link`, the one
place Ultralytics' trackers are imported (after ``configure_offline``: never a download).

A drone's camera pans: on ten consecutive North Sea frames a swimmer's box lands a median 23-171 px
from the nearest box of the next frame, more than its size, so a box-only tracker breaks it
(ByteTrack: 11.7 tracks per true object on make bench-tracks' test half). BoT-SORT compensates the
camera's motion between frames (its GMC hook), here estimated from the frames themselves by OpenCV's
phase correlation (``cv2.phaseCorrelate``: shifted by it, the boxes land 5-10 px from the next
frame's, tests/test_tracks.py; 1.3 tracks per true object on that test half); Ultralytics' own GMC
methods stay a setting. The originals are decoded reduced for it (libjpeg's DCT scaling, grey) and the shift
scaled back to the frame's pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import cv2
import numpy as np

from harvest.media import MediaError, inside, open_upright
from harvest.store import MissionStore
from harvest.types import Detection, Frame

TRACKERS = ("bytetrack", "botsort", "ocsort")
GMC_METHODS = ("phase", "sparseOptFlow", "orb", "ecc", "none")
MIN_PHASE_RESPONSE = 0.03
"""A phase correlation peak below this is no shift found (a frame of open water): no compensation."""
GMC_SIDE = 960
"""The longest side a frame is decoded at for the camera's motion (a 4K frame by 4, full HD by 2)."""


@dataclass(frozen=True)
class TrackerSettings:
    """Which of Ultralytics' trackers links the boxes, and its thresholds (its yaml's names in brackets).
    ``high`` (track_high_thresh): boxes matched first; ``low`` (track_low_thresh): the second, low-score
    match; ``new`` (new_track_thresh): a box that starts a track; ``match`` (match_thresh): the largest
    association cost (1 - IoU, fused with the score) a match may have; ``buffer`` (track_buffer): frames
    a lost track waits to be found again; ``fuse_score``: the similarity is IoU times the score (the
    trackers' default): the cost is then 1 - IoU x score, which for a box under 0.2 never gets under the
    default match threshold 0.8, so off;
    ``gmc``: BoT-SORT's camera-motion method (``none``: boxes only, no original read).

    The defaults, BoT-SORT with the camera's motion, high 0.1, new 0.1, match 0.8, buffer 30: on the
    held-out part's val half (``make bench-tracks``) every BoT-SORT setting made the same corrections
    as the best ByteTrack / OC-SORT one; their 327 s of operator time against 312 s are five more
    track strips looked at (3 s each), because its tracks are whole (3.4 and 2.3 tracks per true object
    on val, against 6.9 and 3.5): one object, one strip, which is what a person reviews. new 0.1 and
    0.25 tie there; the fewest changes keep 0.1. README "Review by track, measured"."""

    kind: str = "botsort"
    high: float = 0.1
    low: float = 0.05
    new: float = 0.1
    match: float = 0.8
    buffer: int = 30
    fuse_score: bool = False
    gmc: str = "phase"

    def __post_init__(self):
        if self.kind not in TRACKERS:
            raise ValueError(f"tracker {self.kind!r} is none of {', '.join(TRACKERS)}")
        if self.gmc not in GMC_METHODS:
            raise ValueError(f"motion compensation {self.gmc!r} is none of {', '.join(GMC_METHODS)}")

    @property
    def reads_frames(self) -> bool:
        """Whether linking needs the frames' pixels (BoT-SORT's camera motion)."""
        return self.kind == "botsort" and self.gmc != "none"

    def args(self) -> SimpleNamespace:
        """The namespace Ultralytics' trackers read (their yaml's keys)."""
        return SimpleNamespace(
            tracker_type=self.kind, track_high_thresh=self.high, track_low_thresh=self.low,
            new_track_thresh=self.new, track_buffer=self.buffer, match_thresh=self.match, fuse_score=self.fuse_score,
            gmc_method="none", proximity_thresh=0.5, appearance_thresh=0.8, with_reid=False, model="auto",
            delta_t=3, inertia=0.2, use_byte=False)


DEFAULT_TRACKER = TrackerSettings()
_NO_PIXELS = np.zeros((1, 1, 3), np.uint8)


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


class CameraMotion:
    """The camera's motion as BoT-SORT's GMC hook asks for it (a 2x3 warp from the last frame), found on
    a reduced frame and its translation scaled back to the frame's pixels (``factor``: how much the
    frame was reduced): OpenCV's phase correlation (``phase``), or Ultralytics' own GMC methods."""

    def __init__(self, method: str):
        self.method = method
        self.factor = 1.0
        self._prev: np.ndarray | None = None
        self._window: np.ndarray | None = None
        if method != "phase":
            from ultralytics.trackers.utils.gmc import GMC

            self._gmc = GMC(method=method, downscale=1)

    def apply(self, raw_frame: np.ndarray, detections=None) -> np.ndarray:
        if self.method != "phase":
            warp = np.array(self._gmc.apply(raw_frame, detections), dtype=np.float64)
        else:
            warp = np.eye(2, 3)
            grey = (raw_frame.mean(axis=2) if raw_frame.ndim == 3 else raw_frame).astype(np.float32)
            if self._prev is not None and self._prev.shape == grey.shape:
                if self._window is None or self._window.shape != grey.shape:
                    self._window = cv2.createHanningWindow(grey.shape[::-1], cv2.CV_32F)
                (dx, dy), response = cv2.phaseCorrelate(self._prev, grey, self._window)
                if response >= MIN_PHASE_RESPONSE:
                    warp[:, 2] = (dx, dy)
            self._prev = grey
        warp[:2, 2] *= self.factor
        return warp


def _tracker(settings: TrackerSettings):
    from harvest.onboard.detect import configure_offline

    configure_offline()  # Ultralytics reads its settings at import: never a download
    if settings.kind == "botsort":
        from ultralytics.trackers.bot_sort import BOTSORT

        tracker = BOTSORT(settings.args())
        if settings.reads_frames:
            tracker.gmc = CameraMotion(settings.gmc)
        return tracker
    if settings.kind == "ocsort":
        from ultralytics.trackers.oc_sort import OCSORT

        return OCSORT(settings.args())
    from ultralytics.trackers.byte_tracker import BYTETracker

    return BYTETracker(settings.args())


def link(frames: Sequence[Sequence[Detection]], settings: TrackerSettings = DEFAULT_TRACKER,
         pixels: Sequence[Callable[[], tuple[np.ndarray, int] | None]] | None = None, *,
         motion=None) -> list[list[int | None]]:
    """The tracker's id of each box of each frame of one sequence, in order (None: no track took it).
    ``pixels``: per frame, a call that gives its picture reduced and the factor it was reduced by
    (BoT-SORT's camera motion; None, or a call that gives None: boxes alone).

    A track begun after the first frame is unconfirmed until its second box: the trackers leave it out
    of that frame's output, so the box that began it is given its track once the track is confirmed.
    ``motion``: another camera-motion estimate for BoT-SORT's GMC hook (``apply(img, boxes)``, given
    no pixels: an experiment's, such as make bench-tracks' motion from the boxes)."""
    tracker = _tracker(settings)
    if motion is not None:
        tracker.gmc = motion
    out: list[list[int | None]] = []
    begun: dict[int, tuple[int, int]] = {}  # an unconfirmed track's id -> (frame, box) that began it
    for pos, dets in enumerate(frames):
        ids: list[int | None] = [None] * len(dets)
        image = _NO_PIXELS if motion is not None else None  # the hook runs only given an image
        if motion is None and pixels is not None and settings.reads_frames and (got := pixels[pos]()) is not None:
            image, tracker.gmc.factor = got
        rows = tracker.update(_Boxes.of(dets), image)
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


def reduced_frame(store: MissionStore, frame: Frame) -> Callable[[], tuple[np.ndarray, int] | None]:
    """A call that decodes the frame's original reduced to about GMC_SIDE (None: it cannot be read)."""
    def load():
        factor = 1
        while factor < 8 and max(frame.width, frame.height) / (factor * 2) >= GMC_SIDE:
            factor *= 2
        try:
            im = open_upright(inside(store.root, frame.original), reduced_by=factor)
        except (OSError, MediaError, ValueError):
            return None
        grey = np.asarray(im.convert("L"))
        return grey, max(frame.width, frame.height) / max(grey.shape)
    return load
