"""The log files of one mission as one process sees them: a cache of parsed files, the frame index,
and which superseded files may go.

A file under ``log/`` is never changed once written: a commit writes a new name (the commit number is
in it, and it only grows, past any file already in the folder). So a parsed file can be cached by
name for as long as the mission is the same one. A mission folder that is deleted and recorded
again starts over at small numbers; the manifest's ``id`` (new at each create or migration) tells
the two apart, and the cache is emptied when it changes.

Superseded files are not removed at once: a reader may hold an older manifest and not have read its
blocks yet (an export reads the whole mission; the recorder supersedes the newest block at every
commit). The manifest lists them as ``retired`` with the time, and a commit removes those retired more
than ``GRACE_S`` ago, and anything no manifest ever named (a killed commit's files and temp files).
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

from harvest.store.log_file import StoreError, parse
from harvest.store.segments import LOG_DIR, Block, Digest, Journal

GRACE_S = 300.0
"""Seconds a superseded block file stays for readers of an older state (and for ``log.json.bak``)."""


def table_docs(table: dict) -> list[dict]:
    return [table[k] for k in sorted(table, key=int)]


class LogFiles:
    """Parsed log files by name, shared by every view and transaction of one store (thread-safe: the
    app serves several sessions from one store)."""

    def __init__(self, root: Path):
        self.root = root
        self._lock = threading.RLock()
        self._parsed: dict[str, Any] = {}
        self._index: dict[str, int] = {}
        self._indexed: dict[int, str] = {}
        self._log_id: object = object()  # matches no manifest yet

    def bind(self, log_id) -> None:
        """The manifest's mission id: a different one (the folder was recorded anew) empties the cache."""
        with self._lock:
            if log_id != self._log_id:
                self._parsed.clear()
                self._index.clear()
                self._indexed.clear()
                self._log_id = log_id

    def _load(self, name: str, make):
        with self._lock:
            found = self._parsed.get(name)
            if found is not None:
                return found
        path = self.root / name
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise StoreError(f"{path}: missing (superseded more than {GRACE_S:g} s ago, or never copied; "
                             "take a new view, or copy the whole mission folder)") from None
        try:
            parsed = make(parse(raw))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise StoreError(f"{path}: not valid JSON ({exc})") from None
        except (KeyError, TypeError, AttributeError, ValueError) as exc:
            raise StoreError(f"{path}: not a harvest log block ({type(exc).__name__}: {exc})") from None
        with self._lock:
            return self._parsed.setdefault(name, parsed)

    def block(self, name: str) -> Block:
        return self._load(name, Block)

    def digest(self, name: str) -> Digest:
        return self._load(name, lambda data: Digest(table_docs(data["digest"])))

    def journal(self, name: str) -> Journal:
        return self._load(name, Journal)

    def locate(self, segments: list[dict]) -> dict[str, int]:
        """frame_id -> block number over all of ``segments``: one index for the process, brought up
        to date from the digests that changed since it was last asked (frames never leave a block,
        so an index that is ahead of an older view still points to the right block)."""
        stale = [s for s in segments if self._indexed.get(s["number"]) != s["digest"]]
        digests = [(s["number"], s["digest"], self.digest(s["digest"])) for s in stale]
        with self._lock:
            for n, name, digest in digests:
                for frame_id in digest.by_frame:
                    self._index[frame_id] = n
                self._indexed[n] = name
            return self._index

    def put(self, name: str, parsed) -> None:
        with self._lock:
            self._parsed[name] = parsed

    def keep_only(self, names: set[str]) -> None:
        with self._lock:
            for name in [n for n in self._parsed if n not in names]:
                del self._parsed[name]


def named_files(manifest: dict) -> set[str]:
    out = set()
    for seg in manifest.get("segments", {}).values():
        out.update((seg["file"], seg["digest"]))
    out.update(j["file"] for j in manifest.get("journal", {}).values())
    return out


def log_names(root: Path) -> list[str]:
    """The names in the mission's log/ folder (empty when there is none): a commit lists it once, for
    :func:`highest_commit` before it writes and :func:`collect` after."""
    folder = root / LOG_DIR
    return [e.name for e in os.scandir(folder) if e.is_file()] if folder.is_dir() else []


def highest_commit(names: list[str]) -> int:
    """The highest commit number in ``names`` (of log/; 0 when there is none)."""
    numbers = [int(parts[1]) for parts in (name.split(".") for name in names) if len(parts) == 3 and parts[1].isdigit()]
    return max(numbers, default=0)


def retire(before: dict, after: dict, retired: list[dict], now: float | None = None) -> tuple[list[dict], set[str]]:
    """The retired list for the manifest ``after`` replaces ``before``, and the names still kept."""
    now = time.time() if now is None else now
    named = named_files(after)
    fresh = [{"file": f, "at": now} for f in sorted(named_files(before) - named)]
    kept = [r for r in retired if now - float(r.get("at", 0)) < GRACE_S and r.get("file") not in named]
    out = kept + fresh
    return out, named | {r["file"] for r in out}


def collect(root: Path, keep: set[str], names: list[str]) -> int:
    """Remove from log/ the ``names`` (listed before the commit) not in ``keep``: files retired long
    enough, a killed commit's files and temp files (called under the lock, after the commit, so no
    writer is busy; what the commit wrote is in ``keep``). Returns how many."""
    removed = 0
    for name in names:
        if f"{LOG_DIR}/{name}" not in keep:
            (root / LOG_DIR / name).unlink(missing_ok=True)
            removed += 1
    return removed
