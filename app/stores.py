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

import streamlit as st

from harvest.store import MissionStore
from harvest.workspace import list_missions, mission_dir, workspace_dir


def workspace() -> Path:
    return workspace_dir(os.environ.get("HARVEST_WORKSPACE"))


@st.cache_resource
def _stores() -> tuple[dict, threading.Lock]:
    return {}, threading.Lock()


def store(name: str) -> MissionStore:
    """One MissionStore per mission for the whole server (it caches the parsed log per file state)."""
    cache, lock = _stores()
    path = mission_dir(workspace(), name)
    with lock:
        if path not in cache:
            cache[path] = MissionStore.open(path)
        return cache[path]


def mission_names() -> list[str]:
    return [s.root.name for s in list_missions(workspace())]
