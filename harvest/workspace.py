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


def open_accounts(workspace: str | Path | None = None, accounts_file: str | Path | None = None):
    """The accounts of a workspace (harvest.accounts.Accounts), the one way the CLI, the app and the notebook
    find them: a folder's file (``accounts_file``, else ``$HARVEST_ACCOUNTS``, else ``<workspace>/accounts.json``),
    or a catalogue's tables (harvest.store.pg.accounts), which every app server of the catalogue shares. A
    catalogue keeps its own accounts, so a file named beside one is refused rather than quietly preferred."""
    from harvest.accounts import Accounts, AccountsError, FileStorage, accounts_path

    location = workspace_location(workspace)
    if isinstance(location, Path):
        return Accounts(FileStorage(Path(accounts_file) if accounts_file else accounts_path(location)))
    named = accounts_file or os.environ.get("HARVEST_ACCOUNTS")
    if named:
        raise AccountsError(f"the workspace is a catalogue, which keeps its own accounts: leave out the accounts "
                            f"file {named} (--accounts, $HARVEST_ACCOUNTS)")
    from harvest.store.pg import _need_psycopg
    from harvest.store.pg.accounts import CatalogueAccounts

    _need_psycopg()
    return Accounts(CatalogueAccounts(location))


def login_throttle(workspace: str | Path | None = None, *, wait_s: float | None = None):
    """The app's login throttle (harvest.login.LoginThrottle) for a workspace: counts in memory for a folder;
    in the catalogue for a ``postgresql://`` workspace, so every app server of it counts the same tries and a
    restart forgets none."""
    from harvest import clock
    from harvest.login import WAIT_S, LoginThrottle

    wait_s = WAIT_S if wait_s is None else wait_s
    location = workspace_location(workspace)
    if isinstance(location, Path):  # harvest.clock: the system's, which a test may move on
        return LoginThrottle(wait_s=wait_s, clock=clock.monotonic)
    from harvest.store.pg import _need_psycopg
    from harvest.store.pg.accounts import CatalogueCounts

    _need_psycopg()
    return LoginThrottle(wait_s=wait_s, counts=CatalogueCounts(location), clock=clock.now)  # epoch: every server's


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


def export_dir(workspace: str | Path | None, name: str) -> Path:
    """``<workspace>/exports/<name>`` (a catalogue's: :func:`output_dir`): a name is one path component
    (as a mission's), so an export asked for from the app can never replace a folder outside the exports."""
    return output_dir(workspace, "exports", name)


def list_missions(workspace: str | Path | None = None) -> list:
    """Every mission of a workspace, by name: a folder's ``MissionStore`` s, or a catalogue's ``PgMission`` s
    (read-only; one connection for all)."""
    location = workspace_location(workspace)
    if not isinstance(location, Path):
        from harvest.store.pg import catalogue_missions

        return catalogue_missions(location)
    root = location / "missions"
    if not root.is_dir():
        return []
    return [MissionStore(p) for p in sorted(root.iterdir()) if (p / MissionStore.LOG_NAME).is_file()]


def mission_name(store) -> str:
    """The name a mission is opened by (:func:`open_mission`): its folder's name, or its catalogue name."""
    return store.name


def local_dir(workspace: str | Path | None = None) -> Path:
    """The folder of what is made of a workspace's missions here (exports/, evaluations/, models/): the
    workspace folder itself; for a catalogue, which holds no such files, the current folder, or
    ``$HARVEST_OUTPUT`` (``harvest app`` sets it to the folder it was started in)."""
    location = workspace_location(workspace)
    return location if isinstance(location, Path) else Path(os.environ.get("HARVEST_OUTPUT") or ".")


def output_dir(workspace: str | Path | None, kind: str, name: str | None = None) -> Path:
    """Where a command writes what it makes of missions when not told (``kind``: exports, evaluations):
    ``<local_dir>/<kind>/<name>``; no ``name``: the folder of them all."""
    base = local_dir(workspace) / kind
    return base if name is None else base / check_mission_name(name)


def mission_names(workspace: str | Path | None = None) -> list[str]:
    """The names :func:`open_mission` opens, sorted (a catalogue: one query, its connection closed again)."""
    location = workspace_location(workspace)
    if isinstance(location, Path):
        return [s.root.name for s in list_missions(location)]
    from harvest.store.pg import catalogue_names

    return catalogue_names(location)


def adding_missions(workspace: str | Path | None = None) -> str:
    """How missions get into a workspace, for a message that finds none: a folder's are recorded into it
    (``harvest demo``, ``harvest record``); a catalogue's come from mission folders by ``harvest sync`` (a
    recording writes a folder, never the catalogue)."""
    if isinstance(workspace_location(workspace), Path):
        return "`harvest demo` records a demo mission; `harvest record FRAMES` records yours"
    return "`harvest sync MISSION_DIR --to URL --files DIR` brings in a mission folder that was recorded"


def describe_workspace(workspace: str | Path | None = None) -> str:
    """The workspace as a message may show it: a folder resolved, a catalogue's URL without its password."""
    location = workspace_location(workspace)
    return str(location.resolve()) if isinstance(location, Path) else describe(location)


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
