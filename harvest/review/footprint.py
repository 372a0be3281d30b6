"""The frames an action will read, named before it runs: :func:`frames_read`.

``harvest.review.apply`` hands them to the transaction (``Transaction.hold``). The catalogue locks a
frame's row when an action first reads it (harvest.store.pg.transaction), so an action on many frames
(a track's, a bulk relabel, the undo of either) would lock them in the order it reads them, and two such
actions reading in opposite orders would each hold a frame the other waits for: a deadlock, which the
database breaks by rolling one back. Locked all at once in one order before the action runs, they cannot
deadlock: the later action waits for the first's commit, then reads its change (and its stale-edit
check sees it). A folder's transaction locks the whole mission and never asks.

Each rule reads the committed state only (no lock), with the action's own arguments, and names the
frames the action reads: for a box, its frame (a box never moves to another frame); for a track, every
frame of its sequence (the track actions read the sequence to find the track). An action without a rule
(a caller's own) locks its frames as it reads them, as before; a rule that cannot tell (an unknown box,
nothing to undo) names nothing, and the action itself then says what is wrong.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from harvest.review.actions import ReviewError, accept_frame, add_box, delete, move, relabel, split, undo
from harvest.review.proposals import confirm_proposals
from harvest.review.track_actions import confirm_track, delete_track, relabel_track, split_track
from harvest.review.tracks import group_frame_ids, group_of_track
from harvest.store import MissionView


def frames_read(view: MissionView, action: Callable, args: tuple, kwargs: dict) -> set[str]:
    """The frames ``action(view, *args, **kwargs)`` will read, from ``view`` (the committed state)."""
    rule = _RULES.get(action)
    if rule is None:
        return set()
    try:
        return set(rule(view, *args, **kwargs))
    except (ReviewError, KeyError, TypeError, ValueError, AttributeError):  # bad arguments: the action says so
        return set()


def _boxes(view: MissionView, det_ids, *_, **__) -> Iterable[str]:
    ids = [det_ids] if isinstance(det_ids, str) else list(det_ids)
    return {d.frame_id for det_id in ids if (d := view.detection(det_id)) is not None}


def _frame(view: MissionView, frame_id: str, *_, **__) -> Iterable[str]:
    return {frame_id}


def _track(view: MissionView, track_id: str, *_, **__) -> Iterable[str]:
    return group_frame_ids(view, group_of_track(track_id))


def _undo(view: MissionView, frame_id: str | None = None, *, by: str | None = None) -> Iterable[str]:
    """The frames of the action the undo takes back (it reads their boxes), as the committed state has it."""
    change = undo(view, frame_id, by=by)
    return {*change.frame_ids, *(d.frame_id for d in change.put)}


def _proposals(view: MissionView, proposals, *_, drawn: str | None = None, **__) -> Iterable[str]:
    """The proposals' frames, the drawn box's, and its sequence's (a new track's id is one none of it has)."""
    frames = {p.frame_id for p in proposals}
    if drawn and (origin := view.detection(drawn)) is not None:
        frames.add(origin.frame_id)
    first = view.frame(proposals[0].frame_id) if proposals else None
    if first is not None and first.group:
        frames.update(group_frame_ids(view, first.group))
    return frames


_RULES: dict[Callable, Callable[..., Iterable[str]]] = {
    relabel: _boxes, delete: _boxes, move: _boxes, split: _boxes,
    add_box: _frame, accept_frame: _frame,
    undo: _undo,
    confirm_track: _track, relabel_track: _track, delete_track: _track, split_track: _track,
    confirm_proposals: _proposals,
}
