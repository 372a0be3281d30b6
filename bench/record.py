"""Benchmark: recording throughput, split into model time and everything else.

Records 1,000 and 10,000 small procedural frames with the bundled demo model (a real YOLO, on the
CPU) into fresh missions, in one process. Everything that is not ``detector.predict`` -- reading,
hashing, decoding, merging, writing originals and crops, committing the log -- is "the rest".
Targets: the rest stays below 10 % of the time, and the time per frame at 10,000 frames is within
1.5x of that at 1,000 (recording is linear in the number of frames). Reading, decoding and writing
run in background threads that overlap inference, so the honest second figure is also printed: the
whole recording against the model alone on the same (pre-decoded) frames, measured in this process.

The formats on real frames, against Ultralytics predict and SAHI: bench/record_cost.py (it takes
``calibration_export`` from here).

    make bench
    .venv/bin/python bench/record.py --sizes 1000 --imgsz 64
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

from harvest.classes import load_taxonomy
from harvest.media import decode_image
from harvest.model.demo import DEMO_WEIGHTS
from harvest.onboard.detect import YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="*", default=[1_000, 10_000])
    p.add_argument("--frame", type=int, nargs=2, default=[128, 96], metavar=("W", "H"))
    p.add_argument("--imgsz", type=int, default=128)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--model", type=Path, default=DEMO_WEIGHTS)
    p.add_argument("--out", default="bench/results/record.json")
    a = p.parse_args(argv)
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
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"sizes": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
