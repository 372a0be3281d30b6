"""``harvest queue``: the learned review order of a mission (harvest.review.queue), printed; ``harvest
tracks``: its tracks (harvest.review.tracks)."""

from __future__ import annotations

import json
import sys

from harvest.cli.common import EXIT_BAD_INPUT, EXIT_OK, taxonomy_of, workspace_of


def _mission(args):
    """(workspace, the mission): of a folder or of a catalogue (harvest.workspace.open_mission)."""
    from pathlib import Path

    from harvest.store import MissionStore, StoreError
    from harvest.workspace import mission_dir, open_mission

    ws = workspace_of(args)
    if isinstance(ws, Path) and not (mission_dir(ws, args.mission) / MissionStore.LOG_NAME).is_file():
        raise StoreError(f"no mission {args.mission!r} in {ws.resolve()} (harvest missions lists them)")
    return ws, open_mission(ws, args.mission)


def cmd_queue(args) -> int:
    from harvest.review import review_queue
    from harvest.store import StoreError
    from harvest.workspace import list_missions, mission_name

    taxonomy = taxonomy_of(args)
    if args.cls is not None and taxonomy.lookup(args.cls) is None:
        print(f"error: no class {args.cls!r} in the taxonomy ({', '.join(taxonomy.names)})", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        ws, store = _mission(args)
        others = [s for s in list_missions(ws) if mission_name(s) != args.mission]
        items = review_queue(store, taxonomy, others=others, user=args.user, budget=args.budget,
                             cls=None if args.cls is None else taxonomy.name(taxonomy.lookup(args.cls)))
    except (StoreError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps([q.as_json() for q in items], indent=2))
        return EXIT_OK
    if not items:
        print(f"nothing to review in {args.mission}")
        return EXIT_OK
    width = min(48, max(6, *(len(q.where) for q in items)))
    print(f"{'#':>4}  {'source':<{width}}  {'frame':<12}{'expected':>9}  why")
    for k, q in enumerate(items, 1):
        exp = "-" if q.expected_corrections is None else f"{q.expected_corrections:.1f}"
        source = q.where if len(q.where) <= width else "…" + q.where[-(width - 1):]
        print(f"{k:>4}  {source:<{width}}  {q.frame_id[:12]:<12}{exp:>9}  {q.reason}")
    return EXIT_OK


def cmd_tracks(args) -> int:
    from harvest.review.tracker import TrackerSettings
    from harvest.review.tracks import assign_tracks, mission_tracks
    from harvest.store import StoreError

    try:
        _, store = _mission(args)
        run = assign_tracks(store, TrackerSettings(kind=args.tracker), only_missing=not args.recompute)
        tracks = mission_tracks(store.view())
    except (StoreError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps([t.as_json() for t in tracks], indent=2))
        return EXIT_OK
    if run.sequences:
        print(f"linked {run.sequences} sequence{'s' if run.sequences != 1 else ''} ({run.settings['kind']}): "
              f"{run.changed} boxes placed" + (f", {run.skipped} left as they were (changed meanwhile)"
                                               if run.skipped else ""), file=sys.stderr)
    if not tracks:
        print(f"no tracks in {args.mission}: its frames are in no sequence, or hold no boxes")
        return EXIT_OK
    print(f"{'track':<22}{'class':<18}{'frames':>7}{'pending':>8}{'score':>7}  first frame")
    for t in tracks:
        print(f"{t.track_id[-22:]:<22}{t.class_name:<18}{t.frames:>7}{t.pending:>8}{t.mean_score:>7.2f}  "
              f"{t.boxes[0].frame_id[:12]}")
    return EXIT_OK
