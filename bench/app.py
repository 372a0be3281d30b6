"""Benchmark: what the operator waits for on the review page (Streamlit AppTest), at 1,000, 10,000
and 50,000 frames: an edit (a relabel, committed through harvest.review as the page does), then the
page drawn again with the next state. A rerun with no edit would only time the caches.

Missions are written straight through the store (4 raw + 2 merged boxes per frame, one shared real
image file as every frame's original, since only the shown frame's pixels are ever read). Target:
median edit + rerun under 300 ms, and 50,000 frames within 1.5x of 1,000 frames.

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

from harvest.accounts import LOCAL  # noqa: E402
from harvest.store import MissionStore  # noqa: E402
from harvest.synth import labelled_scene  # noqa: E402
from harvest.types import Detection, Frame, Kind  # noqa: E402


def build_mission(root: Path, n: int) -> list[str]:
    """The mission; returns the det_ids of its merged boat boxes (what the timed edits relabel)."""
    store = MissionStore.create(root)
    picture = store.root / "originals" / "shared.jpg"
    labelled_scene(["boat", "swimmer"], 640, 480, seed=1).image.save(picture, quality=90)
    boats = []
    for start in range(0, n, 5_000):
        with store.transaction() as tx:
            boats += _add_frames(tx, range(start, min(n, start + 5_000)))
    return boats


def _add_frames(tx, ks) -> list[str]:
    boats = []
    for k in ks:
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
        boats.append(dets[-2].det_id)
    return boats


def edit_times(workspace: Path, mission: str, boats: list[str], runs: int) -> list[float]:
    """Seconds from a relabel to the page drawn again, ``runs`` times on frames across the mission."""
    from streamlit.testing.v1 import AppTest

    from harvest import review
    from harvest.classes import load_taxonomy

    os.environ["HARVEST_WORKSPACE"] = str(workspace)
    at = AppTest.from_file(str(ROOT / "app" / "page_review.py"), default_timeout=60)
    at.query_params["mission"] = mission
    at.run()  # the first run opens the mission
    assert not at.exception, at.exception
    store, taxonomy = MissionStore.open(workspace / "missions" / mission), load_taxonomy()
    ship = taxonomy.resolve("ship")
    times = []
    for k in range(runs):
        det_id = boats[(k * 7919) % len(boats)]
        t0 = time.perf_counter()
        review.apply(store, review.relabel, det_id, ship, taxonomy, user=LOCAL)
        at.run()
        times.append(time.perf_counter() - t0)
    assert not at.exception, at.exception
    return times


def main() -> int:
    rows = []
    with tempfile.TemporaryDirectory(prefix="harvest-bench-app-") as tmp:
        ws = Path(tmp)
        for n in (1_000, 10_000, 50_000):
            boats = build_mission(ws / "missions" / f"m{n}", n)
            times = edit_times(ws, f"m{n}", boats, runs=15)
            med = statistics.median(times)
            rows.append({"frames": n, "median_ms": 1000 * med, "min_ms": 1000 * min(times)})
            print(f"{n:>6} frames: a relabel and the page again, median {1000 * med:6.1f} ms "
                  f"(min {1000 * min(times):.1f} ms, {len(times)} edits; target < 300 ms)", flush=True)
    ratio = rows[-1]["median_ms"] / rows[0]["median_ms"]
    print(f"{rows[-1]['frames']:,} vs 1,000 frames: {ratio:.2f}x (target <= 1.5x)")
    out = ROOT / "bench" / "results" / "app.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "ratio": ratio}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
