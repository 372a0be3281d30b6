"""A missed object drawn once: the box a person drew, carried to the neighbouring frames as proposals.

Where the model is weak it misses the same object frame after frame, and drawing it again in every
frame costs seconds each. When a person draws a box on frame t, :func:`carry` follows the object
forward and back through its sequence with OpenCV's normalised template matching
(``cv2.matchTemplate``, TM_CCOEFF_NORMED) in a window around where the camera's motion puts it
(the phase correlation harvest.review.tracker compensates the tracker with: a drone's camera moves
a swimmer's box up to 171 px between frames 0.5 s apart), until it leaves the frame or no place in the
window matches the drawn object at least ``MIN_MATCH``. Two boxes drawn on
one object at frames t1 and t2 are interpolated between them (:func:`between`), as CVAT's keyframes
are.

**A proposal is never a label.** Proposals live only in the page that shows them (a strip of them);
nothing is written until a person confirms them with :func:`confirm_proposals`, an action through
``harvest.review.apply`` whose ``seen`` must hold every proposal's frame: the confirmed boxes are then
drawn by a person (``Kind.HUMAN``), one track.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from harvest.classes import Taxonomy
from harvest.geometry import iou_matrix
from harvest.media import MediaError, inside, open_upright
from harvest.review.actions import Change, ReviewError, _changed, _class, _clip_box
from harvest.review.track_actions import next_track_id
from harvest.review.tracker import CameraMotion, reduced_frame
from harvest.review.tracks import frames_of_group, tracked_boxes
from harvest.store import MissionStore, MissionView
from harvest.types import Detection, Frame, Kind, Status

MIN_MATCH = 0.5
"""The lowest normalised correlation at which the object is still taken to be there. The template is
the object as last found (it turns and changes size as the drone flies). tests/test_tracks.py checks
that the proposals of a swimmer of the North Sea video overlap its true boxes (median IoU >= 0.5);
make bench-tracks counts how many a person keeps (118 of 457 on model A's recording)."""
MAX_FRAMES = 30
"""Frames carried each way at most (15 s of video at 2 frames a second)."""
FOUND_IOU = 0.5
"""A frame where one of the model's boxes covers the carried object this much holds it already: no
proposal there (the page shows that box), and the object is followed on from the model's box."""


@dataclass(frozen=True)
class Proposal:
    """The drawn object, proposed on another frame of its sequence."""

    frame_id: str
    box: tuple[float, float, float, float]
    match: float  # how well the place matches the drawn object (1: exactly; interpolated: 1)
    offset: int  # frames from the drawn one (negative: before it)


def _grey(store: MissionStore, frame: Frame, decoded: Callable[[Path], object]) -> np.ndarray | None:
    try:
        rgb = np.asarray(decoded(inside(store.root, frame.original)))
    except (OSError, MediaError, ValueError):
        return None
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb


def _shift(motion: Callable[[], tuple[np.ndarray, float] | None], camera: CameraMotion) -> tuple[float, float]:
    got = motion()
    if got is None:
        return 0.0, 0.0
    camera.factor = got[1]
    warp = camera.apply(got[0])
    return float(warp[0, 2]), float(warp[1, 2])


def _patch(grey: np.ndarray, box) -> np.ndarray:
    x1, y1, x2, y2 = (int(round(v)) for v in box)
    return grey[max(0, y1):max(y1 + 1, y2), max(0, x1):max(x1 + 1, x2)]


def _follow(grey: np.ndarray, template: np.ndarray, box) -> tuple[tuple[float, float, float, float], float] | None:
    """The best place of ``template`` in a window around ``box`` (its size plus a margin), and its score."""
    x1, y1, x2, y2 = box
    w, h = template.shape[1], template.shape[0]
    margin = max(24, int(max(w, h)))
    H, W = grey.shape[:2]
    wx1, wy1 = max(0, int(x1) - margin), max(0, int(y1) - margin)
    wx2, wy2 = min(W, int(x2) + margin), min(H, int(y2) + margin)
    window = grey[wy1:wy2, wx1:wx2]
    if window.shape[0] < h or window.shape[1] < w or w < 2 or h < 2:
        return None
    scores = cv2.matchTemplate(window, template, cv2.TM_CCOEFF_NORMED)
    _, best, _, (bx, by) = cv2.minMaxLoc(scores)
    if not np.isfinite(best):
        return None
    nx, ny = wx1 + bx, wy1 + by
    return (float(nx), float(ny), float(nx + w), float(ny + h)), float(best)


def carry(store: MissionStore, frame_id: str, box, *, max_frames: int = MAX_FRAMES, min_match: float = MIN_MATCH,
          decoded: Callable[[Path], object] = open_upright) -> list[Proposal]:
    """Proposals of the object in ``box`` on frame ``frame_id``'s neighbours, forward and back, in
    frame order (none for a frame outside a sequence). Frames where the model has it already are left
    out (see ``FOUND_IOU``)."""
    view = store.view()
    frame = view.frame(frame_id)
    if frame is None:
        raise ReviewError(f"no frame {frame_id} in mission {view.name}")
    if not frame.group:
        return []
    frames = frames_of_group(view, frame.group)
    at = next(i for i, f in enumerate(frames) if f.frame_id == frame_id)
    start = _grey(store, frame, decoded)
    if start is None:
        return []
    template = _patch(start, box)
    out: list[Proposal] = []
    for step in (1, -1):
        last = tuple(float(v) for v in box)
        camera = CameraMotion("phase")
        _shift(reduced_frame(store, frame), camera)
        for k in range(1, max_frames + 1):
            i = at + step * k
            if not 0 <= i < len(frames):
                break
            dx, dy = _shift(reduced_frame(store, frames[i]), camera)
            grey = _grey(store, frames[i], decoded)
            moved = (last[0] + dx, last[1] + dy, last[2] + dx, last[3] + dy)
            found = None if grey is None else _follow(grey, template, moved)
            if found is None or found[1] < min_match:
                break
            last = found[0]
            again = _patch(grey, last)
            template = again if again.shape == template.shape else template  # the object as last seen
            model = [d.box for d in tracked_boxes(view, frames[i].frame_id)]
            if model:
                ious = iou_matrix(np.asarray([last]), np.asarray(model))[0]
                if ious.max() >= FOUND_IOU:
                    last = tuple(float(v) for v in model[int(ious.argmax())])
                    continue
            out.append(Proposal(frames[i].frame_id, last, round(found[1], 3), step * k))
    return sorted(out, key=lambda p: p.offset)


def between(view: MissionView, first: tuple[str, Sequence[float]], last: tuple[str, Sequence[float]]) -> list[Proposal]:
    """The boxes between two drawn on one object (frame id, box each), linearly interpolated on the
    frames of their sequence between them."""
    a, b = view.frame(first[0]), view.frame(last[0])
    if a is None or b is None or not a.group or a.group != b.group:
        raise ReviewError("both boxes must be on frames of one sequence to interpolate between them")
    frames = frames_of_group(view, a.group)
    ia = next(i for i, f in enumerate(frames) if f.frame_id == a.frame_id)
    ib = next(i for i, f in enumerate(frames) if f.frame_id == b.frame_id)
    if ia > ib:
        (ia, first), (ib, last) = (ib, last), (ia, first)
    ba, bb = np.asarray(first[1], float), np.asarray(last[1], float)
    return [Proposal(frames[i].frame_id, tuple(float(v) for v in ba + (bb - ba) * (i - ia) / (ib - ia)), 1.0, i - ia)
            for i in range(ia + 1, ib)]


def confirm_proposals(view: MissionView, proposals: Sequence[Proposal], class_id: int, taxonomy: Taxonomy, *,
                      drawn: str | None = None) -> Change:
    """The proposals a person kept, as boxes they drew: one ``carry`` event, one track (the drawn
    box's, ``drawn``: its det_id, when it has one)."""
    if not proposals:
        raise ReviewError("no proposals to confirm")
    cid, name = _class(taxonomy, class_id)
    first = view.frame(proposals[0].frame_id)
    origin = view.detection(drawn) if drawn else None
    track = origin.track_id if origin is not None and origin.track_id else (
        next_track_id(view, first.group) if first is not None and first.group else None)
    news = [Detection(det_id=str(uuid.uuid4()), frame_id=p.frame_id, box=_clip_box(view, p.frame_id, p.box),
                      class_id=cid, class_name=name, score=1.0, kind=Kind.HUMAN.value, status=Status.ACCEPTED.value,
                      class_scores={name: 1.0}, track_id=track, track_fixed=track is not None) for p in proposals]
    olds = []
    if origin is not None and track is not None and (origin.track_id != track or not origin.track_fixed):
        olds, news = [origin], [*news, replace(origin, track_id=track, track_fixed=True)]  # the drawn box joins it
    return _changed("carry", olds, news, class_name=name, track_id=track, drawn=drawn)
