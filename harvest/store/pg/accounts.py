"""The review app's accounts and the login throttle's counts in the catalogue, for many app servers.

With a workspace that is a catalogue, every app server reads the same accounts (``harvest.accounts``
with :class:`CatalogueAccounts` as its storage) and counts the same failed logins (``harvest.login``
with :class:`CatalogueCounts`): a user added on one server can log in on any, and five wrong
passwords spread over two servers, or over a restart, are still five. The login cookie is the
catalogue's too (app/auth.py names it after the catalogue's cookie secret), so a browser a proxy moves
to another server stays logged in, and a logout is kept here (:meth:`CatalogueAccounts.log_out`), so
a cookie issued before it is refused by every server.

This module is storage only, SQL with every value a parameter: the rules (roles, hashing, the last
admin, the throttle's window) are harvest.accounts' and harvest.login's, written once for a file and
a catalogue alike. It imports neither (they import it), so there is no import circle.

One connection per object, shared by the threads of an app server under a lock; a connection the
server dropped (a restart of PostgreSQL) is opened again once before the error is given up to the caller.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Callable

from harvest.store.log_file import StoreError
from harvest.store.pg.schema import SCHEMA_VERSION, check_schema, current_version, ensure_schema
from harvest.store.pg.url import connect, describe

ACCOUNTS_VERSION = "accounts_version"
COOKIE_KEY = "cookie_key"
LOGGED_OUT = "logged_out:"
"""harvest.settings' key of a user's last logout, before the name: one row a user who ever logged out."""
THROTTLE_LOCK = 0x6C6F6731  # "log1": pg_advisory_xact_lock while one login's counts are read and changed


class _Connection:
    """A connection opened when first needed, one user at a time, opened again after the server dropped it."""

    def __init__(self, url: str):
        self.url, self.where = url, describe(url)
        self._conn = None
        self._lock = threading.Lock()

    def run(self, fn: Callable):
        """``fn(connection)``; once more on a new connection when the server had dropped this one."""
        import psycopg

        with self._lock:
            for attempt in (0, 1):
                if self._conn is None or self._conn.closed:
                    self._conn = connect(self.url)
                try:
                    return fn(self._conn)
                except psycopg.OperationalError:
                    broken = self._conn.broken or self._conn.closed
                    self._conn.close()
                    self._conn = None
                    if attempt or not broken:
                        raise
        raise AssertionError("not reached")

    def close(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None


class CatalogueAccounts:
    """The storage of harvest.accounts.Accounts in the catalogue: the table harvest.accounts, the cookie
    secret in harvest.settings. A catalogue with no tables yet has no accounts; the first change makes them
    (as a first sync does)."""

    def __init__(self, url: str):
        self.url = url
        self.where = f"the catalogue {describe(url)}"
        self.path = None  # no file: messages name self.where
        self._db = _Connection(url)

    def _readable(self, conn) -> bool:
        """Whether the catalogue has the accounts table: a new catalogue, or one from before accounts, has
        none (and so no accounts; the first change makes it); one of a newer harvest is refused."""
        if current_version(conn) > SCHEMA_VERSION:
            check_schema(conn, describe(self.url))  # says it is newer, and to upgrade
        return _has_table(conn, "harvest.accounts")

    def read(self) -> tuple[dict[str, dict], str]:
        def read(conn):
            if not self._readable(conn):
                return {}, ""
            with conn.transaction():  # the users and the secret of one state
                return self._users(conn), self._setting(conn, COOKIE_KEY) or ""

        return self._run(read)

    def stamp(self):
        """What changes with every change of the accounts (one small query: asked on every page run)."""
        return self._run(lambda conn: (self._setting(conn, ACCOUNTS_VERSION) or "0") if self._readable(conn) else 0)

    def update(self, edit: Callable[[dict[str, dict]], dict[str, dict]], new_key: str) -> tuple[dict, str, list[str]]:
        """``edit`` the current users, read under a lock that every other change waits for, and write what it
        returns, in one transaction: two servers changing accounts at once each see the other's change."""
        def update(conn):
            ensure_schema(conn, describe(self.url))
            with conn.transaction():
                conn.execute("LOCK TABLE harvest.accounts IN SHARE ROW EXCLUSIVE MODE")
                users = self._users(conn)
                new = edit(users)
                for name in users.keys() - new.keys():
                    conn.execute("DELETE FROM harvest.accounts WHERE name = %s", [name])
                for name, row in new.items():
                    if users.get(name) != row:
                        conn.execute(
                            "INSERT INTO harvest.accounts (name, role, hash, created) VALUES (%s, %s, %s, %s) "
                            "ON CONFLICT (name) DO UPDATE SET role = EXCLUDED.role, hash = EXCLUDED.hash, "
                            "created = EXCLUDED.created", [name, row["role"], row["hash"], row.get("created", "")])
                conn.execute("INSERT INTO harvest.settings (key, value) VALUES (%s, %s) ON CONFLICT (key) DO NOTHING",
                             [COOKIE_KEY, new_key])
                conn.execute("INSERT INTO harvest.settings (key, value) VALUES (%s, %s) ON CONFLICT (key) DO UPDATE "
                             "SET value = (harvest.settings.value::bigint + 1)::text", [ACCOUNTS_VERSION, "1"])
                return self._users(conn), self._setting(conn, COOKIE_KEY), []

        return self._run(update)

    def log(self, account: str, address: str | None, outcome: str) -> None:
        """A failed or throttled login, as logins.log holds it beside an accounts file; never stops a login."""
        def log(conn):
            if _has_table(conn, "harvest.login_log"):
                conn.execute("INSERT INTO harvest.login_log (account, address, outcome, server) "
                             "VALUES (%s, %s, %s, %s)", [account[:200], address, outcome, socket.gethostname()])

        with contextlib.suppress(Exception):  # the console has the line; a log must never stop a login
            self._db.run(log)

    def logins(self, limit: int = 100) -> list[dict]:
        """The newest lines of the login log, newest first."""
        rows = self._run(lambda conn: conn.execute(
            "SELECT at, account, address, outcome, server FROM harvest.login_log ORDER BY seq DESC LIMIT %s",
            [limit]).fetchall())
        return [dict(zip(("at", "account", "address", "outcome", "server"), r, strict=True)) for r in rows]

    def logged_out(self, name: str) -> float:
        """When ``name`` last logged out on any app server of the catalogue (seconds since the epoch; 0 for
        never): a login cookie issued before it is refused by every server, as one server's memory refuses
        it on that server alone. StoreError when it cannot be read (the app then asks for the password)."""
        def read(conn):
            if not _has_table(conn, "harvest.settings"):
                return 0.0
            row = conn.execute("SELECT value FROM harvest.settings WHERE key = %s", [LOGGED_OUT + name]).fetchone()
            return float(row[0]) if row else 0.0

        return self._run(read)

    def log_out(self, name: str, at: float) -> None:
        """Keep ``at`` as ``name``'s last logout (a later one wins: two servers' logouts at once keep the last)."""
        def write(conn):
            conn.execute("INSERT INTO harvest.settings (key, value) VALUES (%s, %s) ON CONFLICT (key) DO UPDATE "
                         "SET value = greatest(harvest.settings.value::float8, EXCLUDED.value::float8)::text",
                         [LOGGED_OUT + name, repr(float(at))])

        self._run(write)

    def _run(self, fn: Callable):
        """``fn(connection)``; a catalogue that cannot be reached or read is a StoreError naming it
        (harvest.accounts turns it into an AccountsError): never "no accounts", which would open the app
        to anyone."""
        import psycopg

        try:
            return self._db.run(fn)
        except psycopg.Error as exc:
            raise StoreError(f"{self.where}: the accounts cannot be read or written "
                             f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None

    def close(self) -> None:
        self._db.close()

    @staticmethod
    def _users(conn) -> dict[str, dict]:
        rows = conn.execute("SELECT name, role, hash, created FROM harvest.accounts ORDER BY name").fetchall()
        return {n: {"role": r, "hash": h, "created": c} for n, r, h, c in rows}

    @staticmethod
    def _setting(conn, key: str) -> str | None:
        row = conn.execute("SELECT value FROM harvest.settings WHERE key = %s", [key]).fetchone()
        return row[0] if row else None


class CatalogueCounts:
    """The login throttle's counts (harvest.login.LoginThrottle) in the catalogue. :meth:`run` is one
    transaction under an advisory lock: a login's check and count are one step for every server at once,
    so parallel guesses through two servers cannot all pass before any fails."""

    clock = staticmethod(time.time)  # seconds since the epoch: the same on every server (and after a restart)

    def __init__(self, url: str):
        self._db = _Connection(url)
        self.where = describe(url)

    def run(self, fn: Callable[[_CountsTx], object]):
        """``fn(counts)`` in one transaction, under the throttle's lock."""
        def run(conn):
            if current_version(conn) < SCHEMA_VERSION:
                ensure_schema(conn, self.where)  # a catalogue from before the throttle's tables
            with conn.transaction():
                conn.execute("SELECT pg_advisory_xact_lock(%s)", [THROTTLE_LOCK])
                return fn(_CountsTx(conn))

        import psycopg

        try:
            return self._db.run(run)
        except psycopg.Error as exc:  # the app says the login cannot be checked now; never lets it through
            raise StoreError(f"the catalogue {self.where}: the login throttle's counts cannot be read or written "
                             f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None

    def close(self) -> None:
        self._db.close()


class _CountsTx:
    """What harvest.login asks of its counts, inside one transaction of :meth:`CatalogueCounts.run`.
    A key is (kind, key): ("account", name) or ("address", ip)."""

    def __init__(self, conn):
        self._conn = conn

    def prune(self, failures_before: float, now: float) -> None:
        """Forget failures older than the window and blocks that ran out (the tables stay small)."""
        self._conn.execute("DELETE FROM harvest.login_failures WHERE at < %s", [failures_before])
        self._conn.execute("DELETE FROM harvest.login_blocks WHERE until < %s", [now])

    def count(self, key: tuple[str, str], since: float) -> int:
        return self._conn.execute("SELECT count(*) FROM harvest.login_failures WHERE kind = %s AND key = %s "
                                  "AND at >= %s", [*_text(key), since]).fetchone()[0]

    def add(self, key: tuple[str, str], at: float) -> None:
        self._conn.execute("INSERT INTO harvest.login_failures (kind, key, at) VALUES (%s, %s, %s)", [*_text(key), at])

    def forget(self, key: tuple[str, str]) -> None:
        self._conn.execute("DELETE FROM harvest.login_failures WHERE kind = %s AND key = %s", _text(key))

    def drop_newest(self, key: tuple[str, str]) -> None:
        self._conn.execute("DELETE FROM harvest.login_failures WHERE seq = (SELECT max(seq) FROM "
                           "harvest.login_failures WHERE kind = %s AND key = %s)", _text(key))

    def blocked_until(self, key: tuple[str, str]) -> float:
        row = self._conn.execute("SELECT until FROM harvest.login_blocks WHERE kind = %s AND key = %s",
                                 _text(key)).fetchone()
        return float(row[0]) if row else 0.0

    def block(self, key: tuple[str, str], until: float) -> None:
        self._conn.execute("INSERT INTO harvest.login_blocks (kind, key, until) VALUES (%s, %s, %s) "
                           "ON CONFLICT (kind, key) DO UPDATE SET until = EXCLUDED.until", [*_text(key), until])


def _has_table(conn, name: str) -> bool:
    return conn.execute("SELECT to_regclass(%s) IS NOT NULL", [name]).fetchone()[0]


def _text(key: tuple[str, str]) -> list[str]:
    """A key as its two texts (an address is text, whatever object the web server handed over)."""
    return [str(key[0]), str(key[1])]
