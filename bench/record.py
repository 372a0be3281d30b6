"""Benchmark: recording throughput, split into model time and everything else.

Records 1,000 and 10,000 small procedural frames with the bundled demo model (a real YOLO, on the
CPU) into fresh missions, in one process. Everything that is not ``detector.predict`` -- reading,
hashing, decoding, merging, writing originals and crops, committing the log -- is "the rest".
Targets: the rest stays below 10 % of the time, and the time per frame at 10,000 frames is within
1.5x of that at 1,000 (recording is linear in the number of frames). Reading, decoding and writing
run in background threads that overlap inference, so the honest second figure is also printed: the
whole recording against the model alone on the same (pre-decoded) frames, measured in this process.

Then the formats (issue 13): the same real frames (60 SeaDronesSee frames, whole) recorded with
the bundled real-footage model as PyTorch, ONNX and OpenVINO (``harvest model export``, made here
in a temporary folder), at imgsz 640 and 320, and as the bundled card records (640-px tiles at 320
plus the whole frame). Each against two baselines in this process: the
model alone on the same decoded frames, and the model reading its frames (read, decode, predict).
Targets: OpenVINO at least 2x PyTorch; recording adds less than 10 % over the model alone, for every
format.

    make bench
    .venv/bin/python bench/record.py --sizes 1000 --imgsz 64
    .venv/bin/python bench/record.py --sizes --formats-frames 30
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

import harvest.onboard.recorder as record_module
from harvest.classes import load_taxonomy
from harvest.media import decode_image
from harvest.model.demo import DEMO_WEIGHTS
from harvest.onboard.detect import YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.onboard.run import REAL_WEIGHTS, card_settings
from harvest.store import MissionStore
from harvest.synth import labelled_scene

REALDATA = Path(__file__).resolve().parent.parent.parent / "shared" / "realdata"


def make_frames(folder: Path, n: int, size: tuple[int, int], names: list[str]) -> None:
    """``n`` distinct JPEGs: 200 procedural scenes, each stamped with its index so no two are equal."""
    folder.mkdir(parents=True, exist_ok=True)
    bases = [np.asarray(labelled_scene(names, *size, seed=k, max_objects=3).image) for k in range(200)]
    for k in range(n):
        img = bases[k % len(bases)].copy()
        img[0, :16] = np.unpackbits(np.array([k], dtype=">u2").view(np.uint8))[:16, None] * 255
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="JPEG", quality=90)
        (folder / f"f{k:06d}.jpg").write_bytes(buf.getvalue())


def run(n: int, size, imgsz: int, batch: int, weights: Path, tmp: Path) -> dict:
    taxonomy = load_taxonomy()
    frames = tmp / f"frames_{n}"
    make_frames(frames, n, size, taxonomy.names)
    detector = YoloDetector(weights, conf=0.1, imgsz=imgsz)
    detector.predict([np.zeros((size[1], size[0], 3), np.uint8)] * batch)  # warm up
    # baseline in the same process: the model alone over the same frames, already decoded
    rgbs = [decode_image(p.read_bytes(), p.name).rgb for p in sorted(frames.iterdir())]  # the recorder's decoder
    t0 = time.perf_counter()
    for k in range(0, len(rgbs), batch):
        detector.predict(rgbs[k : k + batch])
    model_alone = time.perf_counter() - t0
    del rgbs
    store = MissionStore.create(tmp / f"mission_{n}")
    summary = Recorder(store, detector, taxonomy, RecordOptions(imgsz=imgsz, batch=batch)).run(
        iter_source(str(frames))
    )
    assert summary.frames == n, summary.line()
    rest = summary.seconds - summary.model_seconds
    return {
        "frames": n,
        "seconds": summary.seconds,
        "model_seconds": summary.model_seconds,
        "rest_seconds": rest,
        "rest_share": rest / summary.seconds,
        "model_alone_seconds": model_alone,
        "overhead_vs_model_alone": (summary.seconds - model_alone) / summary.seconds,
        "ms_per_frame": 1000 * summary.seconds / n,
        "raw": summary.raw,
        "merged": summary.merged,
        "commits": summary.commits,
        "log_mb": store.log_path.stat().st_size / 1e6,
    }


def calibration_export(frames: Path, out: Path, tile: int | None) -> Path:
    """What ``harvest export --tile`` would give an INT8 export to calibrate on: the frames (or, for a
    tiled model, their ``tile``-px tiles, as the recorder cuts them) as a YOLO train split; labels
    empty, calibration reads pixels only."""
    from harvest.media import encode_jpeg
    from harvest.onboard.tiles import tile_windows
    from harvest.yolo_format import data_yaml_text

    (out / "images" / "train").mkdir(parents=True)
    (out / "labels" / "train").mkdir(parents=True)
    for p in sorted(frames.iterdir()):
        rgb = decode_image(p.read_bytes(), p.name).rgb
        windows = tile_windows(rgb.shape[1], rgb.shape[0], tile) if tile else []
        for k, (x1, y1, x2, y2) in enumerate(windows or [(0, 0, rgb.shape[1], rgb.shape[0])]):
            (out / "images" / "train" / f"{p.stem}_{k}.jpg").write_bytes(encode_jpeg(rgb[y1:y2, x1:x2]))
            (out / "labels" / "train" / f"{p.stem}_{k}.txt").write_text("")
    (out / "data.yaml").write_text(data_yaml_text(out, load_taxonomy().names, ["train"]))
    return out


def run_formats(frames: Path, imgszs: list[int], formats: list[str], weights: Path, tmp: Path, batch: int,
                repeat: int, tiled: bool = True, workers: tuple[int, ...] = (record_module.DECODE_WORKERS,)
                ) -> list[dict]:
    """Recording against two baselines, per format and imgsz, best of ``repeat`` (the machine is shared).

    - *the model alone*: ``detector.predict`` over the same frames, already decoded by the decoder the
      recorder uses (so both hand the model the same arrays);
    - *the model reading its frames*: read, decode and predict in turn, what ``yolo predict
      source=frames/`` does and the least any recorder does.

    ``workers``: decode-worker counts, recorded in turn within each repeat (an A/B in one process);
    the first is the row's "record".

    With ``tiled``, the bundled model's own recording (its card: 640-px tiles at 320 plus the whole
    frame at 640) is timed too, for every format (exported at the tile size, dynamic shapes).
    """
    import shutil

    from harvest.model.export import export_model

    taxonomy = load_taxonomy()
    paths = sorted(frames.iterdir())
    rgbs = [decode_image(p.read_bytes(), p.name).rgb for p in paths]
    setups = [(imgsz, fmt, None) for imgsz in imgszs for fmt in formats]
    card = card_settings(weights, RecordOptions(imgsz=640, batch=batch))  # how the model's card records
    if tiled and card.tile:
        tiles = {"tile": card.tile, "tile_imgsz": card.tile_imgsz, "tile_overlap": card.tile_overlap}
        setups += [(640, fmt, tiles) for fmt in formats]
    rows, models = [], {}
    for imgsz, fmt, tiles in setups:
        export_imgsz = (tiles["tile_imgsz"] or tiles["tile"]) if tiles else imgsz  # tiled: exported at the tile size
        key = (export_imgsz, fmt, bool(tiles) and fmt.endswith("-int8"))  # INT8 calibrates on what it will see
        if key not in models:
            folder = tmp / f"models_{export_imgsz}_{fmt}_{key[2]}"
            folder.mkdir()
            source = folder / weights.name
            shutil.copy(weights, source)
            model, export_s = source, 0.0
            if fmt != "pt":  # "openvino-half": the --half export (FP16 weights, OpenVINO picks bf16 on AMX);
                # "openvino-int8": --int8, calibrated on the frames as the model sees them (tiles when tiled)
                data = (calibration_export(frames, folder / "calibration", card.tile if tiles else None)
                        if fmt.endswith("-int8") else None)
                result = export_model(source, fmt.split("-")[0], imgsz=export_imgsz, half=fmt.endswith("-half"),
                                      int8=data is not None, data=data)
                model, export_s = result.model, result.seconds
            models[key] = (model, export_s)
        model, export_s = models[key]
        options = RecordOptions(imgsz=imgsz, batch=batch, merge_box=card.merge_box if tiles else None, **(tiles or {}))
        detector = options.detector(YoloDetector(model, conf=0.1, imgsz=imgsz))
        detector.predict(rgbs[:batch])  # warm up (OpenVINO compiles a shape on first sight)
        alone, reading, summary, rest_share = [], [], None, 1.0
        by_workers: dict[int, list[float]] = {w: [] for w in workers}
        for k in range(repeat):
            t0 = time.perf_counter()
            for i in range(0, len(rgbs), batch):
                detector.predict(rgbs[i : i + batch])
            alone.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            for i in range(0, len(paths), batch):
                detector.predict([decode_image(p.read_bytes(), p.name).rgb for p in paths[i : i + batch]])
            reading.append(time.perf_counter() - t0)
            for w in workers:
                record_module.DECODE_WORKERS = w
                store = MissionStore.create(tmp / f"mission_{imgsz}_{fmt}_{bool(tiles)}_{k}_{w}")
                summary = Recorder(store, detector, taxonomy, options).run(iter_source(str(frames)))
                assert summary.frames == len(rgbs), summary.line()
                by_workers[w].append(summary.seconds)
                if w == workers[0] and summary.seconds <= min(by_workers[w]):  # of the best run
                    rest_share = (summary.seconds - summary.model_seconds) / summary.seconds
        record_module.DECODE_WORKERS = workers[0]
        recorded = by_workers[workers[0]]
        n = len(rgbs)
        label = f"{tiles['tile']} @ {tiles['tile_imgsz'] or tiles['tile']} + whole" if tiles else "whole"
        rows.append({"format": fmt, "imgsz": imgsz, "tiles": label,
                     "frames": n, "export_seconds": round(export_s, 2),
                     "record_seconds": min(recorded), "model_alone_seconds": min(alone),
                     "model_reading_seconds": min(reading),
                     "record_fps": n / min(recorded), "model_alone_fps": n / min(alone),
                     "model_reading_fps": n / min(reading),
                     "overhead_vs_model_alone": min(recorded) / min(alone) - 1.0,
                     "overhead_vs_model_reading": min(recorded) / min(reading) - 1.0,
                     "rest_share": rest_share,
                     "raw": summary.raw, "merged": summary.merged,
                     "record_fps_by_decode_workers": {w: n / min(v) for w, v in by_workers.items()}})
        r = rows[-1]
        print(f"{fmt:>13} @ {imgsz} {r['tiles']:>17}: record {r['record_fps']:5.2f} frames/s, model alone "
              f"{r['model_alone_fps']:5.2f}, reading its frames {r['model_reading_fps']:5.2f}; "
              f"{summary.raw} raw -> {summary.merged} merged", flush=True)
        if len(workers) > 1:
            print("    record frames/s by decode workers: " + ", ".join(
                f"{w}: {fps:.2f}" for w, fps in r["record_fps_by_decode_workers"].items()), flush=True)
    for r in rows:
        base = next(b for b in rows if (b["imgsz"], b["tiles"]) == (r["imgsz"], r["tiles"]) and b["format"] == "pt")
        r["speedup_vs_pytorch"] = r["record_fps"] / base["record_fps"]
    return rows


def decode_times(paths: list[Path], repeat: int = 3) -> dict:
    """ms per frame to decode the frames: harvest's decoder (OpenCV for complete JPEGs) against Pillow."""
    datas = [p.read_bytes() for p in paths]

    def best(fn) -> float:
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            for d in datas:
                fn(d)
            times.append(time.perf_counter() - t0)
        return 1000 * min(times) / len(datas)

    return {"harvest_ms": best(lambda d: decode_image(d, "frame.jpg")),
            "pillow_ms": best(lambda d: np.asarray(Image.open(io.BytesIO(d)).convert("RGB")))}


def formats_table(rows: list[dict]) -> str:
    lines = ["| format | imgsz | frames as | record frames/s | model alone | model reading its frames | "
             "recording adds (vs alone) | (vs reading) | non-model share | vs PyTorch | raw -> merged |",
             "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in rows:
        lines.append(f"| {r['format']} | {r['imgsz']} | {r['tiles']} | {r['record_fps']:.2f} | "
                     f"{r['model_alone_fps']:.2f} | {r['model_reading_fps']:.2f} | {r['overhead_vs_model_alone']:+.1%} | "
                     f"{r['overhead_vs_model_reading']:+.1%} | {r['rest_share']:.1%} | {r['speedup_vs_pytorch']:.2f}x | "
                     f"{r['raw']} -> {r['merged']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="*", default=[1_000, 10_000])
    p.add_argument("--frame", type=int, nargs=2, default=[128, 96], metavar=("W", "H"))
    p.add_argument("--imgsz", type=int, default=128)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--model", type=Path, default=DEMO_WEIGHTS)
    p.add_argument("--out", default="bench/results/record.json")
    p.add_argument("--formats-frames", type=int, default=60, help="real frames for the format runs (0: none)")
    p.add_argument("--no-tiled", dest="tiled", action="store_false", help="skip the tiled (bundled card) runs")
    p.add_argument("--formats", nargs="+", default=["pt", "onnx", "openvino", "openvino-half", "openvino-int8"],
                   help="pt, onnx, openvino, openvino-half (--half), openvino-int8 (--int8, calibrated on the "
                   "frames, tiled as the model records) (default: all)")
    p.add_argument("--formats-imgsz", type=int, nargs="*", default=[640, 320],
                   help="whole-frame sizes (none: only the tiled runs)")
    p.add_argument("--formats-model", type=Path, default=REAL_WEIGHTS)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--decode-workers", type=int, nargs="+", default=[record_module.DECODE_WORKERS],
                   help="frames the recorder decodes at once (default: %(default)s); several, e.g. 1 2: each "
                   "recorded in turn within every repeat of the format runs, an A/B in one process")
    a = p.parse_args(argv)
    record_module.DECODE_WORKERS = a.decode_workers[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="harvest-bench-record-") as tmp:
        for n in a.sizes:
            r = run(n, tuple(a.frame), a.imgsz, a.batch, a.model, Path(tmp))
            rows.append(r)
            print(
                f"{n:>7} frames: {r['seconds']:7.1f} s, {r['ms_per_frame']:6.2f} ms/frame, model {r['model_seconds']:6.1f} s, "
                f"rest {r['rest_seconds']:5.1f} s = {r['rest_share']:5.1%} of the time; {r['raw']} raw -> {r['merged']} "
                f"merged, {r['commits']} commits, log {r['log_mb']:.1f} MB; the model alone on the same frames: "
                f"{r['model_alone_seconds']:.1f} s, so recording adds {r['overhead_vs_model_alone']:.1%}",
                flush=True,
            )
    if len(rows) >= 2:
        ratio = rows[-1]["ms_per_frame"] / rows[0]["ms_per_frame"]
        print(f"time per frame at {rows[-1]['frames']} vs {rows[0]['frames']} frames: {ratio:.2f}x (target <= 1.5x)")
    if rows:
        shares = ", ".join(f"{r['rest_share']:.1%}" for r in rows)
        print(f"non-model share: {shares} (target < 10 %)")
    fmt_rows = []
    if a.formats_frames:
        images = sorted((REALDATA / "seadronessee" / "val" / "images").glob("*.jpg"))[: a.formats_frames]
        if not images:
            print(f"no SeaDronesSee frames under {REALDATA}: the per-format run needs ../shared/realdata "
                  "(skipped)", file=sys.stderr)
            a.formats_frames = 0
    if a.formats_frames:
        with tempfile.TemporaryDirectory(prefix="harvest-bench-formats-") as tmp:
            frames = Path(tmp) / "frames"
            frames.mkdir()
            for f in images:
                (frames / f.name).write_bytes(f.read_bytes())
            decode = decode_times(sorted(frames.iterdir()))
            print(f"decoding a frame: {decode['harvest_ms']:.1f} ms (harvest), {decode['pillow_ms']:.1f} ms (Pillow)")
            fmt_rows = run_formats(frames, a.formats_imgsz, a.formats, a.formats_model, Path(tmp), a.batch, a.repeat,
                                   a.tiled,
                                   tuple(a.decode_workers))
        print(f"\n{len(images)} SeaDronesSee frames, batch {a.batch}, best of {a.repeat}, decode workers "
              f"{a.decode_workers[0]} "
              f"(targets: OpenVINO >= 2x PyTorch; recording adds < 10 %)\n")
        print(formats_table(fmt_rows))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"sizes": rows, "formats": fmt_rows, "decode_workers": a.decode_workers,
                               **({"decode": decode} if a.formats_frames else {})}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
