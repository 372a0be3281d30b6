"""Operator actions on a mission: relabel, move, draw, delete, split a merge, accept, undo.

Every action is a pure function of the current state (a :class:`~harvest.store.MissionView`) that
returns a :class:`Change`: the detection records to put or remove, the frame fields to set, and an
audit event holding the records before and after. :func:`apply` runs one under the mission's lock,
so the app, the notebook and the CLI all write the same store the same way, and any correction can
be undone (the undo is itself an event) and audited.
:func:`harvest.review.apply` runs one as a user, with the team's rules (harvest.review.apply).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field, replace

from harvest.accounts import event_user
from harvest.classes import Taxonomy
from harvest.store import MissionView
from harvest.store.mission import utc_now
from harvest.store.stale import TRACK_ACTIONS, as_checked
from harvest.types import Detection, FrameStatus, Kind, Status

EDITABLE = (Kind.MERGED, Kind.HUMAN)
"""Review works on merged predictions and human boxes; raw predictions stay as recorded."""
# TRACK_ACTIONS and as_checked, the stale rule's comparison of records, live in harvest.store.stale: a sync
# into the catalogue applies the same rule (harvest.store.pg.sync); they stay importable from here.


class ReviewError(ValueError):
    """The action does not apply (unknown box, bad class, nothing to undo); nothing was changed."""


@dataclass(frozen=True)
class Seen:
    """What the user was shown when they acted: the frames on their page and the boxes drawn on it. An
    action on a frame that was not shown, or on a box that differs from the one shown, is stale."""

    frame_ids: tuple[str, ...]
    boxes: tuple[Detection, ...]

    @classmethod
    def of(cls, frame_ids, boxes) -> Seen:
        return cls(tuple(frame_ids), tuple(boxes))


class StaleEdit(ReviewError):
    """Someone else changed a box after this page read it; nothing was changed, and the page should
    show the box as it is now."""


@dataclass(frozen=True)
class Change:
    """What an action does. ``put`` holds records; ``event`` is the audit entry as it is stored
    (its before/after are the records' ``to_doc()``: the trail on disk is JSON, whatever the types)."""

    action: str
    frame_ids: tuple[str, ...]
    put: tuple[Detection, ...] = ()
    remove: tuple[str, ...] = ()
    frames: dict[str, dict] = field(default_factory=dict)  # frame_id -> fields to set
    event: dict = field(default_factory=dict)
    undoes: str | None = None


# --- helpers --------------------------------------------------------------------------------------


def _editable(view: MissionView, det_id: str) -> Detection:
    det = view.detection(det_id)
    if det is None:
        raise ReviewError(f"no detection {det_id} in mission {view.name}")
    if det.kind not in EDITABLE:
        raise ReviewError(f"detection {det_id} is a raw prediction; review the merged box it belongs to")
    return det


def _class(taxonomy: Taxonomy, class_id: int) -> tuple[int, str]:
    try:
        return int(class_id), taxonomy.name(int(class_id))
    except (ValueError, TypeError) as exc:
        raise ReviewError(str(exc)) from None


def _clip_box(view: MissionView, frame_id: str, box) -> tuple[float, float, float, float]:
    frame = view.frame(frame_id)
    if frame is None:
        raise ReviewError(f"no frame {frame_id} in mission {view.name}")
    try:
        x1, y1, x2, y2 = (float(v) for v in box)
    except (TypeError, ValueError):
        raise ReviewError(f"a box is four numbers x1, y1, x2, y2; got {box!r}") from None
    w, h = float(frame.width), float(frame.height)
    x1, x2 = sorted((min(max(x1, 0.0), w), min(max(x2, 0.0), w)))
    y1, y2 = sorted((min(max(y1, 0.0), h), min(max(y2, 0.0), h)))
    if x2 - x1 < 1 or y2 - y1 < 1:
        raise ReviewError(f"box {box!r} is empty inside the {int(w)}x{int(h)} frame")
    return (x1, y1, x2, y2)


def _event(action: str, frame_ids, before: dict, after: dict, frames_before=None, frames_after=None, **extra) -> dict:
    return {
        "event_id": str(uuid.uuid4()),
        "at": utc_now(),
        "action": action,
        "frame_id": frame_ids[0] if len(frame_ids) == 1 else None,
        "frame_ids": list(frame_ids),
        "before": before,
        "after": after,
        "frames_before": frames_before or {},
        "frames_after": frames_after or {},
        **extra,
    }


def _changed(action: str, olds: list[Detection], news: list[Detection], **extra) -> Change:
    frame_ids = tuple(dict.fromkeys(d.frame_id for d in olds + news))
    before = {d.det_id: d.to_doc() for d in olds}
    after = {d.det_id: d.to_doc() for d in news}
    return Change(action, frame_ids, put=tuple(news), event=_event(action, frame_ids, before, after, **extra))


# --- actions --------------------------------------------------------------------------------------


def relabel(view: MissionView, det_ids, class_id: int, taxonomy: Taxonomy) -> Change:
    """Give one box or many (the gallery's bulk relabel) another class."""
    ids = [det_ids] if isinstance(det_ids, str) else list(det_ids)
    cid, name = _class(taxonomy, class_id)
    olds = [_editable(view, d) for d in ids]
    news = [replace(d, class_id=cid, class_name=name, status=Status.RELABELLED if d.class_id != cid else d.status)
            for d in olds]
    return _changed("relabel", olds, news, class_name=name)


def move(view: MissionView, det_id: str, box) -> Change:
    """Move or resize a box (pixel xyxy of the original frame; clipped to it)."""
    old = _editable(view, det_id)
    new_box = _clip_box(view, old.frame_id, box)
    status = Status.ACCEPTED if old.status == Status.PENDING else old.status
    new = replace(old, box=new_box, status=status, moved=True)
    return _changed("move", [old], [new])


def add_box(view: MissionView, frame_id: str, box, class_id: int, taxonomy: Taxonomy) -> Change:
    """A box the model missed, drawn by the operator."""
    cid, name = _class(taxonomy, class_id)
    new = Detection(det_id=str(uuid.uuid4()), frame_id=frame_id, box=_clip_box(view, frame_id, box),
                    class_id=cid, class_name=name, score=1.0, kind=Kind.HUMAN.value, status=Status.ACCEPTED.value,
                    class_scores={name: 1.0})
    return _changed("add", [], [new])


def delete(view: MissionView, det_ids) -> Change:
    """Reject boxes (a false alarm). They stay in the log as rejected, so undo and audit keep working."""
    ids = [det_ids] if isinstance(det_ids, str) else list(det_ids)
    olds = [_editable(view, d) for d in ids]
    news = [replace(d, status=Status.REJECTED.value) for d in olds]
    return _changed("delete", olds, news)


def split(view: MissionView, det_id: str) -> Change:
    """Undo the merge filter for one box: each raw member becomes a box of its own to review."""
    old = _editable(view, det_id)
    in_frame = {d.det_id: d for d in view.detections(old.frame_id)}  # its members are boxes of its frame
    members = [in_frame[m] for m in old.members if m in in_frame]
    if len(members) < 2:
        raise ReviewError(f"detection {det_id} is not a merge of several boxes")
    news = [Detection(det_id=str(uuid.uuid4()), frame_id=old.frame_id, box=m.box, class_id=m.class_id,
                      class_name=m.class_name, score=m.score, kind=Kind.MERGED.value, status=Status.PENDING.value,
                      members=(m.det_id,), class_scores={m.class_name: m.score}, split_from=det_id)
            for m in members]
    gone = replace(old, status=Status.REJECTED.value, split=True)
    frame = view.frame(old.frame_id)
    if frame is None or frame.status != FrameStatus.REVIEWED:
        return _changed("split", [old], [gone, *news])
    # the split boxes are predictions nobody confirmed yet: the frame goes back to the queue
    fid = old.frame_id
    before, after = {fid: {"status": frame.status}}, {fid: {"status": FrameStatus.PENDING.value}}
    change = _changed("split", [old], [gone, *news], frames_before=before, frames_after=after)
    return replace(change, frames=after)


def accept_frame(view: MissionView, frame_id: str) -> Change:
    """The operator is done with the frame: its pending boxes are accepted, it counts as reviewed."""
    frame = view.frame(frame_id)
    if frame is None:
        raise ReviewError(f"no frame {frame_id} in mission {view.name}")
    olds = [d for d in view.detections(frame_id) if d.kind in EDITABLE and d.status == Status.PENDING]
    news = [replace(d, status=Status.ACCEPTED.value) for d in olds]
    before = {frame_id: {"status": frame.status}}
    after = {frame_id: {"status": FrameStatus.REVIEWED.value}}
    change = _changed("accept", olds, news, frames_before=before, frames_after=after)
    return replace(change, frame_ids=(frame_id,), frames=after,
                   event={**change.event, "frame_id": frame_id, "frame_ids": [frame_id]})


def undo(view: MissionView, frame_id: str | None = None, *, by: str | None = None) -> Change:
    """Revert the latest action that is not undone yet (of one frame, when given; of user ``by``, when
    given: :func:`apply` passes its user, so undo takes back the user's own last action). Refused with a
    StaleEdit when someone changed one of its boxes since: undoing would overwrite their change."""
    for event in view.events_newest_first():
        if event.get("action") == "undo" or event.get("undone_by"):
            continue
        if frame_id is not None and frame_id not in event.get("frame_ids", []):
            continue
        if by is not None and event_user(event) != by:
            continue
        before, after = event.get("before", {}), event.get("after", {})
        action = event.get("action")
        for det_id, doc in after.items():
            now = view.detection(det_id)
            if as_checked(now.to_doc() if now is not None else None, action) != as_checked(doc, action):
                raise stale(view, det_id, now, "since your action, so undoing it would overwrite that")
        try:
            put = tuple(_kept_track(Detection.from_doc(doc), view, action) for doc in before.values() if doc is not None)
        except (KeyError, TypeError, ValueError) as exc:
            raise ReviewError(f"event {event.get('event_id')} ({event.get('action')}) cannot be undone: a record "
                              f"in it is malformed ({type(exc).__name__}: {exc})") from None
        remove = tuple(det for det in after if before.get(det) is None)
        frames = dict(event.get("frames_before") or {})
        ev = _event("undo", event.get("frame_ids", []), after, before, event.get("frames_after"), frames,
                    undoes=event["event_id"])
        return Change("undo", tuple(event.get("frame_ids", [])), put=put, remove=remove, frames=frames, event=ev,
                      undoes=event["event_id"])
    raise ReviewError("nothing to undo" + (f" on frame {frame_id}" if frame_id else "")
                      + (f" by {by}" if by is not None else ""))


def _kept_track(det: Detection, view: MissionView, action: str | None) -> Detection:
    """An undone box as it was, but in the track the tracker gives it now (unless the action set tracks)."""
    if action in TRACK_ACTIONS:
        return det
    now = view.detection(det.det_id)
    return replace(det, track_id=now.track_id) if now is not None else det


def open_boxes(view: MissionView, frame_id: str | None = None) -> list[Detection]:
    """The boxes an operator works on (in one frame, or the whole mission): merged and human, not rejected."""
    return [d for d in view.detections(frame_id) if d.kind in EDITABLE and d.status != Status.REJECTED]


def stale(view: MissionView, det_id: str, now: Detection | None, when: str) -> StaleEdit:
    """The refusal of an action on a box that changed: it names who changed it last, and when."""
    last = next((e for e in view.events_newest_first() if det_id in e.get("after", {})), None)
    who = f"{event_user(last)} at {last.get('at', '?')}" if last else "another process"
    what = f"{now.class_name} box {det_id[:8]}" if now is not None else f"box {det_id[:8]}"
    return StaleEdit(f"the {what} was changed by {who} {when}; nothing was changed, and it is shown as it is now")
