"""Benchmark: `harvest sync` of one mission folder into a catalogue, first run, unchanged run, one review.

The mission is built from the shared SeaDronesSee's 160 real frames, recorded once by the stand-in that
fires their ground-truth boxes (tests.helpers.LabelDetector), then replicated under new ids up to
``--frames``: each copy's original is the real JPEG with a comment after its start marker (the same
pixels, other bytes, so another sha256 and another file for the file store), its boxes new uuids. The
catalogue is a PostgreSQL server this script starts and stops (tests/pg.py), or ``--to URL``.

Each run is the command a station runs, timed from outside (Python's start included):

    harvest sync MISSION_DIR --to URL --files DIR --quiet

* **first**: into an empty catalogue: the schema, every record, every original copied and checked;
* **again**: nothing changed (the target: under 2 s whatever the size);
* **one review**: a box relabelled and its frame accepted in the folder, then a sync.

    .venv/bin/python bench/sync.py --frames 2000
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harvest import review  # noqa: E402
from harvest.accounts import User  # noqa: E402
from harvest.classes import load_taxonomy  # noqa: E402
from harvest.media import sha256_bytes  # noqa: E402
from harvest.onboard.recorder import Recorder, iter_source  # noqa: E402
from harvest.store import MissionStore  # noqa: E402
from harvest.types import Kind  # noqa: E402
from tests.helpers import LabelDetector  # noqa: E402
from tests.pg import PgServer, find_bin  # noqa: E402

SDS = ROOT.parent / "shared" / "realdata" / "seadronessee" / "val"
RESULTS = ROOT / "bench" / "results"
TAX = load_taxonomy()


def build(work: Path, frames: int) -> MissionStore:
    base = MissionStore.create(work / "base" / "missions" / "base")
    names = sorted(p.name for p in (SDS / "images").iterdir())
    Recorder(base, LabelDetector([SDS / "labels" / (n.rsplit(".", 1)[0] + ".txt") for n in names]), TAX).run(
        iter_source(str(SDS / "images")))
    view = base.view()
    real = [(f, view.detections(f.frame_id)) for f in view.frames()]
    store = MissionStore.create(work / "ws" / "missions" / "bench", name="bench")
    made, copy = 0, 0
    while made < frames:
        with store.transaction() as tx:
            for frame, dets in real[: frames - made]:
                data = (base.root / frame.original).read_bytes()
                if copy:
                    note = b"bench copy %06d" % copy
                    data = data[:2] + b"\xff\xfe" + (len(note) + 2).to_bytes(2, "big") + note + data[2:]
                sha = sha256_bytes(data)
                original = f"originals/{sha}{Path(frame.original).suffix}"
                (store.root / original).write_bytes(data)
                tx.add_frame(replace(frame, frame_id=sha, original=original,
                                     source_names=tuple(f"{copy}_{n}" for n in frame.source_names)))
                ids = {d.det_id: str(uuid.uuid4()) for d in dets}
                tx.add_detections([replace(d, det_id=ids[d.det_id], frame_id=sha,
                                           members=tuple(ids.get(m, m) for m in d.members)) for d in dets])
                made += 1
        copy += 1
    return store


def timed(*args: str) -> tuple[float, dict]:
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "harvest.cli", *args, "--quiet", "--json"], capture_output=True,
                          text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, check=False)
    if done.returncode:
        raise SystemExit(f"harvest {' '.join(args)}: exit {done.returncode}\n{done.stderr}")
    return time.perf_counter() - start, json.loads(done.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--to", help="a catalogue to use (its file store: --files) instead of a server of our own")
    parser.add_argument("--files", help="with --to: the catalogue's file store")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="harvest-bench-sync-"))
    server = None
    try:
        t = time.perf_counter()
        store = build(work, args.frames)
        print(f"built {args.frames} frames in {time.perf_counter() - t:.1f} s", file=sys.stderr)
        if args.to:
            url, files = args.to, args.files
        else:
            server = PgServer(find_bin()).start()
            os.environ["PGPASSFILE"] = str(server.pgpass)
            url, files = server.database("bench"), str(work / "files")
        rows = []
        for label in ("first", "again"):
            seconds, report = timed("sync", str(store.root), "--to", url, *(["--files", files] if files else []))
            rows.append((label, seconds, report))
        box = next(d for d in store.view().detections() if d.kind == Kind.MERGED)
        review.apply(store, review.relabel, box.det_id, TAX.resolve("boat"), TAX, user=User("ann", "reviewer"))
        review.apply(store, review.accept_frame, box.frame_id, user=User("ann", "reviewer"))
        rows.append(("one review", *timed("sync", str(store.root), "--to", url)))
        rows.append(("again", *timed("sync", str(store.root), "--to", url)))
    finally:
        if server is not None:
            server.stop()
        shutil.rmtree(work, ignore_errors=True)
    print(f"| sync of {args.frames} frames | wall s (command) | in sync s | frames | detections | events | originals "
          "| MB | blocks read / unchanged |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label, seconds, r in rows:
        print(f"| {label} | {seconds:.2f} | {r['seconds']:.2f} | {r['frames']} | {r['detections']} | {r['events']} | "
              f"{r['originals']} | {r['bytes'] / 1e6:.0f} | {r['blocks_read']} / {r['blocks_skipped']} |")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "sync.json").write_text(json.dumps(
        {"frames": args.frames, "runs": [{"run": label, "wall_s": round(s, 3), **r} for label, s, r in rows]},
        indent=1) + "\n")


if __name__ == "__main__":
    main()
