"""``harvest queue``: the learned review order of a mission (harvest.review.order), printed."""

from __future__ import annotations

import json
import sys

from harvest.cli.common import EXIT_BAD_INPUT, EXIT_OK, taxonomy_of


def cmd_queue(args) -> int:
    from harvest.review import review_queue
    from harvest.store import MissionStore, StoreError
    from harvest.workspace import list_missions, mission_dir, workspace_dir

    taxonomy = taxonomy_of(args)
    ws = workspace_dir(args.workspace)
    if args.cls is not None and taxonomy.lookup(args.cls) is None:
        print(f"error: no class {args.cls!r} in the taxonomy ({', '.join(taxonomy.names)})", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        path = mission_dir(ws, args.mission)
        if not (path / MissionStore.LOG_NAME).is_file():
            raise StoreError(f"no mission {args.mission!r} in {ws.resolve()} (harvest missions lists them)")
        store = MissionStore.open(path)
        others = [s for s in list_missions(ws) if s.root.resolve() != path.resolve()]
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
    width = min(40, max(6, *(len(q.source) for q in items)))
    print(f"{'#':>4}  {'source':<{width}}  {'frame':<12}{'expected':>9}  why")
    for k, q in enumerate(items, 1):
        exp = "-" if q.expected_corrections is None else f"{q.expected_corrections:.1f}"
        source = q.source if len(q.source) <= width else "…" + q.source[-(width - 1):]
        print(f"{k:>4}  {source:<{width}}  {q.frame_id[:12]:<12}{exp:>9}  {q.reason}")
    return EXIT_OK
