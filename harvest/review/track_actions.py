"""Actions on a whole track: confirm, relabel or reject an object across all its frames, or cut a track
the tracker joined from two objects. Each is one event in the log, so undo takes the whole action back.

They are actions like harvest.review.actions' (pure functions of a state, returning a Change) and run
through :func:`harvest.review.apply` with its user, role, claims, attribution and undo. **The label
rule holds**: the page shows every box an action will touch (the track's strip of crops) and passes
them as ``seen``; an action covers the track's boxes as they are now, and any of them that the strip
did not show (a box the tracker added since) or that changed makes the action stale: nothing is
written. A frame whose boxes a track action confirmed still needs its own accept, since only a
person can say that nothing in it was missed.
"""

from __future__ import annotations

from dataclasses import replace

from harvest.classes import Taxonomy
from harvest.review.actions import Change, ReviewError, _changed, _class
from harvest.review.tracks import (
    Track,
    frames_of_group,
    group_of_track,
    last_number,
    track_detections,
    track_of,
)
from harvest.store import MissionView
from harvest.types import Detection, Status


def _track(view: MissionView, track_id: str) -> tuple[Track, list[Detection]]:
    track = track_of(view, track_id)
    if track is None:
        raise ReviewError(f"no track {track_id} in mission {view.name} (harvest tracks lists them)")
    return track, track_detections(view, track)


def confirm_track(view: MissionView, track_id: str) -> Change:
    """Every pending box of the track becomes a confirmed label (its frames still need their accept)."""
    _, dets = _track(view, track_id)
    olds = [d for d in dets if d.status == Status.PENDING]
    if not olds:
        raise ReviewError(f"every box of track {track_id} is confirmed already")
    return _changed("confirm_track", olds, [replace(d, status=Status.ACCEPTED.value) for d in olds],
                    track_id=track_id)


def relabel_track(view: MissionView, track_id: str, class_id: int, taxonomy: Taxonomy) -> Change:
    """The whole track takes a class: a person says what the object is, so each box is confirmed too."""
    cid, name = _class(taxonomy, class_id)
    _, dets = _track(view, track_id)
    news = [replace(d, class_id=cid, class_name=name,
                    status=Status.RELABELLED.value if d.class_id != cid
                    else (Status.ACCEPTED.value if d.status == Status.PENDING else d.status)) for d in dets]
    return _changed("relabel_track", dets, news, track_id=track_id, class_name=name)


def delete_track(view: MissionView, track_id: str) -> Change:
    """The whole track is a false alarm: every box is rejected (kept in the log for undo and audit)."""
    _, dets = _track(view, track_id)
    return _changed("delete_track", dets, [replace(d, status=Status.REJECTED.value) for d in dets],
                    track_id=track_id)


def split_track(view: MissionView, track_id: str, frame_id: str) -> Change:
    """The tracker joined two objects: the track is cut before ``frame_id``, which starts a new track.
    Both parts are fixed (``track_fixed``): the tracker never joins them again."""
    track, dets = _track(view, track_id)
    at = {b.det_id: b.position for b in track.boxes}
    cut = next((b.position for b in track.boxes if b.frame_id == frame_id), None)
    if cut is None:
        raise ReviewError(f"frame {frame_id[:12]} holds no box of track {track_id}")
    if cut == min(at.values()):
        raise ReviewError(f"track {track_id} starts at frame {frame_id[:12]}: there is nothing before it to cut off")
    new_id = next_track_id(view, group_of_track(track_id))
    news = [replace(d, track_id=new_id if at[d.det_id] >= cut else track_id, track_fixed=True) for d in dets]
    return _changed("split_track", dets, news, track_id=track_id, new_track_id=new_id)


def next_track_id(view: MissionView, group: str) -> str:
    """A track id nobody in the sequence has."""
    used = (d.track_id for f in frames_of_group(view, group) for d in view.detections(f.frame_id))
    return f"{group}-{last_number(group, used) + 1}"
