"""The parser of ``harvest queue``: the pending frames to review next, in the learned order. Kept beside
harvest.cli.parser, which calls :func:`add_queue_parser`."""

from __future__ import annotations

from harvest.review.order import MIN_REVIEWED


def add_queue_parser(sub, workspace_option, positive) -> None:
    queue = sub.add_parser(
        "queue",
        help="the frames of a mission to review next, in order, with expected corrections and why",
        description="List a mission's pending frames in the learned review order (the app's and the notebook's): a "
        "model fitted on the reviewed frames of the workspace and the corrections people made on them predicts each "
        "pending frame's relabels, moves, deletes and adds; near-identical frames do not crowd the list. With fewer "
        f"than {MIN_REVIEWED} reviewed frames in the workspace it is the heuristic risk order, and says so. Plan a "
        "review session with --budget.",
        epilog="Example: harvest queue --mission flight1 --budget 50 --json > plan.json",
    )
    queue.add_argument("--mission", required=True, help="the mission to plan")
    queue.add_argument("--budget", type=positive, metavar="N", help="only the first N frames")
    queue.add_argument("--user", metavar="NAME",
                       help="the queue of this reviewer: frames other reviewers hold (claims) are left out")
    queue.add_argument("--class", dest="cls", metavar="NAME", help="only frames with a box of this class")
    queue.add_argument("--json", action="store_true",
                       help="a JSON list of objects: frame_id, expected_corrections (null in the heuristic order), "
                       "reason, by_action, group")
    workspace_option(queue)
    queue.set_defaults(command_name="queue")
