"""The rules a login form obeys, apart from the form: throttling, the client's address, the log.

* **Throttle.** ``LIMIT`` (5) failed logins within ``WINDOW_S`` (60 s) for one account, or from one
  client address, mean a wait (``wait_s``, 60 s unless the app is told otherwise) before the next try
  is even checked. A right password after the wait works at once. For a folder workspace the counts
  live in the server's memory: a restart forgets them, which costs an attacker a restart per five
  guesses at most. For a catalogue they live in its tables (harvest.store.pg.accounts), so every app
  server counts the same tries and a restart forgets none.
* **The client's address.** The connection's peer, except behind a reverse proxy the operator named as
  trusted: then the nearest address in ``X-Forwarded-For`` that is not a trusted proxy. A forwarded
  header from anyone else is ignored, since any client can write one.
* **The log.** Every failed or throttled login is one line in ``logins.log`` beside the accounts file
  (mode 0600), or a row of a catalogue's ``harvest.login_log``: when, which account, from where, and why.
"""

from __future__ import annotations

import ipaddress
import os
import re
import threading
import time
from collections import deque
from pathlib import Path

from harvest.clock import utc_iso

LIMIT = 5
WINDOW_S = 60.0
WAIT_S = 60.0


class MemoryCounts:
    """The throttle's counts in this process's memory (a folder workspace's app): a restart forgets them.
    The counts interface, which harvest.store.pg.accounts.CatalogueCounts shares: ``clock`` and
    ``run(fn)``, which calls ``fn(counts)`` under a lock with ``prune``, ``count``, ``add``, ``forget``,
    ``drop_newest``, ``blocked_until`` and ``block`` (a key is ``(kind, value)``)."""

    clock = staticmethod(time.monotonic)

    def __init__(self):
        self._failures: dict[tuple[str, str], deque[float]] = {}
        self._blocked: dict[tuple[str, str], float] = {}
        self._lock = threading.Lock()

    def run(self, fn):
        with self._lock:
            return fn(self)

    def prune(self, failures_before: float, now: float) -> None:
        for key in list(self._failures):
            if not self.count(key, failures_before):
                del self._failures[key]
        self._blocked = {k: t for k, t in self._blocked.items() if t >= now}

    def count(self, key, since: float) -> int:
        times = self._failures.get(key)
        while times and times[0] < since:
            times.popleft()
        return len(times or ())

    def add(self, key, at: float) -> None:
        self._failures.setdefault(key, deque()).append(at)

    def forget(self, key) -> None:
        self._failures.pop(key, None)

    def drop_newest(self, key) -> None:
        if self._failures.get(key):
            self._failures[key].pop()

    def blocked_until(self, key) -> float:
        return self._blocked.get(key, 0.0)

    def block(self, key, until: float) -> None:
        self._blocked[key] = until


class LoginThrottle:
    """Failed logins per account and per address, over counts kept in memory (:class:`MemoryCounts`) or in
    a catalogue, which every app server shares and a restart keeps (harvest.workspace.login_throttle). Each call is one
    step under the counts' lock (thread-safe; in a catalogue, across servers)."""

    def __init__(self, *, limit: int = LIMIT, window_s: float = WINDOW_S, wait_s: float = WAIT_S, clock=None,
                 counts=None):
        self.counts = counts if counts is not None else MemoryCounts()
        self.limit, self.window_s, self.wait_s = limit, window_s, wait_s
        self._clock = clock or self.counts.clock

    @staticmethod
    def _keys(account: str, address: str | None) -> list[tuple[str, str]]:
        return [("account", account)] + ([("address", address)] if address else [])

    def wait(self, account: str, address: str | None) -> float:
        """Seconds before a login for ``account`` from ``address`` is checked again (0: go ahead)."""
        now = self._clock()
        return self.counts.run(lambda c: self._wait(c, self._keys(account, address), now))

    def _wait(self, counts, keys, now: float) -> float:
        blocked = [counts.blocked_until(k) - now for k in keys]
        busy = [self.wait_s for k in keys if counts.count(k, now - self.window_s) >= self.limit]  # being checked
        return max(blocked + busy + [0.0])

    def begin(self, account: str, address: str | None) -> float:
        """Before a password is checked: the wait (0: go ahead), and the try counted as a failure until
        :meth:`succeeded` takes it back, so parallel tries cannot all pass the check before any fails."""
        now = self._clock()

        def begin(counts):
            counts.prune(now - self.window_s, now)
            keys = self._keys(account, address)
            wait = self._wait(counts, keys, now)
            if wait == 0:
                for key in keys:
                    counts.add(key, now)
            return wait

        return self.counts.run(begin)

    def failed(self, account: str, address: str | None) -> None:
        """The try counted by :meth:`begin` failed: five within the window mean a wait."""
        now = self._clock()

        def failed(counts):
            for key in self._keys(account, address):
                if counts.count(key, now - self.window_s) >= self.limit:
                    counts.block(key, now + self.wait_s)
                    counts.forget(key)

        self.counts.run(failed)

    def succeeded(self, account: str, address: str | None = None) -> None:
        """The try counted by :meth:`begin` was right: the account's failures are forgiven, and the
        address's count loses this try."""
        def succeeded(counts):
            counts.forget(("account", account))
            if address:
                counts.drop_newest(("address", address))

        self.counts.run(succeeded)


def client_address(peer: str | None, forwarded_for: str | None, trusted: frozenset[str]) -> str | None:
    """The address a login comes from (see the module docstring). ``peer`` None means loopback."""
    peer = None if peer is None else str(peer)  # text, whatever object the web server handed over
    if peer is None or peer not in trusted or not forwarded_for:
        return peer
    for hop in reversed([h.strip() for h in forwarded_for.split(",") if h.strip()]):
        if hop not in trusted:
            try:
                return str(ipaddress.ip_address(hop))
            except ValueError:
                return peer  # a malformed header: the proxy itself is what we know
    return peer


def trusted_proxies(value: str | None) -> frozenset[str]:
    """The trusted proxies from ``--trusted-proxy`` / ``$HARVEST_TRUSTED_PROXIES`` (comma-separated)."""
    out = set()
    for part in (value or "").split(","):
        if part.strip():
            out.add(str(ipaddress.ip_address(part.strip())))
    return frozenset(out)


def shown_name(account: str) -> str:
    """A name as a log line shows it: an account name as it is, anything else as its ``repr``, cut short,
    so it cannot write lines of its own."""
    return account if re.fullmatch(r"[a-z0-9][a-z0-9._-]{0,31}", account) else repr(account[:40])


def console_line(account: str, address: str | None, outcome: str) -> str:
    line = f"{utc_iso()}\t{shown_name(account)}\t{address or 'loopback'}\t{outcome}"
    print(f"harvest login: {line}", flush=True)
    return line


def append_login_line(path: Path, account: str, address: str | None, outcome: str) -> None:
    """One line in ``path`` (mode 0600); a log that cannot be written never stops a login."""
    line = f"{utc_iso()}\t{shown_name(account)}\t{address or 'loopback'}\t{outcome}\n"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        with os.fdopen(fd, "a", encoding="utf-8") as fh:
            fh.write(line)
    except OSError:
        pass


def log_login(accounts_file: Path, account: str, address: str | None, outcome: str) -> None:
    """One line in ``logins.log`` beside the accounts file, and on the server's console
    (harvest.accounts.Accounts.log_login does this for either storage)."""
    console_line(account, address, outcome)
    append_login_line(Path(accounts_file).parent / "logins.log", account, address, outcome)
