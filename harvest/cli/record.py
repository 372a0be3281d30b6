"""The on-board side of the ``harvest`` command: record (with telemetry), telemetry, demo."""

from __future__ import annotations

import json
import sys

from harvest.cli.common import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_OK, taxonomy_of, ws_hint


def cmd_demo(args) -> int:
    if args.merge_scene:
        return _demo_merge_scene(args)
    from harvest.demo import draw_recorded_frame, write_demo_frames
    from harvest.resources import DEMO_WEIGHTS
    from harvest.workspace import workspace_dir

    taxonomy = taxonomy_of(args)
    workspace = workspace_dir(args.workspace)
    frames = write_demo_frames(workspace / "demo" / "frames", taxonomy)
    print(f"demo frames: {len(frames)} procedural water scenes in {frames[0].parent.resolve()}")
    from harvest.cli.parser import build_parser

    code = cmd_record(build_parser().parse_args([
        *(["--classes", args.classes] if args.classes else []),
        "record", str(frames[0].parent), "--mission", "demo", "--workspace", str(workspace), "--model", str(DEMO_WEIGHTS),
        "--merge-threshold", str(args.merge_threshold), "--merge-box", args.merge_box, "--imgsz", "640",
        *(["--quiet"] if args.quiet else []),
    ]))
    if code != EXIT_OK:
        return code
    from harvest.store import MissionStore
    from harvest.workspace import mission_dir

    store = MissionStore.open(mission_dir(workspace, "demo"))
    picture = draw_recorded_frame(store, args.out or workspace / "demo" / "demo_frame.png")
    counts = store.view().counts()
    print(f"mission demo: {counts['frames']} frames, {counts['raw']} raw -> {counts['merged']} merged boxes; "
          f"by class: {', '.join(f'{k} {v}' for k, v in counts['by_class'].items()) or 'none'}")
    if picture:
        print(f"picture: {picture.resolve()}  (raw predictions red, merged boxes green)")
    print(f"next: harvest missions{ws_hint(args)}   |   harvest demo --merge-scene (the merge cases, drawn)")
    return EXIT_OK


def _demo_merge_scene(args) -> int:
    from harvest.demo import run_demo
    from harvest.workspace import workspace_dir

    taxonomy = taxonomy_of(args)
    out = args.out or workspace_dir(args.workspace) / "demo" / "merge_demo.png"
    result = run_demo(out, taxonomy, threshold=args.merge_threshold, seed=args.seed, box=args.merge_box)
    m = result.merged
    print(
        f"scene: {result.scene.n_objects} objects, {len(result.scene.boxes)} raw predictions at conf >= 0.1"
    )
    print(
        f"merge (IoS >= {args.merge_threshold}): {len(result.scene.boxes)} raw -> {len(m)} merged boxes, "
        f"{int(m.flagged.sum())} flagged for review (a protected class met another class)"
    )
    for cls, score, size in zip(m.class_ids.tolist(), m.scores.tolist(), m.sizes.tolist(), strict=True):
        print(f"  {taxonomy.name(cls):<16} {score:.2f}  from {size} raw box{'es' if size != 1 else ''}")
    print(f"picture: {result.path.resolve()}  (raw boxes red, merged green)")
    print("next: `harvest demo` records a whole demo mission; `harvest merge --help` merges your own YOLO files.")
    return EXIT_OK


def cmd_record(args) -> int:
    from tqdm import tqdm

    from harvest.catalog import skip_lines
    from harvest.onboard.detect import DetectorError
    from harvest.onboard.recorder import RecordError, RecordOptions, describe_source
    from harvest.onboard.run import RecordRun, record
    from harvest.onboard.tiles import TileError
    from harvest.store import StoreError
    from harvest.telemetry import TelemetryError
    from harvest.workspace import default_mission_name, mission_dir, workspace_dir

    taxonomy = taxonomy_of(args)
    defaults = RecordOptions()
    options = RecordOptions(
        conf=args.conf, imgsz=args.imgsz or defaults.imgsz, merge_threshold=args.merge_threshold, metric="ios",
        merge_box=args.merge_box,
        every=args.every, batch=args.batch, strict=args.strict, max_frames=args.max_frames,
        tile=args.tile, tile_overlap=args.tile_overlap, full_frame=not args.no_full_frame, tile_imgsz=args.tile_imgsz,
        tile_batch=args.tile_batch, crops=args.crops,
    )
    try:
        _, total = describe_source(args.source)
        name = args.mission or default_mission_name(args.source)
        run = RecordRun(
            source=args.source, mission_root=mission_dir(workspace_dir(args.workspace), name), model=args.model,
            device=args.device, class_map=args.class_map, telemetry=args.telemetry, offset=args.offset,
            start=args.start, hfov=args.hfov, camera_pitch=args.camera_pitch, live=args.live, max_fps=args.max_fps,
            speed=args.speed, mavlink=args.mavlink, baud=args.baud, imgsz_given=args.imgsz is not None,
            stall_s=args.stall_warning,
        )
        if total is not None and args.max_frames is not None:
            total = min(total, args.max_frames)
        with tqdm(total=total, unit="frame", desc=f"record {name}", disable=args.quiet, dynamic_ncols=True) as bar:
            store, summary = record(run, options, taxonomy, progress=bar,
                                    on_notice=lambda message: tqdm.write(message, file=sys.stderr))
    except (RecordError, DetectorError, StoreError, TelemetryError, TileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"mission {name}: {summary.line()}")
    for line in skip_lines(((p.name, p.reason) for p in summary.skipped),
                           where=f"harvest missions --json{ws_hint(args)}"):
        print(f"  {line}")
    tiles = summary.tiles
    how = ", whole frames"
    if tiles:
        how = f", tiles of {tiles['tile']} px at imgsz {tiles['tile_imgsz']}"
        how += f" plus the full frame at {tiles.get('imgsz', options.imgsz)}" if tiles["full_frame"] else ""
    box = summary.merge_box
    if box == "tiles" and not tiles:
        box += " (no tile pass: the weighted box)"
    print(f"  model: {summary.model}{how}; merged box: {box}")
    if summary.interrupted:
        return EXIT_INTERRUPTED
    print(f"  log: {store.log_path.resolve()}")
    print(f"next: harvest missions{ws_hint(args)}   (then review the merged boxes in `harvest app`)")
    if summary.frames == 0 and summary.already == 0:
        return EXIT_BAD_INPUT
    return EXIT_OK


def cmd_telemetry(args) -> int:
    from harvest.telemetry import TelemetryError, read_log

    try:
        track = read_log(args.log)
    except TelemetryError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    s = track.summary()
    if args.json:
        print(json.dumps(s, indent=2))
        return EXIT_OK
    if s["clock"] == "video":
        print(f"{args.log}: {s['positions']} positions from {s['messages']} cues, {s['gaps']} without a GPS fix")
        print(f"  video    {s['video'][0]} .. {s['video'][1]}")
        print(f"  clock    {s['first']} .. {s['last']} (the drone's, no time zone given)" if s["first"]
              else "  clock    none in these cues")
    else:
        print(f"{args.log}: {s['positions']} positions from {s['messages']} messages, {s['packets_skipped']} corrupt "
              f"packets skipped")
        print(f"  time     {s['first']} .. {s['last']}")
    air, where = s["airborne"], " in the video" if s["clock"] == "video" else ""
    print(f"  airborne {air[0]} .. {air[1]}{where} ({s['airborne_seconds']} s above 2 m)" if air
          else "  airborne never" if s["max_alt_rel_m"] is not None else "  airborne unknown (no height above take-off)")
    if s["bbox"]:
        b = s["bbox"]
        high = "height above home unknown" if s["max_alt_rel_m"] is None else f"max {s['max_alt_rel_m']} m above home"
        print(f"  track    lat {b[0]:.6f} .. {b[2]:.6f}, lon {b[1]:.6f} .. {b[3]:.6f}, {high}")
    for note in s["notes"]:
        print(f"  note: {note}")
    return EXIT_OK
