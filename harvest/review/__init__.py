"""The review stage: what a person does to a mission's boxes, and in what order.

One package, the way onboard/ and dataset/ are: every page, the notebook and the CLI review through it.

* ``actions``: the box and frame actions (relabel, move, draw, delete, split a merge, accept, undo),
  pure functions of a mission's state that return a :class:`Change`;
* ``tracks`` (with ``tracker``, Ultralytics' trackers behind one call) and ``track_actions``: a
  mission's merged boxes linked across the frames of a video into tracks, and the actions on a whole track (confirm, relabel, reject, split);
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
from harvest.review.proposals import Proposal, between, carry, confirm_proposals
from harvest.review.queue import LOW_SCORE, RISK_LABELS, QueueItem, detection_risk, frame_risk, review_queue
from harvest.review.track_actions import confirm_track, delete_track, relabel_track, split_track
from harvest.review.tracker import DEFAULT_TRACKER, TrackerSettings
from harvest.review.tracks import Track, assign_tracks, mission_tracks, track_of
from harvest.store import StoreError

__all__ = [
    "DEFAULT_TRACKER", "EDITABLE", "LOW_SCORE", "RISK_LABELS", "AccessDenied", "Change", "Proposal", "QueueItem",
    "ReviewError", "Seen", "StaleEdit", "StoreError", "Track", "TrackerSettings", "accept_frame", "add_box", "apply",
    "assign_tracks", "between", "carry", "confirm_proposals", "confirm_track", "delete", "delete_track",
    "detection_risk", "event_user", "frame_risk", "mission_tracks", "move", "open_boxes", "relabel", "relabel_track",
    "review_queue", "split", "split_track", "track_of", "undo",
]
