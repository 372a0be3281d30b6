"""Running a transaction again when it lost a race it could not see coming: :func:`retried`.

A backend that locks frame by frame (the catalogue, harvest.store.pg.transaction) can be told by its
database that this transaction and another each held a row the other wanted (a deadlock) or could not
be put in one order with it (a serialization failure). The database rolls one back, so nothing of it
was written, and that same work, run again on the state the other left, will most likely go through.
That is :class:`WriteConflict`; any other StoreError is not retried (a lock held too long has already
been waited for, a lost connection or a refused row is no race).

The rule is written once for both backends: a folder's transaction holds the mission's one lock for
the whole block and never raises WriteConflict, so it runs once, as before. ``body`` runs again from
the start on a new transaction, reading the state anew: whatever it checks (harvest.review.apply's
stale-edit rule) is checked against the state the winner left, so a retry never overwrites the winner.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable
from typing import Any, TypeVar

from harvest.store.log_file import StoreError

T = TypeVar("T")

ATTEMPTS = 4
"""Tries in all before the user sees the error: a loser of a deadlock goes through on its second, unless
the same reviewers collide again and again."""
BACKOFF_S = 0.02
"""The first wait before a try again, doubled each time and jittered (x0.5 to x1.5), so two losers of one
race do not meet again at the same moment: about 0.02, 0.04, 0.08 s."""


class WriteConflict(StoreError):
    """Another process changed the same frames at the same moment and the database rolled this transaction
    back (a deadlock or a serialization failure): nothing was changed, and running it again may succeed."""


def retried(store: Any, body: Callable[[Any], T], *, attempts: int = ATTEMPTS) -> T:
    """``body(tx)`` in ``store.transaction()``, committed; run again on a new transaction (after a short
    jittered wait) when it ends in a WriteConflict, up to ``attempts`` tries in all. The last try's
    WriteConflict, saying how many were made, when none went through."""
    for attempt in range(1, attempts + 1):
        try:
            with store.transaction() as tx:
                return body(tx)
        except WriteConflict as exc:
            if attempt == attempts:
                raise WriteConflict(f"{exc} (tried {attempts} time{'s' if attempts > 1 else ''})") from None
            time.sleep(BACKOFF_S * 2 ** (attempt - 1) * random.uniform(0.5, 1.5))
    raise AssertionError("not reached")
