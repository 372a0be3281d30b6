"""Benchmark: the mission log at real mission sizes (issue 12), 1,000 to 100,000 frames, in one process.

Each mission is written through the store with the layout of a recorded flight: 4 raw and 2 merged
boxes a frame, every other frame reviewed (its merged boxes accepted), and a distinct small JPEG as
each frame's original (ingest checks every original's sha256). Then, per size, what users do:

* **action**: the operator relabels a box in the app (``review.apply``), and another process that had
  the mission open sees it (a second store with its own caches: ``view()``, then the box). Median of
  ``--actions`` edits on frames spread over the mission.
* **open**: the app opens the mission and shows its first queue frame (a new store, cold caches:
  open, view, the review queue, the frame, its boxes).
* **record**: a recorder adds 100, then 600 new frames with a constant stand-in detector; its cost per
  frame without the detector (reading, hashing, merging, writing originals and crops, commits) is the
  difference of the two, and what is left is the cost of a run's start.
* **ingest** and **export**: the whole mission imported into a new workspace mission, and exported as
  a YOLO dataset; cost per frame.
* **disk**: bytes of the log (``log.json`` and ``log/``) per frame.

Targets: action under 50 ms at 100k and within 2x of 1k; open under 1 s at 100k; record flat within
1.5x; ingest and export within 1.5x per frame; disk no worse than 2.3 kB a frame.

    make bench
    .venv/bin/python bench/store.py --sizes 1000 10000          # quicker
    PYTHONPATH=<a checkout of the old store> python bench/store.py --sizes 1000 10000   # before
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from PIL import Image

if not os.environ.get("PYTHONPATH"):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from harvest import review  # noqa: E402
from harvest.accounts import LOCAL  # noqa: E402
from harvest.classes import load_taxonomy  # noqa: E402
from harvest.dataset.export import ExportOptions, export_dataset  # noqa: E402
from harvest.dataset.ingest import ingest  # noqa: E402
from harvest.media import sha256_bytes  # noqa: E402
from harvest.onboard.detect import RawDetections  # noqa: E402
from harvest.onboard.recorder import Recorder, iter_source  # noqa: E402
from harvest.store import MissionStore  # noqa: E402
from harvest.types import Detection, Frame, FrameStatus, Kind, Status  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
NAMES = ["boat", "ship", "buoy", "swimmer", "drowning_person", "garbage"]


class ConstantDetector:
    """Four raw boxes a frame (three that merge, one alone): the model's cost is left out on purpose."""

    names = NAMES

    def predict(self, images):
        boxes = np.array([[10, 10, 40, 30], [11, 10, 40, 31], [15, 12, 35, 28], [0, 0, 6, 5]], dtype=float)
        return [RawDetections(boxes, np.array([0.6, 0.4, 0.3, 0.2]), np.array([0, 1, 0, 2])) for _ in images]


def field(record, name: str):
    """A record's field: typed records today, dicts in harvest before issue 12 (for the "before" runs)."""
    return getattr(record, name) if hasattr(record, name) else record[name]


def tiny_jpeg(rng: np.random.Generator) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)).save(buf, "JPEG", quality=70)
    return buf.getvalue()


def build(root: Path, n: int) -> list[str]:
    """The mission; returns the det_ids of its pending merged boxes (what the operator edits)."""
    store = MissionStore.create(root)
    rng = np.random.default_rng(n)
    pending: list[str] = []
    chunk = 5_000  # as a recorder commits: in batches
    for start in range(0, n, chunk):
        with store.transaction() as tx:
            for k in range(start, min(n, start + chunk)):
                data = tiny_jpeg(rng)
                fid = sha256_bytes(data)
                (store.root / "originals" / f"{fid}.jpg").write_bytes(data)
                reviewed = k % 2 == 1
                tx.add_frame(Frame(frame_id=fid, original=f"originals/{fid}.jpg", source_names=(f"flight/f{k:06d}.jpg",),
                                   width=32, height=24, status=FrameStatus.REVIEWED if reviewed else FrameStatus.PENDING))
                raws = [str(uuid.uuid4()) for _ in range(4)]
                dets = [Detection(det_id=r, frame_id=fid, box=(10.0 + i, 10.0, 20.0, 16.0), class_id=i % 2,
                                  class_name=NAMES[i % 2], score=0.1 + 0.2 * i, kind=Kind.RAW)
                        for i, r in enumerate(raws)]
                status = Status.ACCEPTED if reviewed else Status.PENDING
                dets.append(Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=(10.0, 10.0, 23.0, 16.0), class_id=0,
                                      class_name="boat", score=0.7, kind=Kind.MERGED, members=tuple(raws[:3]),
                                      class_scores={"boat": 0.5, "ship": 0.3}, status=status))
                dets.append(Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=(2.0, 3.0, 8.0, 9.0), class_id=3,
                                      class_name="swimmer", score=(k % 97) / 100, kind=Kind.MERGED,
                                      members=(raws[3],), class_scores={"swimmer": 0.3}, status=status))
                tx.add_detections(dets)
                if not reviewed:
                    pending.append(dets[-2].det_id)
    return pending


def log_bytes(root: Path) -> int:
    total = (root / "log.json").stat().st_size
    if (root / "log").is_dir():
        total += sum(p.stat().st_size for p in (root / "log").iterdir())
    return total


def time_open(root: Path, taxonomy) -> float:
    t0 = time.perf_counter()
    store = MissionStore.open(root)
    view = store.view()
    queue = review.review_queue(store, taxonomy, min_reviewed=10**9)
    frame = view.frame(queue[0].frame_id)
    review.open_boxes(view, field(frame, "frame_id"))
    view.detections(field(frame, "frame_id"), kind="raw")
    view.counts()
    return time.perf_counter() - t0


def time_actions(root: Path, det_ids: list[str], taxonomy, count: int) -> tuple[float, float]:
    app, other = MissionStore.open(root), MissionStore.open(root)
    app.view(), other.view().counts()  # both had the mission open
    ship = taxonomy.resolve("ship")
    picks = [det_ids[int(k)] for k in np.linspace(0, len(det_ids) - 1, count)]
    edits, seen = [], []
    for det_id in picks:
        t0 = time.perf_counter()
        review.apply(app, review.relabel, det_id, ship, taxonomy, user=LOCAL)
        t1 = time.perf_counter()
        got = other.view().detection(det_id)
        t2 = time.perf_counter()
        assert field(got, "class_name") == "ship", got
        edits.append(t1 - t0)
        seen.append(t2 - t1)
    return statistics.median(edits), statistics.median(seen)


def time_record(root: Path, tmp: Path, taxonomy, short: int = 100, long: int = 600) -> tuple[float, float]:
    """(seconds per frame, seconds per run): two recordings of ``short`` and ``long`` new frames, the
    model left out; the per-frame cost is their difference, the rest is what a run costs once (its
    start reads the digests, to know which frames the mission has)."""
    rest = []
    for k, frames in enumerate((short, long)):
        folder = tmp / f"new-{root.name}-{k}"
        folder.mkdir()
        rng = np.random.default_rng(1000 * k + len(root.name))
        for i in range(frames):
            (folder / f"n{i:05d}.jpg").write_bytes(tiny_jpeg(rng))
        os.sync()  # the frames written above are not the recorder's to flush
        summary = Recorder(MissionStore.open(root), ConstantDetector(), taxonomy).run(iter_source(str(folder)))
        assert summary.frames == frames, summary.line()
        rest.append(summary.seconds - summary.model_seconds)
    per_frame = (rest[1] - rest[0]) / (long - short)
    return per_frame, rest[0] - short * per_frame


def time_ingest(root: Path, tmp: Path, taxonomy) -> float:
    t0 = time.perf_counter()
    summary = ingest(root, tmp / "ws" / f"copy-{root.name}", taxonomy)
    assert summary.frames > 0, summary
    return (time.perf_counter() - t0) / summary.frames


def time_export(root: Path, tmp: Path, taxonomy) -> float:
    t0 = time.perf_counter()
    summary = export_dataset([MissionStore.open(root)], tmp / f"export-{root.name}", taxonomy, ExportOptions())
    return (time.perf_counter() - t0) / max(1, sum(summary.images.values()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    ap.add_argument("--actions", type=int, default=15, help="edits timed per size")
    ap.add_argument("--out", type=Path, default=RESULTS / "store.json")
    args = ap.parse_args(argv)
    taxonomy = load_taxonomy()
    rows = []
    with tempfile.TemporaryDirectory(prefix="harvest-bench-store-") as tmp_name:
        tmp = Path(tmp_name)
        for n in args.sizes:
            root = tmp / f"m{n}"
            t0 = time.perf_counter()
            pending = build(root, n)
            os.sync()  # what the build wrote reaches the disk before anything is timed
            row = {"frames": n, "build_s": time.perf_counter() - t0, "log_bytes_per_frame": log_bytes(root) / n}
            row["open_ms"] = 1000 * time_open(root, taxonomy)
            edit, seen = time_actions(root, pending, taxonomy, args.actions)
            row["action_ms"], row["action_commit_ms"], row["action_seen_ms"] = 1000 * (edit + seen), 1000 * edit, 1000 * seen
            per_frame, per_run = time_record(root, tmp, taxonomy)
            row["record_ms_per_frame"], row["record_start_s"] = 1000 * per_frame, per_run
            row["ingest_ms_per_frame"] = 1000 * time_ingest(root, tmp, taxonomy)
            row["export_ms_per_frame"] = 1000 * time_export(root, tmp, taxonomy)
            rows.append(row)
            print(f"{n:>7} frames: action {row['action_ms']:7.1f} ms (commit {row['action_commit_ms']:.1f}, "
                  f"seen {row['action_seen_ms']:.1f}) | open {row['open_ms']:7.0f} ms | record "
                  f"{row['record_ms_per_frame']:.2f} ms/frame + {row['record_start_s']:.2f} s a run | ingest {row['ingest_ms_per_frame']:.2f} | export "
                  f"{row['export_ms_per_frame']:.2f} ms/frame | log {row['log_bytes_per_frame']:.0f} B/frame "
                  f"(built in {row['build_s']:.0f} s)", flush=True)
    first, last = rows[0], rows[-1]
    ratios = {k: last[k] / first[k] for k in ("action_ms", "open_ms", "record_ms_per_frame", "ingest_ms_per_frame",
                                              "export_ms_per_frame")}
    print(f"{last['frames']:,} vs {first['frames']:,} frames: " + ", ".join(f"{k} {v:.2f}x" for k, v in ratios.items()))
    print("targets: action < 50 ms and <= 2x; open < 1000 ms; record, ingest, export <= 1.5x; log <= 2300 B/frame")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"rows": rows, "ratios": ratios}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
