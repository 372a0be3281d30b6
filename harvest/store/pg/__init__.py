"""The catalogue: PostgreSQL, where the missions of many ground stations meet (issue 30, first slice).

The drone keeps recording to its TinyDB mission log (harvest.store), which needs no network; a station
pushes a mission folder into the catalogue with ``harvest sync`` (:func:`sync_mission`), and anyone
reads it back through the store's contract (:class:`PgMission`, opened by
``harvest.workspace.open_mission`` from a ``postgresql://`` URL), reviews it there (``harvest.review.apply``
on a PgMission, as on a folder) and claims its frames.

* ``url``: the libpq URI as given (a socket's, ``sslmode``...), and where a password may not be;
* ``schema``: the tables, the schema-version table and the ordered migrations;
* ``filestore``: the originals, on a shared path, atomic and checked by sha256 on arrival;
* ``rules``: how a folder's records and review events meet the catalogue's (the stale-edit rule);
* ``records``: the SQL of a sync, every value a parameter;
* ``sync``: the run (incremental, idempotent, one transaction per batch);
* ``view``: a catalogue mission read as a MissionView is;
* ``transaction``: a review's changes in one database transaction, frames locked as they are read;
* ``claims``: which reviewer works on which frame (the table ``harvest.claims``);
* ``mission``: ``PgMission``, the store: its view, its transactions, its claims;
* ``accounts``: the review app's accounts and the login throttle's counts, shared by every app server
  (harvest.workspace.open_accounts and login_throttle open them for a catalogue workspace).

psycopg 3 is an optional dependency (``pip install 'uav-harvest[pg]'``); nothing here imports it
until a catalogue is used.
"""

from __future__ import annotations

from harvest.store.pg.rules import BATCH
from harvest.store.pg.url import describe, is_catalogue_url, refuse_password_in_argv

__all__ = ["BATCH", "PgMission", "SyncReport", "catalogue_missions", "catalogue_names", "describe", "is_catalogue_url", "open_catalogue_mission",
           "refuse_password_in_argv", "sync_mission"]


def open_catalogue_mission(url: str, name: str):
    """The mission ``name`` of the catalogue at ``url`` (StoreError naming what is wrong)."""
    _need_psycopg()
    from harvest.store.pg.mission import PgMission

    return PgMission(url, name)


def catalogue_missions(url: str) -> list:
    """Every mission of the catalogue at ``url`` (PgMission; one reading connection for all), by name."""
    _need_psycopg()
    from harvest.store.pg.mission import PgMission, catalogue_mission_names
    from harvest.store.pg.schema import check_schema
    from harvest.store.pg.url import connect

    conn = connect(url)
    check_schema(conn, describe(url))
    return [PgMission(url, name, conn) for name in catalogue_mission_names(conn)]


def catalogue_names(url: str) -> list[str]:
    """The names of the catalogue's missions, sorted; the connection is closed again."""
    _need_psycopg()
    from harvest.store.pg.mission import catalogue_mission_names
    from harvest.store.pg.schema import check_schema
    from harvest.store.pg.url import connect

    with connect(url) as conn:
        check_schema(conn, describe(url))
        return catalogue_mission_names(conn)


def sync_mission(store, url: str, **options):
    """harvest.store.pg.sync.sync_mission (imported when first used: it needs psycopg)."""
    _need_psycopg()
    from harvest.store.pg.sync import sync_mission as run

    return run(store, url, **options)


def _need_psycopg() -> None:
    from harvest.store.log_file import StoreError

    try:
        import psycopg  # noqa: F401
    except ImportError:
        raise StoreError("a postgresql:// catalogue needs psycopg 3: pip install 'uav-harvest[pg]' "
                         "(or .venv/bin/python -m pip install 'psycopg[binary]')") from None


def __getattr__(name: str):
    if name in ("PgMission", "SyncReport"):
        from harvest.store.pg import mission, sync

        return getattr(mission if name == "PgMission" else sync, name)
    raise AttributeError(name)
