"""Benchmark: tiled recording of real 3840x2160 drone frames against the model calls it must make.

A tiled frame costs (tiles + 1) model calls: one per 640-px tile and one for the full frame. This
measures, in one process and on the same frames:

* the baseline: (tiles + 1) x the median time of one model call on one image (each tile of two
  frames called alone, and the full frame), which is what a user would pay calling the model tile
  by tile;
* tiled recording: ``harvest.onboard.recorder.Recorder`` with ``--tile``, everything included (reading and
  decoding the JPEG, batching the tiles, shifting boxes into frame coordinates, the merge, crops,
  originals and the log commit).

Target: recording adds at most 20 % over the baseline (batching pays; post-processing is not the
bottleneck, the SAHI complaint in sahi#414). The frames are the 4K SeaDronesSee frames in
../shared/realdata, recorded ``--repeat`` times each (as new frames: one pixel changed) so the
measurement is long enough to be stable.

    make bench
    .venv/bin/python bench/tiles.py --repeat 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

from harvest.classes import load_taxonomy
from harvest.model.demo import DEMO_WEIGHTS
from harvest.onboard.detect import YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.onboard.tiles import tile_windows
from harvest.store import MissionStore

ROOT = Path(__file__).resolve().parent.parent
IMAGES = ROOT.parent / "shared" / "realdata" / "seadronessee" / "val" / "images"


def four_k_frames(folder: Path, repeat: int) -> list[Path]:
    """The shared 3840x2160 frames, each written ``repeat`` times with its corner changed (new sha256)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for src in sorted(IMAGES.glob("*.jpg")):
        with Image.open(src) as im:
            if im.size != (3840, 2160):
                continue
            rgb = np.asarray(im.convert("RGB")).copy()
        for k in range(repeat):
            rgb[:8, :8] = (k * 20, k * 20, k * 20)
            path = folder / f"{src.stem}_{k:02d}.jpg"
            Image.fromarray(rgb).save(path, quality=95)
            out.append(path)
    return out


def median_call(detector, image: np.ndarray, n: int = 7) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        detector.predict([image])
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tile", type=int, default=640)
    p.add_argument("--imgsz", type=int, default=640, help="full-frame pass size")
    p.add_argument("--repeat", type=int, default=2, help="copies of each 4K frame to record")
    p.add_argument("--model", type=Path, default=DEMO_WEIGHTS)
    p.add_argument("--out", default="bench/results/tiles.json")
    a = p.parse_args(argv)
    if not IMAGES.is_dir():
        print(f"error: {IMAGES}: the shared real data is missing", file=sys.stderr)
        return 2
    taxonomy = load_taxonomy()
    with tempfile.TemporaryDirectory(prefix="harvest-bench-tiles-") as tmp:
        frames = four_k_frames(Path(tmp) / "frames", a.repeat)
        base = YoloDetector(a.model, conf=0.1, imgsz=a.imgsz)
        tiles = base.with_imgsz(a.tile)
        sample = [np.asarray(Image.open(f).convert("RGB")) for f in frames[:: a.repeat][:2]]
        windows = tile_windows(3840, 2160, a.tile)
        crops = [np.ascontiguousarray(im[y1:y2, x1:x2]) for im in sample for x1, y1, x2, y2 in windows]
        base.predict([sample[0]])
        tiles.predict([crops[0]])  # warm up both sizes
        n_tiles = len(windows)
        # one call per image: every tile of two frames (tiles with objects cost more than open water)
        t_tile = statistics.median(median_call(tiles, c, n=1) for c in crops)
        t_full = statistics.median(median_call(base, im, n=5) for im in sample)
        baseline = n_tiles * t_tile + t_full
        options = RecordOptions(conf=0.1, imgsz=a.imgsz, tile=a.tile, batch=2)
        store = MissionStore.create(Path(tmp) / "mission")
        detector = options.detector(base)
        summary = Recorder(store, detector, taxonomy, options).run(iter_source(str(Path(tmp) / "frames")))
        assert summary.frames == len(frames), summary.line()
    per_frame = summary.seconds / summary.frames
    row = {
        "frames": summary.frames, "tiles_per_frame": n_tiles, "model_calls": detector.calls,
        "one_tile_call_ms": 1000 * t_tile, "one_full_frame_call_ms": 1000 * t_full,
        "baseline_ms_per_frame": 1000 * baseline, "recorded_ms_per_frame": 1000 * per_frame,
        "model_ms_per_frame": 1000 * summary.model_seconds / summary.frames,
        "ratio": per_frame / baseline, "raw": summary.raw, "merged": summary.merged,
    }
    print(f"{summary.frames} frames of 3840x2160, {n_tiles} tiles + 1 full frame each: one tile call "
          f"{row['one_tile_call_ms']:.0f} ms, one full-frame call {row['one_full_frame_call_ms']:.0f} ms -> baseline "
          f"{row['baseline_ms_per_frame']:.0f} ms/frame; tiled recording {row['recorded_ms_per_frame']:.0f} ms/frame "
          f"(model {row['model_ms_per_frame']:.0f} ms) = {row['ratio']:.2f}x the baseline (target <= 1.20x); "
          f"{summary.raw} raw -> {summary.merged} merged")
    out = ROOT / a.out
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(row, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
