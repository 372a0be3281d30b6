"""The only module that imports Ultralytics, and it never lets it reach the network.

Ultralytics reads its settings at import time and will try to download fonts, weights and
packages on demand. On the drone and in CI there is no internet, so before the first import we set
``YOLO_OFFLINE=true`` and ``YOLO_AUTOINSTALL=false``, point ``YOLO_CONFIG_DIR`` at a project-local
folder, and turn settings sync off. Weights are only ever passed as local paths.
"""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG_DIR = PROJECT_ROOT / ".yolo"


def configure_offline(config_dir: str | Path | None = None) -> Path:
    """Set the environment Ultralytics reads at import; returns the config folder it will use."""
    folder = Path(config_dir or os.environ.get("YOLO_CONFIG_DIR") or DEFAULT_CONFIG_DIR)
    folder.mkdir(parents=True, exist_ok=True)
    os.environ["YOLO_CONFIG_DIR"] = str(folder)
    os.environ["YOLO_OFFLINE"] = "true"
    os.environ["YOLO_AUTOINSTALL"] = "false"
    os.environ.setdefault("YOLO_VERBOSE", "false")
    return folder


def import_ultralytics():
    """Import and return the ``ultralytics`` module with offline settings and sync off."""
    configure_offline()
    import ultralytics
    from ultralytics.utils import SETTINGS

    if SETTINGS.get("sync", False):
        SETTINGS.update({"sync": False})
    return ultralytics
