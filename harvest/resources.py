"""Files harvest ships with: the taxonomy, the bundled demo model, the review app.

In the source tree they live in ``labels/``, ``models/`` and ``app/``, where people edit them. The
distribution maps those folders into the package as ``harvest._labels``, ``harvest._models`` and
``harvest._app`` (pyproject.toml), so an installed wheel finds them through importlib.resources,
without the source tree, and an editable install finds the source folders the same way.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

SOURCE_ROOT = Path(__file__).resolve().parent.parent


def in_source_tree() -> bool:
    return (SOURCE_ROOT / "pyproject.toml").is_file() and (SOURCE_ROOT / "harvest").is_dir()


def bundled(kind: str, name: str = "") -> Path:
    """The path of a shipped file (which may not exist yet: ``make model`` writes the demo model
    there): ``kind`` is "labels", "models" or "app"."""
    if in_source_tree():  # a clone, or an editable install of one
        return SOURCE_ROOT / kind / name
    root = files(f"harvest._{kind}")
    return Path(str(root.joinpath(name) if name else root))


def portable_path(path: str | Path) -> str | None:
    """How a model card names a file: repo-relative inside this clone, else nothing (the card keeps the
    file's hash), since an absolute path names the machine that built it and nothing on another."""
    try:
        return Path(path).resolve().relative_to(SOURCE_ROOT).as_posix() if in_source_tree() else None
    except ValueError:
        return None


def user_cache(*parts: str) -> Path:
    """A per-user folder for what an installed harvest writes for itself (Ultralytics settings)."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base.joinpath("harvest", *parts)


DEMO_WEIGHTS = bundled("models", "harvest-demo.pt")
"""The bundled demo model (``make model`` rebuilds it from synthetic scenes)."""
REAL_WEIGHTS = bundled("models", "harvest-sds.pt")
"""The bundled model for real drone footage (``make model-sds``), the default when it is there."""
