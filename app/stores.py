"""The workspace the app serves and its missions' stores, one per mission for the whole server.

Its own module because both app/common.py (every page) and app/auth.py (a logout lets go of the
user's claims in every mission) need it, and common.py asks auth.py who the user is: kept in
common.py, auth.py imported common.py back, an import circle (tests/test_layers.py checks app/ too).
It imports harvest only, never another module of app/.

The workspace is ``$HARVEST_WORKSPACE`` (``harvest app`` sets it): a folder, or a catalogue's
``postgresql://`` URL; either opens through harvest.workspace, as the CLI's and the notebook's do.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from harvest.workspace import describe_workspace, local_dir, open_mission, workspace_location
from harvest.workspace import mission_names as _names


def workspace() -> str | Path:
    """The folder (a Path) or the catalogue's URL (text)."""
    return workspace_location(os.environ.get("HARVEST_WORKSPACE"))


def shown_workspace() -> str:
    """The workspace as a page may show it (a catalogue's URL never with a password)."""
    return describe_workspace(workspace())


def local_folder() -> Path:
    """Where exports, evaluations and models of this workspace's missions are (harvest.workspace.local_dir)."""
    return local_dir(workspace())


_STORES: dict[tuple[str, str], object] = {}
_STORES_LOCK = threading.Lock()


def store(name: str):
    """One store per mission for the whole server (a MissionStore caches the parsed log per file state; a
    catalogue's PgMission its digests per version). A module's state, not st.cache_resource: the pages'
    script runs import this module once, and so does the server's warm-up (app/warmup.py), before
    Streamlit has a runtime."""
    key = (str(workspace()), name)
    with _STORES_LOCK:
        if key not in _STORES:
            _STORES[key] = open_mission(workspace(), name)
        return _STORES[key]


def mission_names() -> list[str]:
    return _names(workspace())
