"""Benchmark: the review page's rerun time (Streamlit AppTest) on missions of 1,000 and 5,000 frames.

Missions are written straight through the store (4 raw + 2 merged boxes per frame, one shared real
image file as every frame's original, since only the shown frame's pixels are ever read). Target:
median rerun under 300 ms, and 5,000 frames within 1.5x of 1,000 frames.

    make bench
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harvest.store import MissionStore  # noqa: E402
from harvest.synth import labelled_scene  # noqa: E402
from harvest.types import Detection, Frame, Kind  # noqa: E402


def build_mission(root: Path, n: int) -> None:
    store = MissionStore.create(root)
    picture = store.root / "originals" / "shared.jpg"
    labelled_scene(["boat", "swimmer"], 640, 480, seed=1).image.save(picture, quality=90)
    with store.transaction() as tx:
        for k in range(n):
            fid = f"{k:064x}"
            tx.add_frame(Frame(frame_id=fid, original="originals/shared.jpg", source_names=(f"f{k}.jpg",),
                               width=640, height=480))
            raws = [str(uuid.uuid4()) for _ in range(4)]
            dets = [Detection(det_id=r, frame_id=fid, box=(100.0 + i, 100.0, 200.0, 160.0), class_id=i % 2,
                              class_name=["boat", "ship"][i % 2], score=0.1 + 0.2 * i, kind=Kind.RAW)
                    for i, r in enumerate(raws)]
            dets.append(Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=(100.0, 100.0, 203.0, 160.0),
                                  class_id=0, class_name="boat", score=0.7, kind=Kind.MERGED, members=tuple(raws[:3]),
                                  class_scores={"boat": 0.5, "ship": 0.3}))
            dets.append(Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=(400.0, 300.0, 420.0, 330.0),
                                  class_id=3, class_name="swimmer", score=(k % 97) / 100, kind=Kind.MERGED,
                                  members=(raws[3],), class_scores={"swimmer": 0.3}))
            tx.add_detections(dets)


def rerun_times(workspace: Path, mission: str, runs: int) -> list[float]:
    from streamlit.testing.v1 import AppTest

    os.environ["HARVEST_WORKSPACE"] = str(workspace)
    at = AppTest.from_file(str(ROOT / "app" / "page_review.py"), default_timeout=60)
    at.query_params["mission"] = mission
    at.run()  # the first run parses the log and fills the caches
    assert not at.exception, at.exception
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        at.run()
        times.append(time.perf_counter() - t0)
    assert not at.exception, at.exception
    return times


def main() -> int:
    rows = []
    with tempfile.TemporaryDirectory(prefix="harvest-bench-app-") as tmp:
        ws = Path(tmp)
        for n in (1_000, 5_000):
            build_mission(ws / "missions" / f"m{n}", n)
            times = rerun_times(ws, f"m{n}", runs=15)
            med = statistics.median(times)
            rows.append({"frames": n, "median_ms": 1000 * med, "min_ms": 1000 * min(times)})
            print(f"{n:>6} frames: review page rerun median {1000 * med:6.1f} ms (min {1000 * min(times):.1f} ms, "
                  f"{len(times)} reruns; target < 300 ms)", flush=True)
    ratio = rows[1]["median_ms"] / rows[0]["median_ms"]
    print(f"5,000 vs 1,000 frames: {ratio:.2f}x (target <= 1.5x)")
    out = ROOT / "bench" / "results" / "app.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "ratio": ratio}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
