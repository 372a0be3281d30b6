"""Schema version of the mission log and the migrations between versions.

Versions 1 and 2 are one whole ``log.json``. A migration takes such a log (a dict of tables) at
version v and returns it at version v + 1; ``migrate`` runs them in order. Version 3 is the segmented
layout (harvest.store.segments): the store cuts a version-2 log into blocks on open. A log from a
newer harvest is refused rather than guessed at.
"""

from __future__ import annotations

from collections.abc import Callable

SCHEMA_VERSION = 3
WHOLE_LOG_VERSION = 2
"""The last schema of one whole log.json: older logs are brought to it, then cut into blocks."""
TABLES = ("mission", "frames", "detections", "skipped", "events")


def _v1_to_v2(log: dict) -> dict:
    """Version 2 marks frames the model has not seen (``predicted: false``): ground truth ingested
    before version 2 has human boxes and no raw or merged ones, so a later record can add the
    model's boxes. Frames with predictions, or with no boxes at all, count as predicted."""
    predicted, human = set(), set()
    for d in log.get("detections", {}).values():
        (human if d.get("kind") == "human" else predicted).add(d.get("frame_id"))
    for f in log.get("frames", {}).values():
        if "predicted" not in f:
            f["predicted"] = not (f.get("frame_id") in human and f.get("frame_id") not in predicted)
    return log


MIGRATIONS: dict[int, Callable[[dict], dict]] = {1: _v1_to_v2}
"""version -> the step that returns the log at version + 1."""


def schema_version(log: dict) -> int:
    mission = next(iter(log.get("mission", {}).values()), {})
    return int(mission.get("schema_version", 1))


def migrate(log: dict, source: str = "log.json") -> tuple[dict, bool]:
    """Bring a whole log to WHOLE_LOG_VERSION; returns it and whether anything changed. A segmented
    manifest (version 3) is returned as it is; one newer than this harvest is refused."""
    from harvest.store.log_file import StoreError

    version = schema_version(log)
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"{source}: schema version {version} is newer than this harvest understands ({SCHEMA_VERSION}); upgrade harvest"
        )
    if version > WHOLE_LOG_VERSION:
        return log, False
    changed = False
    while version < WHOLE_LOG_VERSION:
        step = MIGRATIONS.get(version)
        if step is None:
            raise StoreError(f"{source}: no migration from schema version {version}")
        log = step(log)
        version += 1
        for doc in log.get("mission", {}).values():
            doc["schema_version"] = version
        changed = True
    for table in TABLES:
        log.setdefault(table, {})
    return log, changed
