"""``harvest sync``: a mission folder into the catalogue (harvest.store.pg.sync), and the parser of it.

Kept apart from harvest.cli.main, as the queue's and the team's commands are."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from harvest.cli.common import EXIT_BAD_INPUT, EXIT_OK

CATALOGUE_ENV = "HARVEST_CATALOGUE"


def add_sync_parser(sub, workspace_option, positive) -> None:
    from harvest.store.pg import BATCH

    sync = sub.add_parser(
        "sync",
        help="push a mission folder into the catalogue (PostgreSQL): frames, detections, reviews, originals",
        description="Push MISSION_DIR (or --mission M of the workspace) into the catalogue at --to: its frames, "
        "detections and review events, and the originals of its frames (copied to the catalogue's file store, "
        "checked by sha256). The first sync into an empty database creates harvest's tables; the first one also "
        "needs --files DIR, which the catalogue then remembers. Running it again sends only what is new (an "
        "unchanged mission: nothing, in a few queries), and a run that was killed goes on where it stopped. A review "
        "made here that conflicts with one the catalogue took from another station is reported with both names; "
        "the catalogue keeps its own, and this one is kept beside it. Exit 0 when done (conflicts included), 2 "
        "when something could not be sent or the catalogue refused.",
        epilog="Example: harvest sync datasets/missions/flight1 --to 'postgresql://harvest@db.example/harvest"
        "?sslmode=verify-full' --files /mnt/harvest-files   (the password: ~/.pgpass or PGPASSWORD, never the URL)",
    )
    sync.add_argument("mission_dir", nargs="?", metavar="MISSION_DIR", help="the mission folder (with log.json)")
    sync.add_argument("--mission", help="a mission of the workspace instead of a folder")
    sync.add_argument("--to", metavar="URL", help=f"the catalogue: a libpq URI, postgresql://USER@HOST/DB or "
                      f"postgresql://USER@/DB?host=/socket/dir&port=N; sslmode and the rest pass through (default: "
                      f"${CATALOGUE_ENV}); a URL with a password is refused: ps shows arguments")
    sync.add_argument("--files", metavar="DIR", help="the catalogue's file store for originals, on the first sync (a "
                      "path every station and app server reaches); later syncs use the one it remembers")
    sync.add_argument("--batch", type=positive, default=BATCH,
                      help="frames per transaction: a kill loses at most one batch, redone next time (default: %(default)s)")
    sync.add_argument("--json", action="store_true", help="the report as JSON (counts, conflicts, problems)")
    sync.add_argument("--quiet", action="store_true", help="no progress lines")
    workspace_option(sync)
    sync.set_defaults(command_name="sync")


def catalogue_url(value: str | None, option: str) -> str | None:
    """A catalogue URL from the command line (refused with a password in it: ps shows arguments), else
    from the environment, where a password is no one else's to read."""
    from harvest.store.pg import refuse_password_in_argv

    if value:
        refuse_password_in_argv(value, option)
        return value
    return os.environ.get(CATALOGUE_ENV) or None


def cmd_sync(args) -> int:
    from dataclasses import asdict

    from harvest.store import MissionStore, StoreError
    from harvest.store.pg import sync_mission
    from harvest.workspace import mission_dir, workspace_dir

    try:
        url = catalogue_url(args.to, "--to")
        if url is None:
            raise StoreError(f"which catalogue? add --to postgresql://USER@HOST/DB (or set ${CATALOGUE_ENV})")
        if bool(args.mission_dir) == bool(args.mission):
            raise StoreError("name the mission once: a MISSION_DIR, or --mission M of the workspace")
        root = Path(args.mission_dir) if args.mission_dir else mission_dir(workspace_dir(args.workspace), args.mission)
        store = MissionStore.open(root)

        def progress(done: int, total: int) -> None:
            print(f"sync: {done}/{total} frames taken", file=sys.stderr, flush=True)

        report = sync_mission(store, url, files=args.files, batch=args.batch,
                              progress=None if args.quiet else progress)
    except StoreError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for conflict in report.conflicts:
        print(f"conflict: {conflict.line()}", file=sys.stderr)
    for problem in report.problems:
        print(f"error: {problem}", file=sys.stderr)
    if args.json:
        print(json.dumps({**asdict(report), "sent": report.sent}, indent=2))
    else:
        print(report.line())
        if report.open_conflicts:
            print(f"note: {report.open_conflicts} reviews from this folder wait beside the catalogue's as conflicts "
                  "(harvest.conflicts; PgMissionView.conflicts())")
    return EXIT_BAD_INPUT if report.problems else EXIT_OK
