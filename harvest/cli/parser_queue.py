"""The parsers of ``harvest queue`` (the pending frames to review next, in the learned order) and
``harvest tracks`` (a mission's objects across its video frames). Kept beside harvest.cli.parser, which
calls :func:`add_queue_parser` and :func:`add_tracks_parser`."""

from __future__ import annotations

from harvest.review.order import MIN_REVIEWED
from harvest.review.tracker import DEFAULT_TRACKER, TRACKERS


def add_queue_parser(sub, workspace_option, positive) -> None:
    queue = sub.add_parser(
        "queue",
        help="the frames of a mission to review next, in order, with expected corrections and why",
        description="List a mission's pending frames in the learned review order (the app's and the notebook's): a "
        "model fitted on the reviewed frames of the workspace and the corrections people made on them predicts each "
        "pending frame's relabels, moves, deletes and adds; near-identical frames do not crowd the list. With fewer "
        f"than {MIN_REVIEWED} reviewed frames in the workspace it is the order of the recording model's prior (shipped "
        "beside the bundled real-footage model, make prior), or for a model without one the heuristic risk order, and "
        "each entry says which. Plan a "
        "review session with --budget.",
        epilog="Example: harvest queue --mission flight1 --budget 50 --json > plan.json",
    )
    queue.add_argument("--mission", required=True, help="the mission to plan")
    queue.add_argument("--budget", type=positive, metavar="N", help="only the first N frames")
    queue.add_argument("--user", metavar="NAME",
                       help="the queue of this reviewer: frames other reviewers hold (claims) are left out")
    queue.add_argument("--class", dest="cls", metavar="NAME", help="only frames with a box of this class")
    queue.add_argument("--json", action="store_true",
                       help="a JSON list of objects: frame_id, source (the file name it came as), "
                       "expected_corrections (null in the heuristic order), reason, by_action, group")
    workspace_option(queue)
    queue.set_defaults(command_name="queue")


def add_tracks_parser(sub, workspace_option) -> None:
    tracks = sub.add_parser(
        "tracks",
        help="a mission's objects across its video frames (tracks), longest and least certain first",
        description="Link a mission's merged boxes across the frames of each video (or numbered stills, or "
        "frames that look alike) into tracks with Ultralytics' tracker, from what the log holds (no image is read, "
        "no model runs), and list them. A mission whose boxes have no tracks yet gets them now; --recompute links "
        "every sequence again. Reviews are never undone: a box a person confirmed, relabelled or drew, or whose "
        "track a person split, keeps its track. Review a whole track in the app (Review page) or the notebook.",
        epilog="Example: harvest tracks --mission flight1 --json > tracks.json",
    )
    tracks.add_argument("--mission", required=True, help="the mission whose tracks to list")
    tracks.add_argument("--recompute", action="store_true",
                        help="link every sequence again (after recording more frames into it, or with other settings)")
    tracks.add_argument("--tracker", choices=TRACKERS, default=DEFAULT_TRACKER.kind,
                        help=f"which of Ultralytics' trackers links the boxes (default {DEFAULT_TRACKER.kind})")
    tracks.add_argument("--json", action="store_true",
                        help="a JSON list of objects: track_id, class_name, frames (the number of frames), pending, "
                        "mean_score and boxes, a list of {frame_id, det_id} in frame order")
    workspace_option(tracks)
    tracks.set_defaults(command_name="tracks")
