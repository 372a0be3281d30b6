"""The ``harvest`` command: parse arguments, call the library, print. Nothing else lives here.

Exit codes: 0 success; 1 an unexpected internal error; 2 bad usage or input that yielded nothing
(an error line names the file and the problem).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from harvest import __version__

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2


def _taxonomy(args):
    from harvest.classes import load_taxonomy

    return load_taxonomy(args.classes)


def cmd_demo(args) -> int:
    if args.merge_scene:
        return _demo_merge_scene(args)
    from harvest.demo import draw_recorded_frame, write_demo_frames
    from harvest.workspace import workspace_dir

    taxonomy = _taxonomy(args)
    workspace = workspace_dir(args.workspace)
    frames = write_demo_frames(workspace / "demo" / "frames", taxonomy)
    print(f"demo frames: {len(frames)} procedural water scenes in {frames[0].parent.resolve()}")
    code = main([
        *(["--classes", args.classes] if args.classes else []),
        "record", str(frames[0].parent), "--mission", "demo", "--workspace", str(workspace),
        "--merge-threshold", str(args.merge_threshold), "--merge-box", args.merge_box, "--imgsz", "640",
        *(["--quiet"] if args.quiet else []),
    ])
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
    print(f"next: harvest missions{_ws(args)}   |   harvest demo --merge-scene (the merge cases, drawn)")
    return EXIT_OK


def _demo_merge_scene(args) -> int:
    from harvest.demo import run_demo
    from harvest.workspace import workspace_dir

    taxonomy = _taxonomy(args)
    out = args.out or workspace_dir(args.workspace) / "demo" / "merge_demo.png"
    result = run_demo(out, taxonomy, threshold=args.merge_threshold, seed=args.seed)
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


def cmd_merge(args) -> int:
    from harvest.merge_files import merge_prediction_files

    taxonomy = _taxonomy(args)
    protected = () if args.no_protect else taxonomy.protected_ids
    report = merge_prediction_files(
        [Path(p) for p in args.files],
        Path(args.out),
        threshold=args.merge_threshold,
        metric=args.metric,
        protected=protected,
        box=args.merge_box,
        progress=not args.quiet,
    )
    for problem in report.problems:
        print(f"error: {problem}", file=sys.stderr)
    print(
        f"merged {report.files} file(s): {report.raw} raw -> {report.merged} merged boxes"
        f" ({report.skipped} skipped), written to {Path(args.out).resolve()}"
    )
    if args.strict and report.skipped:
        return EXIT_BAD_INPUT
    return EXIT_OK if report.files else EXIT_BAD_INPUT


def cmd_record(args) -> int:
    from tqdm import tqdm

    from harvest.classes import parse_class_map
    from harvest.detect import DetectorError, YoloDetector
    from harvest.record import (
        Recorder,
        RecordError,
        RecordOptions,
        describe_source,
        iter_source,
        note_model,
        note_run,
        open_or_create,
    )
    from harvest.store import StoreError
    from harvest.telemetry import TelemetryError
    from harvest.tiles import TileError, check_tile_settings
    from harvest.workspace import default_mission_name, mission_dir, workspace_dir

    taxonomy = _taxonomy(args)
    options = RecordOptions(
        conf=args.conf, imgsz=args.imgsz, merge_threshold=args.merge_threshold, metric="ios", merge_box=args.merge_box,
        every=args.every, batch=args.batch, strict=args.strict, max_frames=args.max_frames,
        tile=args.tile, tile_overlap=args.tile_overlap, full_frame=not args.no_full_frame, tile_imgsz=args.tile_imgsz,
        tile_batch=args.tile_batch,
    )
    try:
        kind, total = describe_source(args.source)
        name = args.mission or default_mission_name(args.source)
        root = mission_dir(workspace_dir(args.workspace), name)
        check_tile_settings(args.tile or 640, args.tile_overlap)
        detector = options.detector(
            YoloDetector(_model_path(args.model), conf=args.conf, imgsz=args.imgsz, device=args.device))
        class_map = parse_class_map(args.class_map)
        taxonomy.map_names(detector.names, class_map)  # unknown model classes: fail before creating anything
        track = _read_track(args.telemetry)
        start = _parse_start(args.start)
        store = open_or_create(root)
        _note_camera(store, args)
        recorder = Recorder(
            store, detector, taxonomy, options, class_map=class_map, track=track, offset=args.offset,
            on_problem=lambda p: tqdm.write(f"skip: {p.name}: {p.reason}", file=sys.stderr),
        )
        note_model(store, detector, options)
        if total is not None and args.max_frames is not None:
            total = min(total, args.max_frames)
        with tqdm(total=total, unit="frame", desc=f"record {name}", disable=args.quiet, dynamic_ncols=True) as bar:
            summary = recorder.run(iter_source(args.source, args.every, args.max_frames, start), progress=bar)
        note_run(store, detector, options, args.source, summary)
    except (RecordError, DetectorError, StoreError, TelemetryError, TileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"mission {name}: {summary.line()}")
    print(f"  log: {store.log_path.resolve()}")
    print(f"next: harvest missions{_ws(args)}   (then review the merged boxes in `harvest app`)")
    if summary.frames == 0 and summary.already == 0:
        return EXIT_BAD_INPUT
    return EXIT_OK


def _read_track(path):
    if not path:
        return None
    from harvest.telemetry import read_log

    return read_log(path)


def _parse_start(value):
    if not value:
        return None
    from harvest.telemetry import parse_time

    return parse_time(value)


def _note_camera(store, args) -> None:
    """The camera model goes into the mission once (ground positions of detections need it)."""
    no_camera_given = getattr(args, "hfov", None) is None and getattr(args, "camera_pitch", None) is None
    if no_camera_given and "camera" in store.view().mission:
        return
    camera = {"hfov_deg": args.hfov if args.hfov is not None else 82.0,
              "pitch_deg": args.camera_pitch if args.camera_pitch is not None else -90.0}
    with store.transaction() as tx:
        tx.update_mission(camera=camera)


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
    print(f"{args.log}: {s['positions']} positions from {s['messages']} messages, {s['packets_skipped']} corrupt "
          f"packets skipped")
    print(f"  time     {s['first']} .. {s['last']}")
    air = s["airborne"]
    print(f"  airborne {air[0]} .. {air[1]} ({s['airborne_seconds']} s above 2 m)" if air else "  airborne never")
    if s["bbox"]:
        b = s["bbox"]
        print(f"  track    lat {b[0]:.6f} .. {b[2]:.6f}, lon {b[1]:.6f} .. {b[3]:.6f}, "
              f"max {s['max_alt_rel_m']} m above home")
    for note in s["notes"]:
        print(f"  note: {note}")
    return EXIT_OK


def _telemetry_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--telemetry", metavar="LOG", help="a .tlog or .bin: each frame gets the position at its time")
    p.add_argument("--offset", type=float, default=0.0,
                   help="seconds to add to frame times before the join, when camera and log clocks differ")
    p.add_argument("--hfov", type=float, help="camera horizontal field of view in degrees (default 82)")
    p.add_argument("--camera-pitch", type=float, help="camera pitch in degrees, -90 = straight down (default)")


def _models_dir() -> Path:
    from harvest.resources import bundled, in_source_tree

    return bundled("models") if in_source_tree() else Path("models")


def _ws(args) -> str:
    return f" --workspace {args.workspace}" if getattr(args, "workspace", None) else ""


def _model_path(value: str | None) -> Path:
    from harvest.demo_model import DEMO_WEIGHTS
    from harvest.detect import DetectorError

    if value:
        return Path(value)
    if not DEMO_WEIGHTS.is_file():
        raise DetectorError(f"{DEMO_WEIGHTS}: the bundled demo model is missing; `make model` rebuilds it")
    return DEMO_WEIGHTS


def cmd_ingest(args) -> int:
    from tqdm import tqdm

    from harvest.classes import parse_class_map
    from harvest.ingest import IngestError, ingest, is_mission_folder
    from harvest.store import StoreError
    from harvest.telemetry import TelemetryError
    from harvest.workspace import default_mission_name, mission_dir, workspace_dir

    taxonomy = _taxonomy(args)
    path = Path(args.path)
    try:
        track = _read_track(args.telemetry)
        name = args.mission or (path.name if is_mission_folder(path) else default_mission_name(str(path)))
        root = mission_dir(workspace_dir(args.workspace), name)
        names = [n.strip() for n in args.names.split(",")] if args.names else None
        with tqdm(unit="frame", desc=f"ingest {name}", disable=args.quiet, dynamic_ncols=True) as bar:
            summary = ingest(
                path, root, taxonomy, label_format=args.format, class_map=parse_class_map(args.class_map),
                names=names, progress=bar, track=track, offset=args.offset,
                report=lambda item, reason: tqdm.write(f"skip: {item}: {reason}", file=sys.stderr),
            )
        if summary.frames and (track is not None or summary.positioned or args.hfov is not None):
            from harvest.store import MissionStore

            _note_camera(MissionStore.open(root), args)
    except (IngestError, StoreError, TelemetryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for note in summary.notes:
        print(f"note: {note}")
    print(f"mission {name}: {summary.line()}")
    print(f"next: harvest missions{_ws(args)}")
    if args.strict and summary.skipped:
        return EXIT_BAD_INPUT
    return EXIT_OK if (summary.frames or summary.already or summary.labelled) else EXIT_BAD_INPUT


def cmd_missions(args) -> int:
    from harvest.store import StoreError
    from harvest.workspace import list_missions, workspace_dir

    rows, problems = [], []
    for store in list_missions(workspace_dir(args.workspace)):
        try:
            view = store.view()
        except StoreError as exc:
            problems.append(str(exc))
            continue
        counts = view.counts()
        model = view.mission.get("model") or {}
        rows.append({
            "mission": store.root.name,
            "path": str(store.root.resolve()),
            "model": Path(model.get("path", "")).name or None,
            **{k: counts[k] for k in ("frames", "raw", "merged", "human", "skipped", "reviewed")},
            "by_class": counts["by_class"],
        })
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=2))
        return EXIT_OK
    if not rows:
        print(f"no missions in {workspace_dir(args.workspace).resolve()}; `harvest record SOURCE` makes one")
        return EXIT_OK
    print(f"{'mission':<28}{'frames':>8}{'raw':>8}{'merged':>8}{'human':>7}{'skipped':>9}{'reviewed':>10}  model")
    for r in rows:
        print(f"{r['mission']:<28}{r['frames']:>8}{r['raw']:>8}{r['merged']:>8}{r['human']:>7}{r['skipped']:>9}"
              f"{r['reviewed']:>10}  {r['model'] or '-'}")
    return EXIT_OK


def cmd_export(args) -> int:
    from tqdm import tqdm

    from harvest.export import ExportError, ExportOptions, export_dataset
    from harvest.store import MissionStore, StoreError
    from harvest.workspace import mission_dir, workspace_dir

    taxonomy = _taxonomy(args)
    ws = workspace_dir(args.workspace)
    out = Path(args.out) if args.out else ws / "exports" / "-".join(args.mission)
    options = ExportOptions(val=args.val, test=args.test, include_unreviewed=args.include_unreviewed,
                            force=args.force, seed=args.seed, geojson=args.geojson, tile=args.tile,
                            tile_overlap=args.tile_overlap, background_ratio=args.background_ratio)
    try:
        stores = [MissionStore.open(mission_dir(ws, m)) for m in args.mission]
        with tqdm(unit="image", desc="export", disable=args.quiet, dynamic_ncols=True) as bar:
            summary = export_dataset(stores, out, taxonomy, options, progress=lambda: bar.update(1))
    except (ExportError, StoreError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"export {summary.path}: {summary.line()}")
    print(f"next: harvest train {summary.path} --model yolov8n.yaml --epochs 30")
    return EXIT_OK


def cmd_train(args) -> int:
    from harvest.detect import DetectorError
    from harvest.train import train_yolo

    export = Path(args.export)
    data = export if export.suffix in (".yaml", ".yml") else export / "data.yaml"
    if not data.is_file():
        print(f"error: {data}: no data.yaml (pass an export folder made by `harvest export`)", file=sys.stderr)
        return EXIT_BAD_INPUT
    manifest = data.parent / "manifest.json"
    export_hash = json.loads(manifest.read_text()).get("export_hash") if manifest.is_file() else None
    name = args.name or f"{data.parent.name}-{Path(args.model).stem}"
    out = Path(args.out_dir or _models_dir()) / f"{name}.pt"
    try:
        result = train_yolo(
            data, out, model=args.model, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch,
            device=args.device, seed=args.seed, verbose=not args.quiet,
            card_extra={"export": str(data.parent.resolve()), "export_hash": export_hash},
        )
    except DetectorError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    metrics = ", ".join(f"{k} {v}" for k, v in result.metrics.items())
    print(f"model {result.weights}: {metrics or 'no validation metrics'}; card {result.card}")
    print(f"next: harvest record FRAMES --model {result.weights}   |   harvest evaluate --model {result.weights} --mission M")
    return EXIT_OK


def cmd_evaluate(args) -> int:
    from tqdm import tqdm

    from harvest.detect import DetectorError
    from harvest.evaluate import MISSION_CONF, EvaluateError, EvaluateOptions, evaluate_models
    from harvest.store import MissionStore, StoreError
    from harvest.tiles import TileError
    from harvest.workspace import mission_dir, workspace_dir

    taxonomy = _taxonomy(args)
    ws = workspace_dir(args.workspace)
    out = Path(args.out) if args.out else ws / "evaluations" / args.mission
    try:
        store = MissionStore.open(mission_dir(ws, args.mission))
        options = EvaluateOptions(imgsz=args.imgsz, device=args.device, tile=args.tile, tile_overlap=args.tile_overlap,
                                  full_frame=not args.no_full_frame, tile_imgsz=args.tile_imgsz,
                                  merge_box=args.merge_box, tile_batch=args.tile_batch)
        detectors = options.detectors(args.model)
        total = len(store.view().frames("reviewed")) * len(detectors)
        with tqdm(total=total, unit="frame", desc="evaluate", disable=args.quiet, dynamic_ncols=True) as bar:
            report = evaluate_models(store, detectors, taxonomy, out, progress=bar.update, options=options)
    except (EvaluateError, DetectorError, StoreError, TileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for name, m in report["models"].items():
        print(f"{name}: mAP50 {m['map50']:.3f}, mAP50-95 {m['map50_95']:.3f}, P {m['precision']:.3f}, "
              f"R {m['recall']:.3f}; best merge threshold at conf {MISSION_CONF}: {m['best_threshold'][str(MISSION_CONF)]}")
    print(f"report: {(out / 'report.md').resolve()}")
    return EXIT_OK


def cmd_app(args) -> int:
    import os

    from harvest.resources import bundled, in_source_tree
    from harvest.workspace import workspace_dir

    app = bundled("app", "main.py")
    if not app.is_file():
        print(f"error: {app}: the app is not installed beside harvest", file=sys.stderr)
        return EXIT_BAD_INPUT
    env = {**os.environ, "HARVEST_WORKSPACE": str(workspace_dir(args.workspace).resolve())}
    if args.classes:
        env["HARVEST_CLASSES"] = str(Path(args.classes).resolve())
    cmd = [
        sys.executable, "-m", "streamlit", "run", str(app),
        "--server.address", args.address, "--server.port", str(args.port), "--server.headless", "true",
        "--browser.gatherUsageStats", "false", "--client.showErrorDetails", "none",
        "--client.toolbarMode", "minimal", "--server.fileWatcherType", "none", "--global.developmentMode", "false",
    ]
    print(f"harvest app on http://{args.address}:{args.port}  (workspace {env['HARVEST_WORKSPACE']}; Ctrl-C stops)",
          flush=True)
    # exec, not a child: this process becomes the server, so SIGTERM or Ctrl-C reach Streamlit itself
    # and nothing is left listening when `harvest app` is stopped
    os.chdir(app.parent.parent if in_source_tree() else app.parent)  # the clone's .streamlit/config.toml
    os.execve(sys.executable, cmd, env)
    return EXIT_OK  # not reached


def cmd_classes(args) -> int:
    taxonomy = _taxonomy(args)
    if args.json:
        print(json.dumps([
            {"id": c.id, "name": c.name, "protected": c.protected, "colour": c.colour, "aliases": list(c.aliases)}
            for c in taxonomy.classes
        ], indent=2))
        return EXIT_OK
    for c in taxonomy.classes:
        flag = " (protected)" if c.protected else ""
        print(f"{c.id}  {c.name}{flag}  aliases: {', '.join(c.aliases) or '-'}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="harvest",
        description=(
            "Close the data loop for UAV detection of objects on water: merge the duplicate boxes a "
            "low-confidence detector fires, review them, export YOLO datasets, retrain."
        ),
        epilog="Run `harvest COMMAND --help` for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"harvest {__version__}")
    parser.add_argument("--classes", metavar="YAML", help="taxonomy file (default: labels/classes.yaml)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser(
        "demo",
        help="record a generated demo mission with the bundled model and draw a frame (raw red, merged green)",
        description="Write procedural water frames (boats, ships, buoys, swimmers, drowning people, garbage), "
        "record them into the mission 'demo' with the bundled model at conf 0.1, and draw the busiest frame. "
        "--merge-scene instead draws the merge filter on a fixed scene of simulated predictions (no model).",
    )
    demo.add_argument("--merge-scene", action="store_true", help="only the merge cases on a fixed scene, no model")
    demo.add_argument("--out", help="PNG to write (default: in <workspace>/demo/)")
    demo.add_argument("--seed", type=int, default=7, help="--merge-scene: scene seed (default: %(default)s)")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    _workspace_option(demo)
    _merge_options(demo)
    demo.set_defaults(func=cmd_demo)

    merge = sub.add_parser(
        "merge",
        help="merge YOLO prediction .txt files (class cx cy w h conf) into one box per object",
        description="Read Ultralytics prediction files (predict save_txt=True save_conf=True), merge the boxes "
        "of each file with the post-processing filter and write the merged files under --out with the same "
        "names. Files that cannot be read are reported and skipped; the others are still merged.",
    )
    merge.add_argument("files", nargs="+", metavar="FILE", help="prediction .txt files (or folders of them)")
    merge.add_argument("--out", required=True, metavar="DIR", help="folder for the merged files")
    merge.add_argument("--no-protect", action="store_true", help="let boxes of protected classes be swallowed too")
    merge.add_argument("--strict", action="store_true", help="exit 2 if any file was skipped")
    merge.add_argument("--quiet", action="store_true", help="no progress bar")
    _merge_options(merge)
    merge.set_defaults(func=cmd_merge)

    record = sub.add_parser(
        "record",
        help="run the detector at conf 0.1 and the merge filter over frames, into a mission log",
        description="Record SOURCE into a mission: an image folder, a glob ('frames/*.jpg'), a video file "
        "(every k-th frame with --every) or a camera index (0). Raw and merged detections, the original bytes "
        "(once, under their sha256) and a crop per merged box are stored. Running again on the same frames adds "
        "nothing; a run that was killed finishes the rest. Exit 0 when something was recorded, 2 when nothing "
        "could be.",
    )
    record.add_argument("source", metavar="SOURCE")
    record.add_argument("--model", help="YOLO weights, a local .pt (default: the bundled models/harvest-demo.pt)")
    record.add_argument("--conf", type=_unit_interval, default=0.1, help="detector confidence (default: %(default)s)")
    record.add_argument("--imgsz", type=int, default=640, help="inference size (default: %(default)s)")
    record.add_argument("--mission", help="mission name (default: from the source's name)")
    record.add_argument("--every", type=_positive, default=1, help="video: record every k-th frame (default: 1)")
    record.add_argument("--batch", type=_positive, default=8, help="frames per inference batch (default: %(default)s)")
    record.add_argument("--max-frames", type=_positive, help="stop after this many frames")
    record.add_argument("--device", default="cpu", help="torch device (default: %(default)s)")
    record.add_argument("--class-map", help="model class names onto the taxonomy: 'person=swimmer,vessel=boat'")
    record.add_argument("--strict", action="store_true", help="stop at the first input that cannot be used")
    record.add_argument("--start", help="video: UTC time of its first frame (ISO 8601), for --telemetry")
    _tile_options(record)
    _telemetry_options(record)
    record.add_argument("--quiet", action="store_true", help="no progress bar")
    _workspace_option(record)
    _merge_options(record)
    record.set_defaults(func=cmd_record)

    ing = sub.add_parser(
        "ingest",
        help="import a mission folder, or an image folder with YOLO / COCO / VOC labels as ground truth",
        description="Import PATH into a workspace mission. A mission folder (with log.json) is validated "
        "(log, sha256 of every original, no paths out of the folder) and merged in. An image folder with labels "
        "becomes human-accepted ground truth; class names are mapped onto labels/classes.yaml through its aliases "
        "and --class-map. Re-ingesting adds nothing.",
    )
    ing.add_argument("path", metavar="PATH")
    ing.add_argument("--mission", help="target mission name (default: from PATH)")
    ing.add_argument("--format", choices=["auto", "yolo", "coco", "voc"], default="auto",
                     help="label format of an image folder (default: found from the files)")
    ing.add_argument("--class-map", help="source=target class pairs: 'jetski=boat,life_saving_appliances=buoy' "
                     "(target '-' drops that class)")
    ing.add_argument("--names", help="YOLO class names in id order, when there is no data.yaml/classes.txt")
    ing.add_argument("--strict", action="store_true", help="exit 2 if any input was skipped")
    _telemetry_options(ing)
    ing.add_argument("--quiet", action="store_true", help="no progress bar")
    _workspace_option(ing)
    ing.set_defaults(func=cmd_ingest)

    tel = sub.add_parser(
        "telemetry",
        help="summarise a flight log (.tlog / .bin): positions, time span, airborne interval, corrupt packets",
        description="Read a MAVLink .tlog or an ArduPilot DataFlash .bin with pymavlink and summarise it. "
        "Corrupt packets are skipped and counted.",
    )
    tel.add_argument("log", metavar="LOG")
    tel.add_argument("--json", action="store_true", help="machine-readable output")
    tel.set_defaults(func=cmd_telemetry)

    missions = sub.add_parser("missions", help="list the missions of the workspace with their counts")
    missions.add_argument("--json", action="store_true", help="machine-readable output")
    _workspace_option(missions)
    missions.set_defaults(func=cmd_missions)

    exp = sub.add_parser(
        "export",
        help="write reviewed missions as a YOLO dataset (images/, labels/, data.yaml, manifest.json)",
        description="Export the reviewed frames of one or more missions as a dataset the Ultralytics trainer "
        "takes as it is. Train/val split is deterministic and keeps near-identical consecutive frames together. "
        "The same input gives byte-identical output; an existing export is only replaced with --force.",
    )
    exp.add_argument("--mission", nargs="+", required=True, metavar="M", help="mission name(s)")
    exp.add_argument("--out", help="target folder (default: <workspace>/exports/<missions>)")
    exp.add_argument("--include-unreviewed", action="store_true",
                     help="also export unreviewed frames, with the merged predictions as pseudo-labels")
    exp.add_argument("--val", type=float, default=0.2, help="share of frame groups for val (default: %(default)s)")
    exp.add_argument("--test", type=float, default=0.0, help="share for a test split (default: none)")
    exp.add_argument("--seed", type=int, default=0, help="split seed (default: %(default)s)")
    exp.add_argument("--force", action="store_true", help="replace an existing export")
    exp.add_argument("--geojson", action="store_true",
                     help="also write detections.geojson (a point per reviewed detection on the water) and .csv")
    exp.add_argument("--tile", type=_positive, metavar="SIZE",
                     help="write SIZE x SIZE tiles (the grid `record --tile` sees) instead of whole frames; a box cut "
                     "by a tile border is kept, clipped, when at least half of it is inside")
    exp.add_argument("--tile-overlap", type=float, default=0.2, help="with --tile (default: %(default)s)")
    exp.add_argument("--background-ratio", type=float, default=0.1, metavar="R",
                     help="with --tile: tiles without labels kept per tile with labels (default: %(default)s)")
    exp.add_argument("--quiet", action="store_true", help="no progress bar")
    _workspace_option(exp)
    exp.set_defaults(func=cmd_export)

    tr = sub.add_parser(
        "train",
        help="retrain a YOLO on an export (Ultralytics trainer, offline); weights and a model card land in models/",
        description="Train with the Ultralytics trainer on an export from `harvest export`, offline (no downloads, "
        "amp off). --model is a yaml that ships with Ultralytics (yolov8n.yaml: from scratch) or local .pt weights "
        "(fine-tune). The best weights and a model card (export hash, classes, epochs, metrics) go to models/.",
    )
    tr.add_argument("export", metavar="EXPORT", help="export folder (or its data.yaml)")
    tr.add_argument("--model", default="yolov8n.yaml", help="yolov8n.yaml or a local .pt (default: %(default)s)")
    tr.add_argument("--epochs", type=_positive, default=30)
    tr.add_argument("--imgsz", type=_positive, default=640)
    tr.add_argument("--batch", type=_positive, default=16)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--device", default="cpu")
    tr.add_argument("--name", help="weights file name without .pt (default: <export>-<model>)")
    tr.add_argument("--out-dir", default=None,
                    help="where the weights go (default: models/ of the clone, else ./models)")
    tr.add_argument("--quiet", action="store_true", help="no trainer output")
    tr.set_defaults(func=cmd_train)

    ev = sub.add_parser(
        "evaluate",
        help="metrics, confusion matrix, PR curves and the merge study of models on a mission's reviewed frames",
        description="Evaluate one or more models (--model, repeatable: side by side on the same frames) against "
        "the reviewed frames of a mission. Writes report.md, report.json and PNG plots to --out.",
    )
    ev.add_argument("--model", action="append", required=True, help="local .pt weights (repeat to compare)")
    ev.add_argument("--mission", required=True)
    ev.add_argument("--out", help="report folder (default: <workspace>/evaluations/<mission>)")
    ev.add_argument("--imgsz", type=_positive, default=640)
    ev.add_argument("--device", default="cpu")
    _tile_options(ev)
    from harvest.merge_geometry import BOX_RULES, DEFAULT_BOX_RULE

    ev.add_argument("--merge-box", choices=BOX_RULES, default=DEFAULT_BOX_RULE,
                    help="the merged box the metrics use; the report compares every rule (default: %(default)s)")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    _workspace_option(ev)
    ev.set_defaults(func=cmd_evaluate)

    app = sub.add_parser(
        "app",
        help="start the review app in the browser (Streamlit on 127.0.0.1)",
        description="Start the review app over the workspace: missions, the risk-ordered review queue with the "
        "box editor, and the crop gallery. Local only (127.0.0.1), offline, no usage statistics.",
    )
    app.add_argument("--port", type=int, default=8501, help="port (default: %(default)s)")
    app.add_argument("--address", default="127.0.0.1", help="address to bind (default: %(default)s)")
    _workspace_option(app)
    app.set_defaults(func=cmd_app)

    classes = sub.add_parser("classes", help="list the taxonomy: ids, names, aliases, protected classes")
    classes.add_argument("--json", action="store_true", help="machine-readable output")
    classes.set_defaults(func=cmd_classes)
    return parser


def _merge_options(p: argparse.ArgumentParser) -> None:
    from harvest.merge_geometry import BOX_RULES, DEFAULT_BOX_RULE

    p.add_argument(
        "--merge-threshold", type=_unit_interval, default=0.8,
        help="overlap at which two boxes are one object, in (0, 1] (default: %(default)s)",
    )
    p.add_argument(
        "--merge-box", choices=BOX_RULES, default=DEFAULT_BOX_RULE,
        help="the merged box: enclose all members (the paper), the best member's box, the score-weighted mean, "
        "or fuse (average shifted copies, enclose seam halves into their whole) (default: %(default)s)",
    )
    if p.prog.endswith("merge"):
        p.add_argument(
            "--metric", choices=["ios", "both", "iou"], default="ios",
            help="overlap: intersection over the smaller box (ios), over the larger (both), or IoU (default: %(default)s)",
        )


def _tile_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tile", type=_positive, metavar="SIZE",
                   help="tiled inference for small objects: overlapping SIZE x SIZE tiles (e.g. 640) plus a full-frame "
                   "pass at --imgsz; frames no larger than a tile are not sliced (default: whole frames only)")
    p.add_argument("--tile-overlap", type=float, default=0.2,
                   help="share of a tile its neighbour overlaps, 0 to 0.9 (default: %(default)s)")
    p.add_argument("--tile-imgsz", type=_positive, metavar="PX",
                   help="inference size of a tile (default: the tile size, full resolution)")
    p.add_argument("--no-full-frame", action="store_true", help="with --tile: skip the full-frame pass")
    p.add_argument("--tile-batch", type=_positive, metavar="N",
                   help="tiles per model call (default: 1 on a CPU, where batches measured slower; 16 on a GPU)")


def _workspace_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--workspace", metavar="DIR",
        help="where missions live (default: $HARVEST_WORKSPACE, else datasets/)",
    )


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _unit_interval(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    from harvest.classes import TaxonomyError

    try:
        return args.func(args)
    except TaxonomyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `harvest ... | head`: the reader left, which is not an error
        sys.stderr.close()
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
