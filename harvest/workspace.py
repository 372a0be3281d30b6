"""Where missions and exports live: ``--workspace DIR``, else ``$HARVEST_WORKSPACE``, else ``datasets/``.

A mission is ``<workspace>/missions/<name>/``. Names are single path components of letters, digits,
``.``, ``_`` and ``-``, so a name can never point outside the workspace.

A workspace may also be a catalogue, a ``postgresql://`` URL (harvest.store.pg): :func:`open_mission`
opens a mission of either. A catalogue's mission names are data, not paths, so any text is one.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from harvest.store import MissionStore, StoreError
from harvest.store.pg.url import describe, is_catalogue_url

DEFAULT_WORKSPACE = Path("datasets")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


def workspace_location(value: str | Path | None = None) -> str | Path:
    """The workspace as given (a folder, or a catalogue's URL, kept as text: a Path would fold its ``//``)."""
    if value:
        return value if is_catalogue_url(value) else Path(value)
    env = os.environ.get("HARVEST_WORKSPACE")
    if env:
        return env if is_catalogue_url(env) else Path(env)
    return DEFAULT_WORKSPACE


def workspace_dir(value: str | Path | None = None) -> Path:
    """A folder workspace; a catalogue URL is refused here, by the commands that read folders only so far."""
    location = workspace_location(value)
    if not isinstance(location, Path):
        raise StoreError(f"{describe(location)} is a catalogue: this command reads a workspace folder; a catalogue's "
                         "missions open with harvest.workspace.open_mission, and `harvest sync` fills it")
    return location


def open_mission(workspace: str | Path | None, name: str):
    """The mission ``name`` of a workspace: of a folder (a ``MissionStore``: ``<workspace>/missions/<name>``)
    or of a catalogue URL (a ``harvest.store.pg.PgMission``, reviewed as a folder is). StoreError when there is none."""
    location = workspace_location(workspace)
    if isinstance(location, Path):
        return MissionStore.open(mission_dir(location, name))
    from harvest.store.pg import open_catalogue_mission

    return open_catalogue_mission(location, name)


def models_dir() -> Path:
    """Where ``harvest train`` puts weights by default: models/ of the clone (beside the bundled
    ones), else ./models of an installed harvest."""
    from harvest.resources import bundled, in_source_tree

    return bundled("models") if in_source_tree() else Path("models")


def check_mission_name(name: str) -> str:
    if not _NAME.match(name or "") or name in (".", ".."):
        raise StoreError(
            f"mission name {name!r} is not allowed: use letters, digits, '.', '_' and '-' (no paths)"
        )
    return name


def mission_dir(workspace: Path, name: str) -> Path:
    return workspace / "missions" / check_mission_name(name)


def export_dir(workspace: Path, name: str) -> Path:
    """``<workspace>/exports/<name>``: a name is one path component (as a mission's), so an export asked
    for from the app can never replace a folder outside the exports."""
    return Path(workspace) / "exports" / check_mission_name(name)


def list_missions(workspace: Path) -> list[MissionStore]:
    root = workspace / "missions"
    if not root.is_dir():
        return []
    return [MissionStore(p) for p in sorted(root.iterdir()) if (p / MissionStore.LOG_NAME).is_file()]


GENERIC_FOLDERS = {"images", "image", "frames", "imgs", "img", "photos", "jpg", "val", "train", "test"}


def default_mission_name(source: str) -> str:
    """A mission name from a source: the folder's (skipping generic ones like images/), the video's stem."""
    if source.isdigit():
        return f"camera{source}"
    parts = [p for p in Path(source.split("*")[0]).resolve().parts if p not in ("/", "")]
    path = Path(source)
    if path.is_file():
        parts = [*parts[:-1], path.stem]
    picked = [p for p in parts if p.lower() not in GENERIC_FOLDERS][-1:] or parts[-1:] or ["mission"]
    name = re.sub(r"[^A-Za-z0-9._-]+", "-", picked[0]).strip("-.") or "mission"
    return check_mission_name(name[:64])
