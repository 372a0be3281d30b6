"""Reading and writing log.json: atomic replace, one backup, numpy-safe strict JSON.

Why not TinyDB's JSONStorage: it truncates and rewrites the file in place, so a crash mid-write
leaves half a file, and it cannot encode numpy scalars. Here the new content goes to a temporary
file that is fsynced and renamed over the old one; the old one stays reachable as ``log.json.bak``
(a hard link, so keeping it copies nothing).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from harvest.atomic import atomic_write_bytes


class StoreError(RuntimeError):
    """The mission log cannot be read or written; the message names the file and the reason."""


def _default(value: Any):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store a {type(value).__name__} in the mission log: {value!r}")


def encode(data: dict) -> bytes:
    """Strict JSON (no NaN/inf), numpy scalars as plain numbers."""
    try:
        return json.dumps(data, default=_default, allow_nan=False, separators=(",", ":")).encode("utf-8")
    except ValueError as exc:
        raise StoreError(f"refusing to store a non-finite number: {exc}") from None


def parse(raw: bytes):
    """Parse a log file's bytes (orjson: strict JSON, as :func:`encode` writes it; its errors are
    json.JSONDecodeError, invalid UTF-8 among them)."""
    return orjson.loads(raw)


def read_log(path: Path) -> dict:
    """The parsed log; StoreError naming the file when it is missing, empty or not a JSON object."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise StoreError(f"{path}: no mission log here") from None
    except OSError as exc:
        raise StoreError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not raw.strip():
        raise StoreError(f"{path}: the mission log is empty")
    try:
        data = parse(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise StoreError(f"{path}: the mission log is not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise StoreError(f"{path}: the mission log must be a JSON object of tables")
    for name, table in data.items():
        if not isinstance(table, dict):
            raise StoreError(f"{path}: table {name!r} is not an object of records")
    return data


def write_log(path: Path, data: dict) -> None:
    """Replace the log atomically, keeping the previous version as ``<name>.bak``."""
    payload = encode(data)
    if path.exists():
        bak = path.with_name(path.name + ".bak")
        tmp_link = path.with_name(f".{path.name}.bak.tmp")
        tmp_link.unlink(missing_ok=True)
        try:
            os.link(path, tmp_link)
            os.replace(tmp_link, bak)
        except OSError:  # no hard links on this file system: copy instead
            atomic_write_bytes(bak, path.read_bytes())
    atomic_write_bytes(path, payload)


def file_stamp(path: Path) -> tuple[int, int, int] | None:
    """What changes when the file is replaced: inode, size, mtime (None when it does not exist)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns)
