"""Where missions and exports live: ``--workspace DIR``, else ``$HARVEST_WORKSPACE``, else ``datasets/``.

A mission is ``<workspace>/missions/<name>/``. Names are single path components of letters, digits,
``.``, ``_`` and ``-``, so a name can never point outside the workspace.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from harvest.store import MissionStore, StoreError

DEFAULT_WORKSPACE = Path("datasets")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


def workspace_dir(value: str | Path | None = None) -> Path:
    if value:
        return Path(value)
    env = os.environ.get("HARVEST_WORKSPACE")
    return Path(env) if env else DEFAULT_WORKSPACE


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
