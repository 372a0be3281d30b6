"""Claims of a catalogue mission: the table ``harvest.claims``, the ``claim_table`` of a PgMission that
``harvest.store.claims`` reads and changes (the rule of which frame a reviewer gets is that module's,
for both backends; this one only keeps the rows).

Why an advisory lock: a claim is a read of every claim of the mission (a few rows, one a reviewer), a
choice and a write, which must not interleave with another server's. ``pg_advisory_xact_lock`` on the
mission serializes exactly that, for the milliseconds it takes, and touches no row a review locks, so a
reviewer waiting for a frame never waits for another's edit. The table's keys hold it too: one row a
frame and one a user, so no frame is ever claimed twice whatever a caller does.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from harvest.store.claims import Claim
from harvest.store.pg.transaction import database_transaction

CLAIMS_LOCK = 0x636C6D73  # "clms": pg_advisory_xact_lock(CLAIMS_LOCK, mission) while claims change


class PgClaims:
    """The claims of one catalogue mission (``store``: its PgMission)."""

    def __init__(self, store):
        self._store = store

    def _rows(self, run) -> dict[str, Claim]:
        rows = run("SELECT frame_id, user_name, until FROM harvest.claims WHERE mission_id = %s",
                   [self._store.mission_id])
        return {fid: Claim(fid, user, float(until)) for fid, user, until in rows}

    def read(self) -> dict[str, Claim]:
        """Every claim as stored (expired ones too), without a lock."""
        return self._rows(self._store.query)

    @contextmanager
    def changing(self, now: float) -> Iterator[dict[str, Claim]]:
        """The live claims under the mission's claims lock; the mission's rows made the dict as the caller
        left it (expired ones dropped), only when it changed, and only the rows that differ: a claim is
        one reviewer's row gone and one made, not every reviewer's rows rewritten (8 reviewers claiming
        70 times a second left the table mostly dead rows)."""
        mid = self._store.mission_id
        with database_transaction(self._store, "the claim") as conn:
            conn.execute("SELECT pg_advisory_xact_lock(%s::int, %s::int)", [CLAIMS_LOCK, mid & 0x7FFFFFFF])
            stored = self._rows(lambda q, p: conn.execute(q, p).fetchall())
            claims = {fid: c for fid, c in stored.items() if c.live(now)}
            kept = dict(claims)
            yield kept
            if kept != claims:
                gone = sorted(fid for fid, c in stored.items() if kept.get(fid) != c)
                new = sorted((c for fid, c in kept.items() if stored.get(fid) != c), key=lambda c: c.frame_id)
                if gone:  # first: a user's new row may take the place of its old one (one row a user)
                    conn.execute("DELETE FROM harvest.claims WHERE mission_id = %s AND frame_id = ANY(%s)", [mid, gone])
                if new:
                    conn.cursor().executemany(
                        "INSERT INTO harvest.claims (mission_id, frame_id, user_name, until) VALUES (%s, %s, %s, %s)",
                        [(mid, c.frame_id, c.user, c.until) for c in new])
