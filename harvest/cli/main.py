"""The ``harvest`` command: parse arguments, call the library, print. Nothing else lives here.

Exit codes: 0 success; 1 an unexpected internal error; 2 bad usage or input that yielded nothing
(an error line names the file and the problem).
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

from harvest.cli.common import EXIT_BAD_INPUT, EXIT_OK, taxonomy_of, workspace_of, ws_hint
from harvest.cli.parser import build_parser
from harvest.cli.queue import cmd_queue, cmd_tracks
from harvest.cli.record import cmd_demo, cmd_record, cmd_telemetry
from harvest.cli.serve import cmd_app, cmd_users
from harvest.cli.sync import cmd_sync
from harvest.onboard.run import note_camera, read_track
from harvest.workspace import models_dir


def cmd_merge(args) -> int:
    from harvest.merge.prediction_files import merge_prediction_files

    taxonomy = taxonomy_of(args)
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


def cmd_ingest(args) -> int:
    from tqdm import tqdm

    from harvest.catalog import skip_lines
    from harvest.classes import parse_class_map
    from harvest.dataset.ingest import IngestError, ingest, is_mission_folder
    from harvest.store import StoreError
    from harvest.telemetry import TelemetryError
    from harvest.workspace import default_mission_name, mission_dir, workspace_dir

    taxonomy = taxonomy_of(args)
    path = Path(args.path)
    try:
        track = read_track(args.telemetry)
        name = args.mission or (path.name if is_mission_folder(path) else default_mission_name(str(path)))
        root = mission_dir(workspace_dir(args.workspace), name)
        names = [n.strip() for n in args.names.split(",")] if args.names else None
        with tqdm(unit="frame", desc=f"ingest {name}", disable=args.quiet, dynamic_ncols=True) as bar:
            summary = ingest(
                path, root, taxonomy, label_format=args.format, class_map=parse_class_map(args.class_map),
                names=names, progress=bar, track=track, offset=args.offset,
            )
        if summary.frames and (track is not None or summary.positioned or args.hfov is not None):
            from harvest.store import MissionStore

            note_camera(MissionStore.open(root), args.hfov, args.camera_pitch)
    except (IngestError, StoreError, TelemetryError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for note in summary.notes:
        print(f"note: {note}")
    print(f"mission {name}: {summary.line()}")
    for line in skip_lines(summary.skipped, where=f"harvest missions --json{ws_hint(args)}"):
        print(f"  {line}")
    print(f"next: harvest missions{ws_hint(args)}")
    if args.strict and summary.skipped:
        return EXIT_BAD_INPUT
    return EXIT_OK if (summary.frames or summary.already or summary.labelled) else EXIT_BAD_INPUT


def cmd_missions(args) -> int:
    from harvest.catalog import mission_rows
    from harvest.store.pg import describe, is_catalogue_url

    where = workspace_of(args)  # a URL with a password in it is refused: ps shows arguments
    missions, problems = mission_rows(where)
    rows = [m.to_dict() for m in missions]
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=2))
        return EXIT_OK
    if not rows:
        shown = describe(where) if is_catalogue_url(where) else where.resolve()
        print(f"no missions in {shown}; `harvest record SOURCE` makes one")
        return EXIT_OK
    print(f"{'mission':<28}{'frames':>8}{'raw':>8}{'merged':>8}{'human':>7}{'skipped':>9}{'reviewed':>10}  model  (reviewed by)")
    for r in rows:
        print(f"{r['mission']:<28}{r['frames']:>8}{r['raw']:>8}{r['merged']:>8}{r['human']:>7}{r['skipped']:>9}"
              f"{r['reviewed']:>10}  {r['model'] or '-'}"
              + (f"  ({', '.join(f'{u} {n}' for u, n in r['reviewers'].items())})" if r["reviewers"] else ""))
    return EXIT_OK


def cmd_export(args) -> int:
    from tqdm import tqdm

    from harvest.dataset.export import ExportError, ExportOptions, export_dataset
    from harvest.store import StoreError
    from harvest.workspace import open_mission, output_dir

    taxonomy = taxonomy_of(args)
    options = ExportOptions(format=args.format, val=args.val, test=args.test, include_unreviewed=args.include_unreviewed,
                            force=args.force, seed=args.seed, geojson=args.geojson, tile=args.tile,
                            tile_overlap=args.tile_overlap, background_ratio=args.background_ratio)
    try:
        ws = workspace_of(args)
        try:
            out = Path(args.out) if args.out else output_dir(ws, "exports", "-".join(args.mission))
        except StoreError as exc:  # a catalogue's mission names are any text, a folder's name is not
            raise StoreError(f"{exc}; name the export's folder with --out DIR") from None
        stores = [open_mission(ws, m) for m in args.mission]
        with tqdm(unit="image", desc="export", disable=args.quiet, dynamic_ncols=True) as bar:
            summary = export_dataset(stores, out, taxonomy, options, progress=lambda: bar.update(1))
    except (ExportError, StoreError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"export {summary.path}: {summary.line()}")
    print(f"next: {summary.next_step()}")
    return EXIT_OK


def cmd_train(args) -> int:
    from harvest.model.train import TrainError, TrainOptions, train_export
    from harvest.onboard.detect import DetectorError

    options = TrainOptions(model=args.model, epochs=args.epochs, imgsz=args.imgsz, batch=args.batch, seed=args.seed,
                           device=args.device)
    try:
        result = train_export(args.export, args.out_dir or models_dir(), options, name=args.name,
                              verbose=not args.quiet)
    except (DetectorError, TrainError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    metrics = ", ".join(f"{k} {v}" for k, v in result.metrics.items())
    print(f"model {result.weights}: {metrics or 'no validation metrics'}; card {result.card}")
    print(f"next: harvest record FRAMES --model {result.weights}   |   harvest evaluate --model {result.weights} --mission M")
    return EXIT_OK


def cmd_model_export(args) -> int:
    from harvest.model.export import ExportError, export_model

    try:
        result = export_model(args.weights, args.format, imgsz=args.imgsz, half=args.half, device=args.device,
                              int8=args.int8, data=args.data)
    except ExportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(result.line())
    print(f"next: harvest record FRAMES --model {result.model}")
    return EXIT_OK


def cmd_evaluate(args) -> int:
    from tqdm import tqdm

    from harvest.evaluate.report import (
        MISSION_CONF,
        EvaluateError,
        EvaluateOptions,
        evaluate_models,
        settings_lines,
    )
    from harvest.onboard.detect import DetectorError
    from harvest.onboard.tiles import TileError
    from harvest.store import StoreError
    from harvest.workspace import open_mission, output_dir

    taxonomy = taxonomy_of(args)
    try:
        ws = workspace_of(args)
        try:
            out = Path(args.out) if args.out else output_dir(ws, "evaluations", args.mission)
        except StoreError as exc:
            raise StoreError(f"{exc}; name the report's folder with --out DIR") from None
        store = open_mission(ws, args.mission)
        options = EvaluateOptions(imgsz=args.imgsz or EvaluateOptions().imgsz, imgsz_given=args.imgsz is not None,
                                  device=args.device, tile=args.tile, tile_overlap=args.tile_overlap,
                                  full_frame=not args.no_full_frame, tile_imgsz=args.tile_imgsz,
                                  merge_box=args.merge_box, tile_batch=args.tile_batch)
        runs = options.runs(args.model)  # each model as harvest record runs it: its card's settings unless given
        total = len(store.view().frames("reviewed")) * len(runs)
        with tqdm(total=total, unit="frame", desc="evaluate", disable=args.quiet, dynamic_ncols=True) as bar:
            report = evaluate_models(store, runs, taxonomy, out, progress=bar.update, options=options)
    except (EvaluateError, DetectorError, StoreError, TileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for line in settings_lines(report):
        print(f"settings: {line}")
    for name, m in report["models"].items():
        print(f"{name}: mAP50 {m['map50']:.3f}, mAP50-95 {m['map50_95']:.3f}, P {m['precision']:.3f}, "
              f"R {m['recall']:.3f}; best merge threshold at conf {MISSION_CONF}: {m['best_threshold'][str(MISSION_CONF)]}")
    print(f"report: {(out / 'report.md').resolve()}")
    return EXIT_OK


def cmd_classes(args) -> int:
    taxonomy = taxonomy_of(args)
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


COMMANDS = {
    "demo": cmd_demo, "merge": cmd_merge, "record": cmd_record, "ingest": cmd_ingest, "telemetry": cmd_telemetry,
    "missions": cmd_missions, "export": cmd_export, "train": cmd_train, "evaluate": cmd_evaluate, "app": cmd_app,
    "classes": cmd_classes, "model-export": cmd_model_export, "users": cmd_users,
    "queue": cmd_queue,
    "tracks": cmd_tracks,
    "sync": cmd_sync,
}
"""Subcommand name -> the function that runs it (the parser names them; EXIT_ERROR is for crashes)."""


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command_name", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    from harvest.children import interrupts
    from harvest.classes import TaxonomyError
    from harvest.store import StoreError

    try:
        with interrupts():  # SIGTERM ends a command as Ctrl-C does: what was done is kept, children stopped
            return COMMANDS[args.command_name](args)
    except (TaxonomyError, StoreError) as exc:  # a StoreError not caught by its command: its line, exit 2
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `harvest ... | head`: the reader left, which is not an error
        sys.stderr.close()
        return EXIT_OK
    finally:  # what the command printed is out before the interpreter's own exit, whatever that meets
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()


if __name__ == "__main__":
    sys.exit(main())
