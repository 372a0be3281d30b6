"""Schema version of the mission log and the migrations between versions.

A migration takes the whole log (a dict of tables) at version v and returns it at version v + 1.
``migrate`` runs them in order on open; a log from a newer harvest is refused rather than guessed at.
"""

from __future__ import annotations

from collections.abc import Callable

SCHEMA_VERSION = 1
TABLES = ("mission", "frames", "detections", "skipped", "events")

MIGRATIONS: dict[int, Callable[[dict], dict]] = {
    # 1: lambda log: ...  -> returns the log at version 2
}


def schema_version(log: dict) -> int:
    mission = next(iter(log.get("mission", {}).values()), {})
    return int(mission.get("schema_version", 1))


def migrate(log: dict, source: str = "log.json") -> tuple[dict, bool]:
    """Bring ``log`` to SCHEMA_VERSION; returns it and whether anything changed."""
    from harvest.store.log_file import StoreError

    version = schema_version(log)
    if version > SCHEMA_VERSION:
        raise StoreError(
            f"{source}: schema version {version} is newer than this harvest understands ({SCHEMA_VERSION}); upgrade harvest"
        )
    changed = False
    while version < SCHEMA_VERSION:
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
