"""Files a writer is about to create, noted before they exist, so a killed run's leftovers are found
without reading the whole mission.

A recorder or an ingest writes originals and crops first and commits the log that names them after.
Killed in between, it leaves files no record names. Finding those by listing ``originals/`` and
``crops/`` against every record costs the whole mission at each start (100,000 frames, 600,000
crops); instead each writer appends ``[frame_id, [files]]`` lines to ``.writing`` in the mission
folder before it writes them. At the end of a run, and at the start of the next one (after a kill),
the writer (it holds the writer lock) reads only those lines: a noted file its frame's committed
records do not name is removed, then the notes. The cost is that of the run, not of the mission. The
notes are not fsynced: after a power cut an image may be on disk without its note, and stays.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from harvest.atomic import naming

INTENTS_NAME = ".writing"
_FOLDERS = ("originals/", "crops/")


def note_writes(root: Path, frame_id: str, files: Iterable[str]) -> None:
    """Note that ``files`` (relative to the mission folder) of ``frame_id`` are about to be written."""
    path = Path(root) / INTENTS_NAME
    try:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps([frame_id, list(files)]) + "\n")
    except OSError as exc:  # a full disk fails the write, which names no file: name the note
        raise naming(exc, path) from exc


def forget_writes(root: Path) -> None:
    """Everything noted is committed now."""
    (Path(root) / INTENTS_NAME).unlink(missing_ok=True)


def remove_unfinished(store) -> int:
    """Remove the files a killed writer noted and never committed; returns how many. Call it only
    while holding the store's writer lock."""
    path = store.root / INTENTS_NAME
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return 0
    noted: dict[str, set[str]] = {}
    for line in lines:
        try:
            frame_id, files = json.loads(line)
        except (ValueError, TypeError):
            continue  # the last line of a run killed while writing it
        noted.setdefault(str(frame_id), set()).update(str(f) for f in files)
    view = store.view()
    removed = 0
    for frame_id, files in noted.items():
        frame = view.frame(frame_id)
        named = set() if frame is None else {frame.original} | {d.crop for d in view.detections(frame_id)}
        for rel in files - named:
            target = store.root / rel
            if rel.startswith(_FOLDERS) and ".." not in Path(rel).parts and target.is_file():
                target.unlink(missing_ok=True)
                removed += 1
    forget_writes(store.root)
    return removed
