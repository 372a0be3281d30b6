"""A mission of the catalogue as a store: :class:`PgMission` stands where a ``harvest.store.MissionStore``
does, behind the same contract (docs/architecture.md, "The store contract and its two backends"):

* :meth:`~PgMission.view`: the committed state (harvest.store.pg.view), one object per version;
* :meth:`~PgMission.transaction`: a review's changes in one database transaction
  (harvest.store.pg.transaction), which ``harvest.review.apply``, undo, the track actions and the
  tracker write through as they write a folder's;
* ``claim_table``: which reviewer works on which frame (harvest.store.pg.claims), for
  ``harvest.store.claims``.

Frames come from a mission folder, pushed in by ``harvest sync``; the file store (harvest.store.pg
.filestore) is the mission's ``root``, so ``root / frame.original`` is a frame's original here as in a
folder.

Connections: one reads (autocommit; views and their queries); transactions and claims each take a
writing connection of their own from a small pool (opened when first needed), so a transaction waiting
for another process's lock holds up neither a page reading the mission nor another reviewer's action
on other frames, in an app server where every reviewer's session shares this store.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path

from harvest.store.log_file import StoreError
from harvest.store.mission import LOCK_TIMEOUT_S
from harvest.store.pg.claims import PgClaims
from harvest.store.pg.schema import check_schema
from harvest.store.pg.transaction import PgTransaction, transaction
from harvest.store.pg.url import connect, describe
from harvest.store.pg.view import PgMissionView

IDLE_WRITERS = 4
"""Writing connections kept open between transactions (more are opened while more run at once)."""


class PgMission:
    """One mission of the catalogue at ``url`` (a libpq URI), by its name (any text: it is data)."""

    def __init__(self, url: str, name: str, conn=None):
        self.url, self.where = url, describe(url)
        self._conn = conn if conn is not None else connect(url)
        check_schema(self._conn, self.where)
        row = self._conn.execute("SELECT mission_id FROM harvest.missions WHERE name = %s", [name]).fetchone()
        if row is None:
            names = ", ".join(catalogue_mission_names(self._conn)[:20]) or "none yet"
            raise StoreError(f"no mission {name!r} in the catalogue {self.where} (it has: {names})")
        self.mission_id = row[0]
        self.name = name
        files = self._conn.execute("SELECT value FROM harvest.settings WHERE key = %s", ["files"]).fetchone()
        self.root = Path(files[0]) if files else Path()
        self._cached: PgMissionView | None = None
        self._idle: list = []  # writing connections not in use
        self._pool = threading.Lock()
        self.claim_table = PgClaims(self)

    @property
    def originals(self) -> Path:
        return self.root / "originals"

    @property
    def crops(self) -> Path:
        return self.root / "crops"

    def exists(self) -> bool:
        return True

    def view(self) -> PgMissionView:
        version, record, skipped = self._conn.execute(
            "SELECT version, record, skipped FROM harvest.missions WHERE mission_id = %s", [self.mission_id]).fetchone()
        if self._cached is None or self._cached.version != version:
            self._cached = PgMissionView(self, version, record, skipped, before=self._cached)
        return self._cached

    def view_at(self, version: int) -> PgMissionView | None:
        """The view this store holds when it is of ``version`` (a transaction's, which read it), else None:
        the committed state without asking the catalogue again."""
        cached = self._cached
        return cached if cached is not None and cached.version == version else None

    def transaction(self) -> AbstractContextManager[PgTransaction]:
        """The mission as it is now, for changes committed together or not at all (an exception inside
        the block writes nothing); frames read in it stay locked until it ends."""
        return transaction(self)

    @contextmanager
    def writing(self) -> Iterator:
        """A writing connection, this block's alone; back to the pool after it unless it broke."""
        from psycopg.pq import TransactionStatus

        with self._pool:
            conn = self._idle.pop() if self._idle else None
        if conn is None or conn.closed:
            conn = connect(self.url)
            # a lock waited on longer is a StoreError (database_transaction): set once, not per transaction
            conn.execute("SELECT set_config('lock_timeout', %s, false)", [f"{int(LOCK_TIMEOUT_S * 1000)}ms"])
        try:
            yield conn
        finally:
            if conn.closed or conn.broken or conn.info.transaction_status != TransactionStatus.IDLE:
                conn.close()
            else:
                with self._pool:
                    kept = len(self._idle) < IDLE_WRITERS
                    if kept:
                        self._idle.append(conn)
                if not kept:
                    conn.close()

    def close(self) -> None:
        with self._pool:
            idle, self._idle = self._idle, []
        for conn in idle:
            conn.close()
        self._conn.close()

    def query(self, sql: str, params) -> list[tuple]:
        return self._conn.execute(sql, params).fetchall()


def catalogue_mission_names(conn) -> list[str]:
    return [r[0] for r in conn.execute("SELECT name FROM harvest.missions ORDER BY name")]
