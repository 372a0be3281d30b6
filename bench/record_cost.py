"""Benchmark: what recording costs against what a user would run instead (issue 19, part 3).

For each format (PyTorch, ONNX, OpenVINO, OpenVINO --half, OpenVINO --int8), on the same real
SeaDronesSee frames, in one process, best of ``--repeat``:

- whole frames at each ``--imgsz``: *Ultralytics predict* on the files (``YOLO(model).predict`` over the
  file paths, reading and decoding them itself, at the recorder's batch);
- tiled with the bundled card's tiles (640 px, overlap 0.2, at imgsz 320, its ``tiles`` box) and a
  whole-frame pass: *SAHI* ``get_sliced_prediction`` on each file with the same model, tiles and
  overlap, its defaults otherwise. SAHI runs every pass at one size, so both run the whole frame at
  320 here (the card's own recording runs it at 640);
- *the model alone* on frames already decoded (the least any tool can cost);
- ``harvest record`` with crops on board (whole decode, a JPEG per merged box written on board);
- ``harvest record`` with crops on the ground (the default: no crops on board, and a whole-frame
  run decodes large frames reduced, harvest.media.decode_image ``at_least``).

Target: recording (the merge and the mission log included) within +10 % of the baseline's time for
every format. Frames/s are wall time, best of the repeats, interleaved; CPU ms a frame is this
process's CPU time (every thread), which a busy machine moves far less than wall time. README "On the drone" prints the table this writes.

    make bench
    .venv/bin/python bench/record_cost.py --frames 40 --repeat 2
    .venv/bin/python bench/record_cost.py --formats pt openvino-half --imgsz 640
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from harvest.classes import load_taxonomy
from harvest.media import decode_image
from harvest.onboard.detect import YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.onboard.run import REAL_WEIGHTS, card_settings
from harvest.store import MissionStore

sys.path.insert(0, str(Path(__file__).resolve().parent))
from record import REALDATA, calibration_export  # noqa: E402  (the format runs' INT8 calibration set)

LABELS = {"pt": "PyTorch", "onnx": "ONNX", "openvino": "OpenVINO", "openvino-half": "OpenVINO `--half`",
          "openvino-int8": "OpenVINO `--int8`"}


def export_for(weights: Path, fmt: str, imgsz: int, frames: Path, tile: int | None, tmp: Path) -> Path:
    """The model in ``fmt``, exported as `harvest model export` does (INT8 calibrated on what it sees)."""
    from harvest.model.export import export_model

    folder = tmp / f"model_{fmt}_{imgsz}_{tile}"
    folder.mkdir()
    source = folder / weights.name
    shutil.copy(weights, source)
    if fmt == "pt":
        return source
    data = calibration_export(frames, folder / "calibration", tile) if fmt.endswith("-int8") else None
    return export_model(source, fmt.split("-")[0], imgsz=imgsz, half=fmt.endswith("-half"),
                        int8=data is not None, data=data).model


def ultralytics_predict(model: Path, paths: list[Path], imgsz: int, batch: int):
    """Ultralytics' own predict over the files: what `yolo predict source=frames/` runs."""
    from ultralytics import YOLO

    yolo = YOLO(str(model), task="detect")
    yolo.predict([str(paths[0])], conf=0.1, imgsz=imgsz, verbose=False, device="cpu")  # load, compile

    def run() -> int:
        found = 0
        for result in yolo.predict([str(p) for p in paths], conf=0.1, imgsz=imgsz, batch=batch, stream=True,
                                   verbose=False, device="cpu"):
            found += len(result.boxes)
        return found
    return run


def sahi_sliced(model: Path, paths: list[Path], tile: int, tile_imgsz: int, overlap: float):
    """SAHI's sliced prediction with its defaults (GREEDYNMM, IOS 0.5, per class, a whole-frame pass)."""
    from sahi import AutoDetectionModel
    from sahi.predict import get_sliced_prediction

    sahi_model = AutoDetectionModel.from_pretrained(model_type="ultralytics", model_path=str(model),
                                                    confidence_threshold=0.1, device="cpu", image_size=tile_imgsz)

    def run() -> int:
        found = 0
        for p in paths:
            result = get_sliced_prediction(str(p), sahi_model, slice_height=tile, slice_width=tile,
                                           overlap_height_ratio=overlap, overlap_width_ratio=overlap, verbose=0)
            found += len(result.object_prediction_list)
        return found
    get_sliced_prediction(str(paths[0]), sahi_model, slice_height=tile, slice_width=tile, verbose=0)  # load, compile
    return run


def timed(fn) -> tuple[float, float, object]:
    """(wall seconds, CPU seconds of this process, all its threads, result) of one call.

    Both are kept: wall time is what the drone feels; CPU time is the work done, which another
    process on the same cores (a shared bench machine) barely moves."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - w0, time.process_time() - c0, out


def row(fmt: str, imgsz: int, tiles: dict | None, frames: Path, weights: Path, tmp: Path, batch: int,
        repeat: int) -> dict:
    """One table row: the baseline, the model alone and both recordings, interleaved per repeat."""
    taxonomy = load_taxonomy()
    paths = sorted(frames.iterdir())
    export_imgsz = (tiles["tile_imgsz"] or tiles["tile"]) if tiles else imgsz
    model = export_for(weights, fmt, export_imgsz, frames, tiles["tile"] if tiles else None, tmp)
    detector = YoloDetector(model, conf=0.1, imgsz=imgsz)
    card = card_settings(weights, RecordOptions(imgsz=imgsz, batch=batch))
    base_opts = RecordOptions(imgsz=imgsz, batch=batch, merge_box=card.merge_box if tiles else None, **(tiles or {}))
    detector = base_opts.detector(detector)
    baseline = (sahi_sliced(model, paths, tiles["tile"], tiles["tile_imgsz"] or tiles["tile"], tiles["tile_overlap"])
                if tiles else ultralytics_predict(model, paths, imgsz, batch))
    rgbs = [decode_image(p.read_bytes(), p.name).rgb for p in paths]
    detector.predict(rgbs[:batch])  # warm up (OpenVINO compiles a shape on first sight)

    def alone() -> None:
        for i in range(0, len(rgbs), batch):
            detector.predict(rgbs[i : i + batch])

    runs: dict[str, list] = {"baseline": [], "alone": [], "onboard": [], "ground": []}
    summaries = {}
    for k in range(repeat):
        runs["baseline"].append(timed(baseline))
        runs["alone"].append(timed(alone))
        for crops in ("onboard", "ground"):
            store = MissionStore.create(tmp / f"mission_{fmt}_{imgsz}_{bool(tiles)}_{crops}_{k}")
            options = replace(base_opts, crops=crops)
            runs[crops].append(timed(lambda: Recorder(store, detector, taxonomy, options).run(  # noqa: B023
                iter_source(str(frames)))))
            summary = runs[crops][-1][2]
            assert summary.frames == len(paths), summary.line()
            summaries[crops] = summary
    best = {name: min(w for w, _, _ in v) for name, v in runs.items()}
    cpu = {name: min(c for _, c, _ in v) for name, v in runs.items()}
    n = len(paths)
    label = f"{tiles['tile']}-px tiles + whole" if tiles else "whole"
    out = {"format": fmt, "imgsz": imgsz, "frames_as": label, "frames": n,
           "baseline": "SAHI get_sliced_prediction" if tiles else "Ultralytics predict",
           "baseline_boxes": runs["baseline"][0][2],
           **{f"{name}_fps": n / t for name, t in best.items()},
           **{f"{name}_cpu_ms": 1000 * t / n for name, t in cpu.items()},
           "onboard_vs_baseline": best["onboard"] / best["baseline"] - 1,
           "ground_vs_baseline": best["ground"] / best["baseline"] - 1,
           "onboard_cpu_vs_baseline": cpu["onboard"] / cpu["baseline"] - 1,
           "ground_cpu_vs_baseline": cpu["ground"] / cpu["baseline"] - 1,
           "raw_merged": {c: (s.raw, s.merged) for c, s in summaries.items()}}
    print(f"{fmt:>13} @ {imgsz} {label:>17}: {out['baseline']} {out['baseline_fps']:6.2f} frames/s, model alone "
          f"{out['alone_fps']:6.2f}, record crops on board {out['onboard_fps']:6.2f} "
          f"({out['onboard_vs_baseline']:+.1%}), on the ground {out['ground_fps']:6.2f} "
          f"({out['ground_vs_baseline']:+.1%}); CPU ms a frame: {out['baseline_cpu_ms']:.0f} / "
          f"{out['alone_cpu_ms']:.0f} / {out['onboard_cpu_ms']:.0f} ({out['onboard_cpu_vs_baseline']:+.1%}) / "
          f"{out['ground_cpu_ms']:.0f} ({out['ground_cpu_vs_baseline']:+.1%})", flush=True)
    return out


def _vs(share: float) -> str:
    text = f"{share:+.0%}"
    return f"**{text}**" if share <= 0.10 else text


def table(rows: list[dict]) -> str:
    lines = ["| format | imgsz | frames as | model alone (decoded frames) | baseline: Ultralytics predict / SAHI | "
             "record, crops on board | record, crops on the ground | time vs baseline (on board / ground) | "
             "CPU ms a frame: baseline / on board / ground | CPU vs baseline (on board / ground) |",
             "| --- | ---: | --- | ---: | ---: | ---: | ---: | --- | --- | --- |"]
    for r in rows:
        peer = "SAHI" if r["baseline"].startswith("SAHI") else "predict"
        lines.append(f"| {LABELS.get(r['format'], r['format'])} | {r['imgsz']} | {r['frames_as']} | "
                     f"{r['alone_fps']:.2f} | {r['baseline_fps']:.2f} ({peer}) | {r['onboard_fps']:.2f} | "
                     f"{r['ground_fps']:.2f} | {_vs(r['onboard_vs_baseline'])} / {_vs(r['ground_vs_baseline'])} | "
                     f"{r['baseline_cpu_ms']:.0f} / {r['onboard_cpu_ms']:.0f} / {r['ground_cpu_ms']:.0f} | "
                     f"{_vs(r['onboard_cpu_vs_baseline'])} / {_vs(r['ground_cpu_vs_baseline'])} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=40,
                   help="real SeaDronesSee frames per row, every k-th of the 160 (at least 30; default: %(default)s)")
    p.add_argument("--formats", nargs="+", default=list(LABELS), choices=list(LABELS))
    p.add_argument("--imgsz", type=int, nargs="*", default=[640, 320], help="whole-frame sizes (none: tiled only)")
    p.add_argument("--no-tiled", dest="tiled", action="store_false", help="skip the tiled rows")
    p.add_argument("--model", type=Path, default=REAL_WEIGHTS)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--out", default="bench/results/record_cost.json")
    a = p.parse_args(argv)
    every = sorted((REALDATA / "seadronessee" / "val" / "images").glob("*.jpg"))
    images = every[:: max(1, len(every) // a.frames)][: a.frames]  # spread: the data's mix of cameras
    if not images:
        print(f"no SeaDronesSee frames under {REALDATA}: this benchmark needs ../shared/realdata", file=sys.stderr)
        return 2
    card = card_settings(a.model, RecordOptions())
    tiles = ({"tile": card.tile, "tile_imgsz": card.tile_imgsz, "tile_overlap": card.tile_overlap}
             if a.tiled and card.tile else None)
    # tiled: the whole-frame pass at the tile imgsz too, as SAHI runs it (it takes one size; the card's
    # own recording runs the whole frame at 640, a cost SAHI cannot be asked for)
    setups = [(imgsz, None) for imgsz in a.imgsz] + ([(tiles["tile_imgsz"] or tiles["tile"], tiles)] if tiles else [])
    rows = []
    with tempfile.TemporaryDirectory(prefix="harvest-bench-cost-") as tmp:
        frames = Path(tmp) / "frames"
        frames.mkdir()
        for f in images:
            shutil.copy(f, frames / f.name)
        sizes = sorted({decode_image(f.read_bytes(), f.name).rgb.shape[1::-1] for f in images})
        print(f"{len(images)} SeaDronesSee frames ({', '.join(f'{w}x{h}' for w, h in sizes)}), batch {a.batch}, "
              f"best of {a.repeat}; target: recording within +10 % of the baseline", flush=True)
        for imgsz, tile_setup in setups:
            for fmt in a.formats:
                rows.append(row(fmt, imgsz, tile_setup, frames, a.model, Path(tmp), a.batch, a.repeat))
    print("\n" + table(rows))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
