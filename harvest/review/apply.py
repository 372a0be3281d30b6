"""Running an action: :func:`apply` is where the rules of a team are kept, for every action of
harvest.review (a box's, a frame's, a track's).

* the role is checked (a viewer changes nothing), whatever page or script asks;
* every event names its user, and the model and merge rule of the run that recorded its frames, so a
  correction can be traced to the model that caused it;
* **no silent overwrite**: given what the page showed (``seen``), an action on a box that someone
  changed since is refused with a :class:`StaleEdit` naming who changed it;
* undo takes back the user's own last action, through the same check;
* an action that lost a race on the catalogue (a deadlock: nothing written) runs again, checks and all.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from harvest.accounts import User, authorize, event_user
from harvest.onboard.notes import recorded_by
from harvest.review.actions import Change, Seen, StaleEdit, as_checked, open_boxes, stale, undo
from harvest.review.footprint import frames_read
from harvest.store import MissionStore, MissionView, Transaction
from harvest.store.retry import retried
from harvest.types import FrameStatus, Status


def apply(store: MissionStore, action: Callable[..., Change], *args, user: User,
          seen: Seen | None = None, **kwargs) -> Change:
    """Run ``action(view, *args)`` as ``user`` on the latest state under the lock and commit its change.

    AccessDenied when the user's role may not review. ``seen``: what the caller showed the user (the
    page's frames and boxes, the notebook's); an action on a frame that was not shown, or on a box that
    differs from the one shown, changes nothing and raises StaleEdit naming who changed it.

    On the catalogue the frames the action reads are locked first, all at once (harvest.review.footprint),
    so two actions on many frames do not deadlock; one that lost a race all the same (a WriteConflict,
    nothing written) runs again from the start, stale check included, on the state the winner left
    (harvest.store.retry): only when every try lost does the user see the error."""
    authorize(user, "review")
    if action is undo:
        kwargs["by"] = user.name
    return retried(store, lambda tx: _apply_in(tx, action, args, kwargs, user, seen))


def _apply_in(tx: Transaction, action: Callable[..., Change], args: tuple, kwargs: dict, user: User,
              seen: Seen | None) -> Change:
    """One try of :func:`apply` in the transaction ``tx``: the action, the checks, the change written."""
    tx.hold(lambda view: frames_read(view, action, args, kwargs))
    change = action(tx, *args, **kwargs)
    if seen is not None and action is not undo:  # undo checks its boxes against its own event, and
        _check_frames(tx, change, seen)  # takes back the user's last action wherever it was
        if _accepted_already(tx, change, seen, user):
            return replace(change, put=(), remove=(), frames={}, event={})  # done: nothing to commit
        _check_seen(tx, change, seen)
    runs = {fid: recorded_by(tx.mission, f.recorded_at) for fid in change.frame_ids
            if (f := tx.frame(fid)) is not None and f.predicted}
    change = replace(change, event={**change.event, "user": user.name,
                                    "recorded_by": {fid: run for fid, run in runs.items() if run}})
    tx.apply_change(change)
    return change


def _check_frames(view: MissionView, change: Change, seen: Seen) -> None:
    unseen = [fid for fid in change.frame_ids if fid not in seen.frame_ids]
    if unseen:
        raise StaleEdit(f"frame {unseen[0][:12]} was not the one on your page when you acted; nothing was "
                        "changed, and the page shows what is there now")


def _accepted_already(view: MissionView, change: Change, seen: Seen, user: User) -> bool:
    """An accept the same user just made, from the same page: a double click, or a key and the button
    at once. Its boxes are exactly the shown ones, accepted, and the frame's last action is this
    user's accept, not undone: the frame is as they asked, so the repeat changes nothing and is no
    error (a stale-edit message naming themselves would only alarm them)."""
    if change.action != "accept" or len(change.frame_ids) != 1:
        return False
    fid = change.frame_ids[0]
    frame = view.frame(fid)
    if frame is None or frame.status != FrameStatus.REVIEWED:
        return False
    last = next((e for e in view.events_newest_first() if fid in e.get("frame_ids", [])), None)
    if last is None or last.get("action") != "accept" or last.get("undone_by") or event_user(last) != user.name:
        return False
    accepted = {d.det_id: replace(d, status=Status.ACCEPTED.value if d.status == Status.PENDING else d.status).to_doc()
                for d in seen.boxes if d.frame_id == fid}
    return accepted == {d.det_id: d.to_doc() for d in open_boxes(view, fid)}


def _check_seen(view: MissionView, change: Change, seen: Seen) -> None:
    """Every box the change alters must be as the user saw it; accepting a frame vouches for all of its
    boxes, so exactly the boxes shown must be its open boxes now (none added, changed or removed). A
    track action covers the track's boxes as they are now: one the strip did not show is stale too."""
    shown = {d.det_id: as_checked(d.to_doc(), change.action) for d in seen.boxes}
    current = {det_id: doc for det_id, doc in change.event.get("before", {}).items() if doc is not None}
    if change.action == "accept":
        for fid in change.frame_ids:
            now = {d.det_id: d.to_doc() for d in open_boxes(view, fid)}
            gone = [det_id for det_id, doc in shown.items() if doc["frame_id"] == fid and det_id not in now]
            if gone:
                raise stale(view, gone[0], view.detection(gone[0]), "after this page read it")
            current.update(now)
    for det_id, doc in current.items():
        if shown.get(det_id) != as_checked(doc, change.action):
            raise stale(view, det_id, view.detection(det_id), "after this page read it")
