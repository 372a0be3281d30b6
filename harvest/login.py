"""The rules a login form obeys, apart from the form: throttling, the client's address, the log.

* **Throttle.** ``LIMIT`` (5) failed logins within ``WINDOW_S`` (60 s) for one account, or from one
  client address, mean a wait (``wait_s``, 60 s unless the app is told otherwise) before the next try
  is even checked. A right password after the wait works at once. The counts live in the server's
  memory: a restart forgets them, which costs an attacker a restart per five guesses at most.
* **The client's address.** The connection's peer, except behind a reverse proxy the operator named as
  trusted: then the nearest address in ``X-Forwarded-For`` that is not a trusted proxy. A forwarded
  header from anyone else is ignored, since any client can write one.
* **The log.** Every failed or throttled login is one line in ``logins.log`` beside the accounts file
  (mode 0600): when, which account, from where, and why.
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


class LoginThrottle:
    """Failed logins per account and per address; thread-safe (the app serves every session from one)."""

    def __init__(self, *, limit: int = LIMIT, window_s: float = WINDOW_S, wait_s: float = WAIT_S, clock=time.monotonic):
        self.limit, self.window_s, self.wait_s, self._clock = limit, window_s, wait_s, clock
        self._failures: dict[tuple[str, str], deque[float]] = {}
        self._blocked: dict[tuple[str, str], float] = {}
        self._lock = threading.Lock()

    @staticmethod
    def _keys(account: str, address: str | None) -> list[tuple[str, str]]:
        return [("account", account)] + ([("address", address)] if address else [])

    def wait(self, account: str, address: str | None) -> float:
        """Seconds before a login for ``account`` from ``address`` is checked again (0: go ahead)."""
        now = self._clock()
        with self._lock:
            return self._wait(self._keys(account, address), now)

    def _wait(self, keys, now: float) -> float:
        blocked = [self._blocked.get(k, 0.0) - now for k in keys]
        busy = [self.wait_s for k in keys if len(self._recent(k, now)) >= self.limit]  # tries still being checked
        return max(blocked + busy + [0.0])

    def _recent(self, key, now: float) -> deque[float]:
        times = self._failures.setdefault(key, deque())
        while times and now - times[0] > self.window_s:
            times.popleft()
        return times

    def begin(self, account: str, address: str | None) -> float:
        """Before a password is checked: the wait (0: go ahead), and the try counted as a failure until
        :meth:`succeeded` takes it back, so parallel tries cannot all pass the check before any fails."""
        now = self._clock()
        with self._lock:
            keys = self._keys(account, address)
            wait = self._wait(keys, now)
            if wait == 0:
                for key in keys:
                    self._recent(key, now).append(now)
            return wait

    def failed(self, account: str, address: str | None) -> None:
        """The try counted by :meth:`begin` failed: five within the window mean a wait."""
        now = self._clock()
        with self._lock:
            for key in self._keys(account, address):
                times = self._recent(key, now)
                if len(times) >= self.limit:
                    self._blocked[key] = now + self.wait_s
                    times.clear()

    def succeeded(self, account: str, address: str | None = None) -> None:
        """The try counted by :meth:`begin` was right: the account's failures are forgiven, and the
        address's count loses this try."""
        with self._lock:
            self._failures.pop(("account", account), None)
            times = self._failures.get(("address", address)) if address else None
            if times:
                times.pop()


def client_address(peer: str | None, forwarded_for: str | None, trusted: frozenset[str]) -> str | None:
    """The address a login comes from (see the module docstring). ``peer`` None means loopback."""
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


def log_login(accounts_file: Path, account: str, address: str | None, outcome: str) -> None:
    """One line in ``logins.log`` beside the accounts file; a log that cannot be written never stops a
    login (the server's console gets the line too). A name that is no account name is logged as its
    ``repr``, cut short, so it cannot write lines of its own."""
    shown = account if re.fullmatch(r"[a-z0-9][a-z0-9._-]{0,31}", account) else repr(account[:40])
    line = f"{utc_iso()}\t{shown}\t{address or 'loopback'}\t{outcome}\n"
    print(f"harvest login: {line.strip()}", flush=True)
    path = accounts_file.parent / "logins.log"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        with os.fdopen(fd, "a", encoding="utf-8") as fh:
            fh.write(line)
    except OSError:
        pass
