"""The ``harvest`` argument parser: every subcommand, its options, their help texts and defaults.

Kept apart from the commands (harvest.cli.main, harvest.cli.record) so that ``--help`` is one place.
"""

from __future__ import annotations

import argparse

from harvest import __version__
from harvest.cli.parser_queue import add_queue_parser, add_tracks_parser
from harvest.cli.parser_team import add_team_parsers
from harvest.cli.sync import add_sync_parser
from harvest.dataset.export import FORMATS, ExportOptions
from harvest.evaluate.report import EvaluateOptions
from harvest.model.train import TrainOptions
from harvest.onboard.live import STALL_S
from harvest.onboard.options import CROPS
from harvest.onboard.recorder import RecordOptions

# the defaults live in the options dataclasses the library takes; the parser only shows them
REC, EXP, EVAL, TRAIN = RecordOptions(), ExportOptions(), EvaluateOptions(), TrainOptions()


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
    demo.set_defaults(command_name="demo")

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
    merge.set_defaults(command_name="merge")

    record = sub.add_parser(
        "record",
        help="run the detector at conf 0.1 and the merge filter over frames, into a mission log",
        description="Record SOURCE into a mission: an image folder, a glob ('frames/*.jpg'), a video file "
        "(every k-th frame with --every) or a camera index (0). Raw and merged detections, the original bytes "
        "(once, under their sha256) and a crop per merged box are stored. Running again on the same frames adds "
        "nothing; a run that was killed finishes the rest. Exit 0 when something was recorded, 2 when nothing "
        "could be, 130 when stopped by Ctrl-C or SIGTERM (what was taken is committed).",
    )
    record.add_argument("source", metavar="SOURCE")
    record.add_argument("--model", help="YOLO weights: a local .pt, or an export of one (X.onnx, X_openvino_model/, "
                        "X_ncnn_model/ from `harvest model export`) (default: the bundled real-footage model "
                        "models/harvest-sds.pt with its tile settings, else models/harvest-demo.pt)")
    record.add_argument("--conf", type=_unit_interval, default=REC.conf, help="detector confidence (default: %(default)s)")
    record.add_argument("--imgsz", type=int, help=f"inference size (default: {REC.imgsz}; an NCNN export: the size it "
                        "was exported at, the only one it takes)")
    record.add_argument("--mission", help="mission name (default: from the source's name)")
    record.add_argument("--every", type=_positive, default=REC.every, help="video: record every k-th frame (default: %(default)s)")
    record.add_argument("--batch", type=_positive, default=REC.batch, help="frames per inference batch (default: %(default)s)")
    record.add_argument("--max-frames", type=_positive, help="stop after this many frames")
    record.add_argument(
        "--crops", choices=CROPS, default=REC.crops,
        help="where the merged boxes' crops are cut: on the ground (the gallery and the notebook cut them from the "
        "originals on first use, and a whole-frame run decodes a large JPEG at a half, quarter or eighth of its "
        "size while its side stays at least 2x --imgsz), or on board (full decode, crops written beside the "
        "originals; more work per frame on the drone) (default: %(default)s, measured: README, On the drone)",
    )
    record.add_argument("--device", default="cpu", help="torch device (default: %(default)s)")
    record.add_argument("--class-map", help="model class names onto the taxonomy: 'person=swimmer,vessel=boat'")
    record.add_argument("--strict", action="store_true", help="stop at the first input that cannot be used")
    record.add_argument("--start", help="video: UTC time of its first frame (ISO 8601), for --telemetry")
    record.add_argument("--live", action="store_true",
                        help="a camera or stream (rtsp://, udp://): keep only the newest frame when the model is slower "
                        "than the camera; reports frames seen, recorded and dropped; Ctrl-C or SIGTERM ends it cleanly")
    record.add_argument("--max-fps", type=float, metavar="F", help="with --live: take at most F frames a second")
    record.add_argument("--stall-warning", type=_positive_float, default=STALL_S, metavar="S",
                        help="with --live: say so when a camera or stream gives no frame for S seconds, then keep "
                        "waiting (opening it again) for the link to come back; a file ends at its end (default: "
                        "%(default)s)")
    record.add_argument("--mavlink", metavar="URL",
                        help="live positions from the flight controller: a pymavlink connection (udpin:0.0.0.0:14550, "
                        "/dev/ttyACM0, tcp:host:port); its stream is also saved as mavlink.tlog in the mission; a "
                        "link that drops never stops the recording")
    record.add_argument("--baud", type=int, default=57600, help="with a serial --mavlink (default: %(default)s)")
    record.add_argument("--speed", type=float, default=1.0,
                        help="with --live and a video file: play it at this many times its frame rate, to rehearse "
                        "a flight (default: %(default)s)")
    _tile_options(record)
    _telemetry_options(record)
    record.add_argument("--quiet", action="store_true", help="no progress bar")
    _workspace_option(record)
    _merge_options(record, box_default=None)
    record.set_defaults(command_name="record")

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
    ing.set_defaults(command_name="ingest")

    tel = sub.add_parser(
        "telemetry",
        help="summarise a flight log (.tlog / .bin / DJI .SRT): positions, time span, airborne interval, corrupt "
        "packets",
        description="Read a MAVLink .tlog or an ArduPilot DataFlash .bin with pymavlink, or a DJI video's .SRT, and "
        "summarise it. Corrupt packets are skipped and counted; an .SRT that cannot be read is an error naming its "
        "line.",
    )
    tel.add_argument("log", metavar="LOG")
    tel.add_argument("--json", action="store_true", help="machine-readable output")
    tel.set_defaults(command_name="telemetry")

    missions = sub.add_parser("missions", help="list the missions of the workspace with their counts")
    missions.add_argument("--json", action="store_true", help="machine-readable output")
    _catalogue_workspace_option(missions)
    missions.set_defaults(command_name="missions")

    exp = sub.add_parser(
        "export",
        help="write reviewed missions as a YOLO dataset (images/, labels/, data.yaml, manifest.json) or a COCO one",
        description="Export the reviewed frames of one or more missions as a dataset the Ultralytics trainer "
        "takes as it is, or (--format coco) as COCO in the layout RF-DETR and Roboflow read: train/, valid/ "
        "(test/ with --test), each with its images and _annotations.coco.json, category ids 1..N in taxonomy order. "
        "Train/val split is deterministic and keeps near-identical consecutive frames together. "
        "The same input gives byte-identical output; an existing export is only replaced with --force.",
    )
    exp.add_argument("--mission", nargs="+", required=True, metavar="M", help="mission name(s)")
    exp.add_argument("--out", help="target folder (default: <workspace>/exports/<missions>; for a catalogue "
                     "workspace, exports/<missions> of the current folder, or of $HARVEST_OUTPUT)")
    exp.add_argument("--format", choices=FORMATS, default=EXP.format,
                     help="yolo: for `harvest train` (Ultralytics); coco: for RF-DETR, MMDetection, Detectron2 "
                     "(default: %(default)s)")
    exp.add_argument("--include-unreviewed", action="store_true",
                     help="also export unreviewed frames, with the merged predictions as pseudo-labels")
    exp.add_argument("--val", type=float, default=EXP.val, help="share of frame groups for val (default: %(default)s)")
    exp.add_argument("--test", type=float, default=EXP.test, help="share for a test split (default: none)")
    exp.add_argument("--seed", type=int, default=EXP.seed, help="split seed (default: %(default)s)")
    exp.add_argument("--force", action="store_true", help="replace an existing export")
    exp.add_argument("--geojson", action="store_true",
                     help="also write detections.geojson (a point per reviewed detection on the water) and .csv")
    exp.add_argument("--tile", type=_positive, metavar="SIZE",
                     help="write SIZE x SIZE tiles (the grid `record --tile` sees) instead of whole frames; a box cut "
                     "by a tile border is kept, clipped, when at least half of it is inside")
    exp.add_argument("--tile-overlap", type=float, default=EXP.tile_overlap, help="with --tile (default: %(default)s)")
    exp.add_argument("--background-ratio", type=float, default=EXP.background_ratio, metavar="R",
                     help="with --tile: tiles without labels kept per tile with labels (default: %(default)s)")
    exp.add_argument("--quiet", action="store_true", help="no progress bar")
    _catalogue_workspace_option(exp)
    exp.set_defaults(command_name="export")

    tr = sub.add_parser(
        "train",
        help="retrain a YOLO on an export (Ultralytics trainer, offline); weights and a model card land in models/",
        description="Train with the Ultralytics trainer on an export from `harvest export`, offline (no downloads, "
        "amp off). --model is a yaml that ships with Ultralytics (yolov8n.yaml: from scratch) or local .pt weights "
        "(fine-tune). The best weights and a model card (export hash, classes, epochs, metrics) go to models/.",
    )
    tr.add_argument("export", metavar="EXPORT", help="export folder (or its data.yaml)")
    tr.add_argument("--model", default=TRAIN.model, help="yolov8n.yaml or a local .pt (default: %(default)s)")
    tr.add_argument("--epochs", type=_positive, default=TRAIN.epochs, help="(default: %(default)s)")
    tr.add_argument("--imgsz", type=_positive, default=TRAIN.imgsz, help="(default: %(default)s)")
    tr.add_argument("--batch", type=_positive, default=TRAIN.batch, help="(default: %(default)s)")
    tr.add_argument("--seed", type=int, default=TRAIN.seed, help="(default: %(default)s)")
    tr.add_argument("--device", default=TRAIN.device, help="torch device (default: %(default)s)")
    tr.add_argument("--name", help="weights file name without .pt (default: <export>-<model>)")
    tr.add_argument("--out-dir", default=None,
                    help="where the weights go (default: models/ of the clone, else ./models)")
    tr.add_argument("--quiet", action="store_true", help="no trainer output")
    tr.set_defaults(command_name="train")

    ev = sub.add_parser(
        "evaluate",
        help="metrics, confusion matrix, PR curves and the merge study of models on a mission's reviewed frames",
        description="Evaluate one or more models (--model, repeatable: side by side on the same frames) against "
        "the reviewed frames of a mission. Each model runs as `harvest record` runs it: the tiles, tile imgsz, "
        "full-frame pass and merged box its card names, unless --tile, --tile-imgsz, --no-full-frame or "
        "--merge-box say otherwise; the report's first line says which settings came from a card. "
        "Writes report.md, report.json and PNG plots to --out.",
    )
    ev.add_argument("--model", action="append", required=True, help="local .pt weights (repeat to compare)")
    ev.add_argument("--mission", required=True)
    ev.add_argument("--out", help="report folder (default: <workspace>/evaluations/<mission>; for a catalogue "
                    "workspace, evaluations/<mission> of the current folder, or of $HARVEST_OUTPUT)")
    ev.add_argument("--imgsz", type=_positive, help=f"whole-frame inference size (default: {EVAL.imgsz}; an NCNN "
                    "export: the size it was exported for)")
    ev.add_argument("--device", default="cpu")
    _tile_options(ev)
    from harvest.merge.box_rules import BOX_RULES, DEFAULT_BOX_RULE

    ev.add_argument("--merge-box", choices=BOX_RULES, default=None,
                    help="the merged box the metrics use; the report compares every rule (default: what the model's "
                    f"card says, as harvest record uses it, else {DEFAULT_BOX_RULE})")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    _catalogue_workspace_option(ev)
    ev.set_defaults(command_name="evaluate")

    add_team_parsers(sub, _catalogue_workspace_option)
    add_queue_parser(sub, _catalogue_workspace_option, _positive)
    add_tracks_parser(sub, _catalogue_workspace_option)
    add_sync_parser(sub, _workspace_option, _positive)

    _model_parser(sub)

    classes = sub.add_parser("classes", help="list the taxonomy: ids, names, aliases, protected classes")
    classes.add_argument("--json", action="store_true", help="machine-readable output")
    classes.set_defaults(command_name="classes")
    return parser


def _model_parser(sub) -> None:
    from harvest.model.export import FORMATS

    model = sub.add_parser("model", help="model tools: export a .pt for inference on the drone (ONNX, OpenVINO, NCNN)",
                           description="Tools for trained models.")
    msub = model.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    exp = msub.add_parser(
        "export",
        help="export WEIGHTS (.pt) as ONNX, OpenVINO or NCNN next to it, with a model card, offline",
        description="Export WEIGHTS with Ultralytics' exporter, offline, next to the weights: X.onnx, X_openvino_model/ "
        "or X_ncnn_model/, with a card (source sha256, format, imgsz, classes, the source card's tile settings) that "
        "`harvest record --model` reads. A format whose converter is not installed is refused before anything is "
        "tried (Ultralytics would pip-install it): pip install -e '.[edge]'. ONNX and OpenVINO get dynamic shapes "
        "(they record the .pt's boxes at any --imgsz); NCNN takes its export size only.",
    )
    exp.add_argument("weights", metavar="WEIGHTS", help="a local .pt")
    exp.add_argument("--format", required=True, choices=FORMATS, help="onnx (ONNX Runtime), openvino (Intel CPUs), "
                     "ncnn (ARM boards)")
    exp.add_argument("--imgsz", type=_positive, default=None,
                     help="trace size, a multiple of 32; NCNN runs every pass at this size only (default: for NCNN "
                     "the tile size the model's card records at, e.g. 320 for the bundled SDS model; else 640)")
    exp.add_argument("--half", action="store_true",
                     help="FP16: OpenVINO (FP16 weights; OpenVINO may then compute in bf16/fp16, boxes can move "
                     "slightly) and NCNN (fp16 storage, for ARM); refused for ONNX on a CPU, where ONNX Runtime has "
                     "no FP16 kernels and runs slower")
    exp.add_argument("--int8", action="store_true",
                     help="INT8 (OpenVINO only; pip install -e '.[int8]'): NNCF post-training quantization, "
                     "calibrated on --data; the least exact form (the bundled model: mAP50 0.254 against 0.304 on "
                     "held-out frames; speed: README \"On the drone\")")
    exp.add_argument("--data", metavar="EXPORT",
                     help="with --int8: a `harvest export` (folder or data.yaml) to calibrate on, up to 300 images of "
                     "its train split; export tiles (--tile) for a tiled model (its full-frame pass then runs "
                     "uncalibrated sizes)")
    exp.add_argument("--device", default="cpu", help="torch device for the export (default: %(default)s)")
    exp.set_defaults(command_name="model-export")


def _telemetry_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--telemetry", metavar="LOG",
                   help="a MAVLink .tlog, a DataFlash .bin or a DJI .SRT: each frame gets the position at its time (a "
                   "video's frames by their place in the video for an .SRT; record finds a video's own .SRT beside "
                   "it without this)")
    p.add_argument("--offset", type=float, default=0.0,
                   help="seconds to add to frame times before the join, when camera and log clocks differ")
    p.add_argument("--hfov", type=float, help="camera horizontal field of view in degrees (default 82)")
    p.add_argument("--camera-pitch", type=float, help="camera pitch in degrees, -90 = straight down (default)")


def _merge_options(p: argparse.ArgumentParser, box_default: str | None = "") -> None:
    """``box_default`` None: the model card's rule, else the default (record); "": the default."""
    from harvest.merge.box_rules import BOX_RULES, DEFAULT_BOX_RULE

    p.add_argument(
        "--merge-threshold", type=_unit_interval, default=REC.merge_threshold,
        help="overlap at which two boxes are one object, in (0, 1] (default: %(default)s)",
    )
    default = DEFAULT_BOX_RULE if box_default == "" else box_default
    said = (f"the model card's recording.merge_box, else {DEFAULT_BOX_RULE}" if default is None
            else "%(default)s")
    p.add_argument(
        "--merge-box", choices=BOX_RULES, default=default,
        help="the merged box: enclose all members (the paper), the best member's box, the score-weighted mean, "
        "anchored (the weighted mean of the best box's shifted copies only: tight on boats), fuse (average "
        "shifted copies, enclose seam halves into their whole), or tiles (for tiled recording: enclose what the "
        "tiles found, the full frame's weighted box where no tile saw it; without a tile pass it is weighted) "
        f"(default: {said})",
    )
    if p.prog.endswith("merge"):
        p.add_argument(
            "--metric", choices=["ios", "both", "iou"], default="ios",
            help="overlap: intersection over the smaller box (ios), over the larger (both), or IoU (default: %(default)s)",
        )


def _tile_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tile", type=_not_negative, metavar="SIZE",
                   help="tiled inference for small objects: overlapping SIZE x SIZE tiles (e.g. 640) plus a full-frame "
                   "pass at --imgsz; frames no larger than a tile are not sliced; 0: whole frames (default: what the "
                   "model's card says it was trained for, else whole frames)")
    p.add_argument("--tile-overlap", type=float, default=REC.tile_overlap,
                   help="share of a tile its neighbour overlaps, 0 to 0.9 (default: %(default)s)")
    p.add_argument("--tile-imgsz", type=_positive, metavar="PX",
                   help="inference size of a tile (default: the model card's where its tiles are used, else the tile "
                   "size, full resolution)")
    p.add_argument("--no-full-frame", action="store_true", help="with --tile: skip the full-frame pass")
    p.add_argument("--tile-batch", type=_positive, metavar="N",
                   help="tiles per model call (default: 1 on a CPU, where batches measured slower; 16 on a GPU)")


def _workspace_option(p: argparse.ArgumentParser, catalogue: bool = False) -> None:
    """``catalogue``: the command also takes a catalogue's URL (harvest.workspace.open_mission)."""
    p.add_argument(
        "--workspace", metavar="DIR|URL" if catalogue else "DIR",
        help="where missions live (default: $HARVEST_WORKSPACE, else datasets/)" + (
            "; a catalogue: postgresql://USER@HOST/DB (no password in it: ~/.pgpass or PGPASSWORD)"
            if catalogue else ""),
    )


def _catalogue_workspace_option(p: argparse.ArgumentParser) -> None:
    _workspace_option(p, catalogue=True)


def _whole(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
    return value


def _positive(text: str) -> int:
    return _whole(text, 1)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def _not_negative(text: str) -> int:
    return _whole(text, 0)


def _unit_interval(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {value}")
    return value
