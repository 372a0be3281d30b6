"""Benchmark: the merge filter against a plain O(n^2) reference, SAHI's greedy NMM and supervision's NMM.

All methods run in this one process on the same synthetic scenes (harvest.synth.duplicate_scene:
clusters of jittered whole-object and part boxes of mixed classes, plus isolated boxes) with the same
rule: intersection over the smaller box >= 0.8, class-agnostic. Reported: median wall time, the ratio
of each competitor's time to ours, and each method's box count against the scene's true object count.

    make bench                      # everything (supervision at 100,000 boxes takes about a minute)
    .venv/bin/python bench/merge.py --sizes 1000 10000 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from harvest.merge.filter import merge_boxes
from harvest.merge.reference import merge_reference
from harvest.synth import duplicate_scene

FRAMES = {"640x640": (640, 640), "4000x3000": (4000, 3000)}
THRESHOLD = 0.8


def run_ours(scene):
    return len(merge_boxes(scene.boxes, scene.scores, scene.class_ids, threshold=THRESHOLD))


def run_reference(scene):
    return len(merge_reference(scene.boxes, scene.scores, scene.class_ids, threshold=THRESHOLD)[3])


def run_sahi(scene):
    from sahi.postprocess.combine import greedy_nmm

    preds = np.c_[scene.boxes, scene.scores, scene.class_ids].astype(np.float64)
    return len(greedy_nmm(preds, match_metric="IOS", match_threshold=THRESHOLD))


def run_supervision(scene):
    import supervision as sv

    det = sv.Detections(
        xyxy=scene.boxes.astype(np.float32), confidence=scene.scores.astype(np.float32), class_id=scene.class_ids
    )
    return len(det.with_nmm(threshold=THRESHOLD, class_agnostic=True, overlap_metric=sv.OverlapMetric.IOS))


METHODS = {"harvest": run_ours, "reference": run_reference, "sahi": run_sahi, "supervision": run_supervision}
# the O(n^2) methods get fewer repeats, and the plain reference is not run where it would take minutes
MAX_BOXES = {"reference": 10_000}
SLOW = {"reference", "supervision"}


def time_method(fn, scene, repeats):
    times, count = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        count = fn(scene)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), count


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    p.add_argument("--frames", nargs="+", default=list(FRAMES), choices=list(FRAMES))
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--repeats", type=int, default=5, help="runs per measurement; the median is reported")
    p.add_argument("--out", default="bench/results/merge.json")
    args = p.parse_args(argv)

    available = []
    for name in args.methods:
        try:
            METHODS[name](duplicate_scene(50, seed=0))  # warm up imports and caches
            available.append(name)
        except ImportError as exc:
            print(f"skip {name}: not installed ({exc}); `make bench` installs it", file=sys.stderr)

    rows = []
    print(f"{'frame':<10}{'boxes':>8}{'objects':>9}  " + "".join(f"{m:>24}" for m in available))
    for frame in args.frames:
        w, h = FRAMES[frame]
        for n in args.sizes:
            scene = duplicate_scene(n, w, h, seed=n)
            row = {"frame": frame, "boxes": n, "objects": scene.n_objects, "methods": {}}
            for name in available:
                if n > MAX_BOXES.get(name, n):
                    continue
                repeats = 1 if (name in SLOW and n >= 10_000) else args.repeats
                seconds, count = time_method(METHODS[name], scene, repeats)
                row["methods"][name] = {"seconds": seconds, "count": count, "repeats": repeats}
            rows.append(row)
            cells = []
            for name in available:
                r = row["methods"].get(name)
                if r is None:
                    cells.append(f"{'-':>24}")
                    continue
                extra = (r["count"] - scene.n_objects) / scene.n_objects
                cells.append(f"{r['seconds'] * 1000:>10.1f} ms {r['count']:>6} {extra:>+5.1%}")
            print(f"{frame:<10}{n:>8}{scene.n_objects:>9}  " + "".join(cells), flush=True)

    print("\nratios (competitor time / harvest time, same scene, same process):")
    for row in rows:
        ours = row["methods"].get("harvest")
        if not ours:
            continue
        parts = [
            f"{name} {r['seconds'] / ours['seconds']:.1f}x"
            for name, r in row["methods"].items()
            if name != "harvest"
        ]
        exact = "exact count" if ours["count"] == row["objects"] else f"count off by {ours['count'] - row['objects']}"
        print(f"  {row['frame']:<10}{row['boxes']:>8}: " + ", ".join(parts) + f"  (harvest: {exact})")

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"threshold": THRESHOLD, "rows": rows}, indent=2))
    print(f"\nwritten {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
