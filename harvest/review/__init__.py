"""The review stage: what a person does to a mission's boxes, and in what order.

One package, the way onboard/ and dataset/ are: every page, the notebook and the CLI review through it.

* ``actions``: the box and frame actions (relabel, move, draw, delete, split a merge, accept, undo),
  pure functions of a mission's state that return a :class:`Change`;
* ``tracks`` and ``track_actions``: a mission's merged boxes linked across the frames of a video into
  tracks, and the actions on a whole track (confirm, relabel, reject, split);
* ``proposals``: a box a person drew, carried to the neighbouring frames as proposals to confirm;
* ``apply``: :func:`apply` runs any of them as a user, with the team's rules (role, attribution,
  stale edits, per-user undo);
* ``queue``: :func:`review_queue`, the one queue (the learned order, harvest.review.order, or the one
  heuristic, harvest.review.arrays);
* ``crops``: the one crop pipeline (the page, the gallery, the notebook and the track strip).

``from harvest import review`` gives the actions, ``review.apply`` and the queue.
"""

from harvest.accounts import AccessDenied, event_user
from harvest.review.actions import (
    EDITABLE,
    Change,
    ReviewError,
    Seen,
    StaleEdit,
    accept_frame,
    add_box,
    delete,
    move,
    open_boxes,
    relabel,
    split,
    undo,
)
from harvest.review.apply import apply
from harvest.review.queue import LOW_SCORE, RISK_LABELS, QueueItem, detection_risk, frame_risk, review_queue
from harvest.store import StoreError

__all__ = [
    "EDITABLE", "LOW_SCORE", "RISK_LABELS", "AccessDenied", "Change", "QueueItem", "ReviewError", "Seen", "StaleEdit",
    "StoreError", "accept_frame", "add_box", "apply", "delete", "detection_risk", "event_user", "frame_risk", "move",
    "open_boxes", "relabel", "review_queue", "split", "undo",
]
