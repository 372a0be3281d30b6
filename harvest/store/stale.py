"""The stale-edit rule's comparison of records, in one place for both of its users.

``harvest.review.apply`` refuses an action on a box that is no longer as the page showed it; a sync
into the catalogue (harvest.store.pg.sync) refuses to apply a folder's review event to a box that is
no longer as that event saw it. Both compare records through :func:`as_checked`, so the two can never
disagree about what counts as "changed since".
"""

from __future__ import annotations

TRACK_ACTIONS = frozenset({"confirm_track", "relabel_track", "delete_track", "split_track", "carry"})
"""Actions on tracks (harvest.review.track_actions, .proposals): their boxes' track ids are a person's.
Any other action's check and undo leave track ids to the tracker (harvest.review.tracks), which may
recompute them between a page's read and its action without making it stale."""


def as_checked(doc: dict | None, action: str | None) -> dict | None:
    """A box's record as a stale check compares it: without the tracker's track id, but for a track action."""
    if doc is None or action in TRACK_ACTIONS or "track_id" not in doc:
        return doc
    return {k: v for k, v in doc.items() if k != "track_id"}
