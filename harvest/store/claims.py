"""Claims: which reviewer is working on which frame, so that two reviewers never review one frame twice.

A reviewer's queue hands out a frame by claiming it for them: a lease of ``LEASE_S`` (5 minutes),
renewed while they work on it. Another reviewer's queue leaves claimed frames out; a claim that was
not renewed in time has expired, and its frame is back in everyone's queue. One claim per reviewer:
taking a new frame lets go of the last one.

Where they live is the store's backend's, and the rule (which frame, when a claim is kept as it is)
is this module's, once for both:

* a mission folder: ``claims.json``, written atomically under the mission log's lock, so two app
  processes over one workspace share them and a restart loses none. A claims file that cannot be read
  is a StoreError naming it, never "no claims";
* a catalogue mission (harvest.store.pg.PgMission): the table ``harvest.claims``, changed in one
  transaction under an advisory lock of the mission (harvest.store.pg.claims), so processes on many
  app servers asking at once never get one frame. Such a store has a ``claim_table``
  (:class:`ClaimTable`); a folder has none.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from typing import Protocol

from harvest.atomic import atomic_write_text
from harvest.store.log_file import StoreError
from harvest.store.mission import MissionStore

LEASE_S = 300.0
CLAIMS_FILE = "claims.json"


@dataclass(frozen=True)
class Claim:
    frame_id: str
    user: str
    until: float  # time.time() when the lease runs out

    def live(self, now: float) -> bool:
        return self.until > now


class ClaimTable(Protocol):
    """Claims kept by a store's backend other than a folder's (the catalogue's)."""

    def read(self) -> dict[str, Claim]:
        """Every claim as stored, expired ones too, read without a lock."""

    def changing(self, now: float) -> AbstractContextManager[dict[str, Claim]]:
        """The live claims under the backend's lock, as a dict to change; stored as changed on exit
        (nothing written when unchanged, nothing at all on an exception)."""


def _table(store) -> ClaimTable | None:
    return getattr(store, "claim_table", None)


def read_claims(store: MissionStore, now: float | None = None) -> dict[str, Claim]:
    """The live claims of a mission, frame id -> Claim (expired ones are left out)."""
    now = time.time() if now is None else now
    table = _table(store)
    if table is not None:
        return {fid: c for fid, c in table.read().items() if c.live(now)}
    path = store.root / CLAIMS_FILE
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        claims = {fid: Claim(fid, str(c["user"]), float(c["until"])) for fid, c in data["claims"].items()}
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise StoreError(f"{path}: the claims file cannot be read ({type(exc).__name__}: {exc}); "
                         "remove it to release every claim") from None
    return {fid: c for fid, c in claims.items() if c.live(now)}


def held_by_others(claims: dict[str, Claim], user: str) -> set[str]:
    """The frames someone other than ``user`` is working on: their queues leave them out."""
    return {fid for fid, c in claims.items() if c.user != user}


def claim_first(store: MissionStore, user: str, candidates: Iterable[str], *, lease_s: float = LEASE_S,
                now: float | None = None, status: str | None = None) -> str | None:
    """Claim, for ``user``, the first of ``candidates`` (frame ids, in queue order) that nobody else
    holds, letting go of the user's other claims; None when every candidate is held by others.

    Read and written under the mission's lock, so two reviewers asking at once get different frames. A
    claim the user already holds with more than half its lease left is kept as it is, with no write.
    ``status``: the queue's (pending), so a candidate that left it since the queue was read is passed
    over: another reviewer may have accepted it and let go of its claim between this reviewer's read of
    the queue and of the claims (3 reviewers on one mission folder, bench/catalog.py, met that twice in
    60 actions). Checked under the claims' lock on the latest state: a reviewer commits an accept before
    its next claim lets go of the frame, so a claim made after that sees the accept."""
    candidates = list(candidates)
    now = time.time() if now is None else now
    current = read_claims(store, now)  # unlocked read: most reruns renew nothing
    mine = [fid for fid, c in current.items() if c.user == user]
    first_free = next((f for f in candidates if f not in held_by_others(current, user)), None)
    if first_free is not None and mine == [first_free] and current[first_free].until - now > lease_s / 2:
        return first_free
    with _changing(store, now) as claims:
        others = held_by_others(claims, user)
        still = _of_status(store, status)
        chosen = next((f for f in candidates if f not in others and still(f)), None)
        _let_go(claims, user)
        if chosen is not None:
            claims[chosen] = Claim(chosen, user, now + lease_s)
    return chosen


def _of_status(store: MissionStore, status: str | None):
    """Whether a frame is still of ``status`` in the latest committed state (every frame, for None)."""
    if status is None:
        return lambda frame_id: True
    view = store.view()
    return lambda frame_id: (frame := view.frame(frame_id)) is not None and frame.status == status


def release(store: MissionStore, user: str) -> None:
    """Let go of every claim ``user`` holds (logging out, or a frame done)."""
    with _changing(store, time.time()) as claims:
        _let_go(claims, user)


def _let_go(claims: dict[str, Claim], user: str) -> None:
    for fid in [fid for fid, c in claims.items() if c.user == user]:
        del claims[fid]


@contextmanager
def _changing(store: MissionStore, now: float) -> Iterator[dict[str, Claim]]:
    """The live claims under the store's lock, to change in place; written when changed."""
    table = _table(store)
    if table is not None:
        with table.changing(now) as claims:
            yield claims
        return
    with store.locked():
        claims = read_claims(store, now)
        kept = dict(claims)
        yield kept
        if kept != claims:
            _write(store, kept)


def _write(store: MissionStore, claims: dict[str, Claim]) -> None:
    doc = {"claims": {fid: {"user": c.user, "until": c.until} for fid, c in sorted(claims.items())}}
    atomic_write_text(store.root / CLAIMS_FILE, json.dumps(doc, indent=1) + "\n")
