"""The workspace the app serves and its missions' stores, one per mission for the whole server.

Its own module because both app/common.py (every page) and app/auth.py (a logout lets go of the
user's claims in every mission) need it, and common.py asks auth.py who the user is: kept in
common.py, auth.py imported common.py back, an import circle (tests/test_layers.py checks app/ too).
It imports harvest only, never another module of app/.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from harvest.store import MissionStore
from harvest.workspace import list_missions, mission_dir, workspace_dir


def workspace() -> Path:
    return workspace_dir(os.environ.get("HARVEST_WORKSPACE"))


_STORES: dict[Path, MissionStore] = {}
_STORES_LOCK = threading.Lock()


def store(name: str) -> MissionStore:
    """One MissionStore per mission for the whole server (it caches the parsed log per file state).
    A module's state, not st.cache_resource: the pages' script runs import this module once, and so
    does the server's warm-up (app/warmup.py), before Streamlit has a runtime."""
    path = mission_dir(workspace(), name)
    with _STORES_LOCK:
        if path not in _STORES:
            _STORES[path] = MissionStore.open(path)
        return _STORES[path]


def mission_names() -> list[str]:
    return [s.root.name for s in list_missions(workspace())]
