"""Benchmark: the catalogue on PostgreSQL under a team (issue 30), beside the TinyDB mission log.

* **The catalogue**: ``--missions`` missions of ``--frames-per-mission`` frames (1,000,000 in 100 by
  default), built from the shared SeaDronesSee's 160 real frames as harvest records them (the stand-in
  detector that fires their ground-truth boxes: tests.helpers.LabelDetector), synced once into the
  catalogue, then replicated inside the server under new ids (every frame id, box id, member and digest
  row mapped the same way; no image copied: a copy's original is the real frame's).
* **Reviewers**: ``--reviewers`` processes (8) review one mission of it at once, each ``--actions``
  actions (500) through ``harvest.review.apply`` on loopback: the next queue entry (``review_queue`` for
  that reviewer, then ``claim_first``: the database's row locks, SKIP LOCKED), then an action on it, a
  relabel of its first box every fourth time and else an accept of the frame, each with what it showed
  (``Seen``). A second connection of the same process, with views of its own, waits until it sees the
  edit. Reported: actions committed against the events in the catalogue, frames accepted by two
  reviewers (the target: 0), the p50 / p95 of an edit until the other connection sees it and of the
  next queue entry (targets: p95 < 100 ms).
* **At an operator's pace**: the same reviewers on another mission of the catalogue, each pausing
  ``--pace-ms`` (500) after each action, as a person looks at the next frame before a key: the latency
  a team meets. The run without a pause is the stress: 8 processes that never wait, with the server, on
  the machine's cores.
* **TinyDB beside it**: the same reviewers on a mission folder of ``--tinydb-frames`` frames (100,000),
  in the same run, ``--tinydb-actions`` each (100): a folder serializes every commit and claim on one
  file lock, so 8 x 500 there took over 20 minutes and some waiters gave up after a minute.
* **Sync**: a mission folder of ``--sync-frames`` frames (10,000) synced twice with ``harvest sync``
  (bench/sync.py's mission and runs): the second sends nothing (the target: < 2 s).

The catalogue is a PostgreSQL server this script starts in a temporary folder and stops (tests/pg.py).
It takes minutes on 2 cores: the replication and the reviewers dominate.

    make bench-catalog
    .venv/bin/python bench/catalog.py --missions 4 --frames-per-mission 2000 --actions 50   # quicker
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from harvest.classes import load_taxonomy  # noqa: E402

RESULTS = ROOT / "bench" / "results"
TAX = load_taxonomy()
REVIEW_MISSION = "catalog-0000"

# one mapping of ids for a whole copy: a frame id, a box id, a group, each with the copy's suffix
_FID = "encode(sha256(convert_to({x} || (':' || %(mission)s || ':' || c.k), 'UTF8')), 'hex')"
_DID = "md5({x} || (':' || %(mission)s || ':' || c.k))::uuid::text"
_FRAMES = f"""
INSERT INTO harvest.frames (mission_id, frame_id, source_id, place, status, doc, digest, last_event)
SELECT %(mission)s, {_FID.format(x='f.frame_id')}, %(source)s, c.k * %(seed_frames)s + f.place, f.status,
       jsonb_set(f.doc, '{{frame_id}}', to_jsonb({_FID.format(x='f.frame_id')}))
         || CASE WHEN f.doc ? 'group' THEN jsonb_build_object('group', (f.doc->>'group') || (':' || %(mission)s || ':' || c.k)) ELSE '{{}}' END,
       jsonb_set(f.digest, '{{frame_id}}', to_jsonb({_FID.format(x='f.frame_id')}))
         || CASE WHEN f.digest ? 'open' THEN jsonb_build_object('open', (
              SELECT coalesce(jsonb_agg(to_jsonb({_DID.format(x='o')})), '[]') FROM jsonb_array_elements_text(f.digest->'open') o))
            ELSE '{{}}' END
         || CASE WHEN f.digest ? 'group' THEN jsonb_build_object('group', (f.digest->>'group') || (':' || %(mission)s || ':' || c.k)) ELSE '{{}}' END,
       NULL
FROM harvest.frames f CROSS JOIN generate_series(0, %(copies)s - 1) AS c(k)
WHERE f.mission_id = %(seed)s AND c.k * %(seed_frames)s + f.place < %(frames)s
"""
_DETECTIONS = f"""
INSERT INTO harvest.detections (mission_id, det_id, frame_id, kind, status, class_name, doc, last_event)
SELECT %(mission)s, {_DID.format(x='d.det_id')}, {_FID.format(x='d.frame_id')}, d.kind, d.status, d.class_name,
       d.doc || jsonb_build_object('det_id', {_DID.format(x='d.det_id')}, 'frame_id', {_FID.format(x='d.frame_id')},
                                   'members', (SELECT coalesce(jsonb_agg(to_jsonb({_DID.format(x='m')})), '[]')
                                               FROM jsonb_array_elements_text(coalesce(d.doc->'members', '[]')) m))
         || CASE WHEN d.doc ? 'track_id' AND d.doc->>'track_id' IS NOT NULL
                 THEN jsonb_build_object('track_id', (d.doc->>'track_id') || (':' || %(mission)s || ':' || c.k)) ELSE '{{}}' END,
       NULL
FROM harvest.detections d JOIN harvest.frames f USING (mission_id, frame_id) CROSS JOIN generate_series(0, %(copies)s - 1) AS c(k)
WHERE d.mission_id = %(seed)s AND d.doc IS NOT NULL AND c.k * %(seed_frames)s + f.place < %(frames)s
ORDER BY c.k, f.place, d.seq
"""


def percentiles(xs: list[float]) -> dict:
    xs = sorted(xs)
    if not xs:
        return {"n": 0}
    return {"n": len(xs), "p50_ms": round(1000 * statistics.median(xs), 1),
            "p95_ms": round(1000 * xs[min(len(xs) - 1, round(0.95 * (len(xs) - 1)))], 1)}


# --- the catalogue ------------------------------------------------------------------------------------
def seed_mission(work: Path):
    """The 160 real frames as harvest records them (bench/sync.py's build, no copies)."""
    import sync as sync_bench

    return sync_bench.build(work / "seed", 160)


def build_catalogue(url: str, seed, missions: int, per_mission: int, files: Path) -> list[str]:
    """``missions`` missions of ``per_mission`` frames each: the seed synced in, then copied server-side."""
    from psycopg.types.json import Jsonb

    from harvest.store.pg import sync_mission
    from harvest.store.pg.url import connect

    sync_mission(seed, url, files=files)
    conn = connect(url)
    seed_id = conn.execute("SELECT mission_id FROM harvest.missions WHERE name = %s", [seed.view().name]).fetchone()[0]
    n_seed = conn.execute("SELECT count(*) FROM harvest.frames WHERE mission_id = %s", [seed_id]).fetchone()[0]
    record = seed.view().mission
    names = []
    t0 = time.perf_counter()
    # a bulk load, as one is done: the detections' keys, index and foreign key made once at the end, not
    # kept up to date row by row (12 boxes a frame: 12,000,000 rows at 1,000,000 frames)
    conn.execute("ALTER TABLE harvest.detections DROP CONSTRAINT detections_mission_id_frame_id_fkey")
    conn.execute("ALTER TABLE harvest.detections DROP CONSTRAINT detections_pkey")
    conn.execute("DROP INDEX harvest.detections_of_frame")
    for m in range(missions):
        name = f"catalog-{m:04d}"
        with conn.transaction():
            mission_id = conn.execute("INSERT INTO harvest.missions (name, record) VALUES (%s, %s) RETURNING mission_id",
                                      [name, Jsonb({**record, "name": name})]).fetchone()[0]
            source = conn.execute("INSERT INTO harvest.sources (mission_id, station, folder) VALUES (%s, %s, %s) "
                                  "RETURNING source_id", [mission_id, "bench", f"replica/{name}"]).fetchone()[0]
            params = {"mission": mission_id, "source": source, "seed": seed_id, "seed_frames": n_seed,
                      "frames": per_mission, "copies": -(-per_mission // n_seed)}
            conn.execute(_FRAMES, params)
            conn.execute(_DETECTIONS, params)
        names.append(name)
        print(f"\rcatalogue: {(m + 1) * per_mission:,} frames in {m + 1} missions, {time.perf_counter() - t0:.0f} s",
              end="", flush=True)
    print(flush=True)
    conn.execute("ALTER TABLE harvest.detections ADD PRIMARY KEY (mission_id, det_id)")
    conn.execute("CREATE INDEX detections_of_frame ON harvest.detections (mission_id, frame_id, seq)")
    conn.execute("ALTER TABLE harvest.detections ADD FOREIGN KEY (mission_id, frame_id) REFERENCES harvest.frames")
    conn.execute("ANALYZE")
    conn.close()
    return names


# --- the reviewers --------------------------------------------------------------------------------------
def _open(where: str, name: str):
    from harvest.workspace import open_mission

    return open_mission(where, name)


def _visible(view, change) -> bool:
    """Whether a view holds a change: its boxes as the change put them, its frames' fields as it set them."""
    by_frame: dict[str, dict] = {}  # each changed frame's boxes read once, as a page reads them
    for det in change.put:
        if det.frame_id not in by_frame:
            by_frame[det.frame_id] = {d.det_id: d for d in view.detections(det.frame_id)}
        got = by_frame[det.frame_id].get(det.det_id)
        if got is None or got.to_doc() != det.to_doc():
            return False
    for fid, fields in change.frames.items():
        frame = view.frame(fid)
        if frame is None or any(frame.to_doc().get(k) != v for k, v in fields.items()):
            return False
    return True


def reviewer(where: str, name: str, user: str, actions: int, start, out, ready, think_s: float = 0.0) -> None:
    """One reviewer process: ``actions`` times the next queue entry, then an action on it, and ``think_s``
    before the next (0: at once, the stress)."""
    from harvest import review
    from harvest.accounts import User
    from harvest.store import StoreError
    from harvest.store.claims import claim_first, release

    store, other = _open(where, name), _open(where, name)  # the other: a second connection, views of its own
    who = User(user, "reviewer")
    nexts, seen_after, stale, committed, frames, failed = [], [], 0, 0, [], []
    review.review_queue(store, TAX, user=user, refit="background")  # warm, as an app server is before its
    other.view()  # first page (app/warmup.py): the mission read, the order fitted, its libraries imported
    ready.put(user)
    start.wait()
    for k in range(actions):
        t0 = time.perf_counter()
        try:
            queue = review.review_queue(store, TAX, user=user, refit="background")
            fid = claim_first(store, user, queue.frame_ids[:64], status="pending")
        except StoreError as exc:  # a lock waited on for over a minute: said, counted, and the reviewer goes on
            failed.append(str(exc))
            continue
        t1 = time.perf_counter()
        if fid is None:
            break
        nexts.append(t1 - t0)
        view = store.view()
        boxes = review.open_boxes(view, fid)
        seen = review.Seen.of([fid], boxes)
        try:
            if k % 4 == 3 and boxes:
                change = review.apply(store, review.relabel, boxes[0].det_id, (boxes[0].class_id + 1) % len(TAX.names),
                                      TAX, user=who, seen=seen)
            else:
                change = review.apply(store, review.accept_frame, fid, user=who, seen=seen)
        except review.StaleEdit:
            stale += 1
            continue
        except StoreError as exc:
            failed.append(str(exc))
            continue
        committed += 1
        frames.append(fid)
        while not _visible(other.view(), change):
            time.sleep(0.001)
        seen_after.append(time.perf_counter() - t1)
        if think_s:
            time.sleep(think_s)  # the operator looks at the next frame before acting
    try:
        release(store, user)
    except StoreError as exc:
        failed.append(str(exc))
    out.put({"user": user, "next": nexts, "seen": seen_after, "stale": stale, "committed": committed,
             "failed": failed})


def run_reviewers(where: str, name: str, count: int, actions: int, think_s: float = 0.0) -> dict:
    ctx = mp.get_context("spawn")
    start, out, ready = ctx.Event(), ctx.Queue(), ctx.Queue()
    procs = [ctx.Process(target=reviewer, args=(where, name, f"reviewer-{k}", actions, start, out, ready, think_s))
             for k in range(count)]
    for p in procs:
        p.start()
    for _ in procs:  # every process imported, connected and warm before the clock starts
        ready.get(timeout=600)
    t0 = time.perf_counter()
    start.set()
    got = [out.get(timeout=3600) for _ in procs]  # each reviewer reports, whatever failed on its way
    wall = time.perf_counter() - t0
    for p in procs:
        p.join(60)
    store = _open(where, name)
    events = [e for e in store.view().events() if str(e.get("user", "")).startswith("reviewer-")]
    accepted: dict[str, set[str]] = {}
    for e in events:
        if e.get("action") == "accept":
            for fid in e.get("frame_ids", []):
                accepted.setdefault(fid, set()).add(e["user"])
    return {"reviewers": count, "actions_each": actions, "think_ms": round(1000 * think_s), "wall_s": round(wall, 1),
            "committed": sum(g["committed"] for g in got), "events": len(events),
            "stale_refusals": sum(g["stale"] for g in got), "failed": sum(len(g["failed"]) for g in got),
            "failures": sorted({f for g in got for f in g["failed"]})[:5],
            "frames_accepted_by_two": sum(1 for users in accepted.values() if len(users) > 1),
            "next_queue_entry": percentiles([x for g in got for x in g["next"]]),
            "edit_seen_by_another": percentiles([x for g in got for x in g["seen"]])}


# --- TinyDB beside it ----------------------------------------------------------------------------------------
def tinydb_workspace(work: Path, seed, frames: int) -> Path:
    """A folder mission of ``frames`` frames: the seed's records replicated under new ids (no images copied)."""
    import uuid
    from dataclasses import replace

    from harvest.store import MissionStore

    store = MissionStore.create(work / "tiny" / "missions" / REVIEW_MISSION, name=REVIEW_MISSION)
    view = seed.view()
    real = [(f, view.detections(f.frame_id)) for f in view.frames()]
    made, copy = 0, 0
    while made < frames:
        with store.transaction() as tx:
            for frame, dets in real[: frames - made]:
                fid = f"{copy:08x}{frame.frame_id[8:]}"
                tx.add_frame(replace(frame, frame_id=fid, original=str(seed.root / frame.original),
                                     group=f"{frame.group}:{copy}" if frame.group else None))
                ids = {d.det_id: str(uuid.uuid4()) for d in dets}
                tx.add_detections([replace(d, det_id=ids[d.det_id], frame_id=fid, track_id=None,
                                           members=tuple(ids.get(m, m) for m in d.members)) for d in dets])
                made += 1
        copy += 1
    return work / "tiny"


# --- sync -------------------------------------------------------------------------------------------------------
def sync_twice(work: Path, url: str, frames: int) -> dict:
    import sync as sync_bench

    store = sync_bench.build(work / "sync", frames)
    out = {}
    for run in ("first", "again"):
        t0 = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "harvest.cli", "sync", str(store.root), "--to", url, "--files",
                               str(work / "files"), "--quiet"], capture_output=True, text=True, cwd=ROOT,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
        if done.returncode:
            raise RuntimeError(f"harvest sync: {done.stderr.strip()}")
        out[f"{run}_s"] = round(time.perf_counter() - t0, 2)
    return {"frames": frames, **out}


def main(argv=None) -> int:
    from tests.pg import PgServer, find_bin

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", type=int, default=100)
    ap.add_argument("--frames-per-mission", type=int, default=10_000)
    ap.add_argument("--reviewers", type=int, default=8)
    ap.add_argument("--actions", type=int, default=500, help="actions of each reviewer")
    ap.add_argument("--pace-ms", type=float, default=500.0,
                    help="a second catalogue run, each reviewer pausing this long after each action (an operator's "
                         "pace; 0: none); the first run pauses never (the stress)")
    ap.add_argument("--tinydb-frames", type=int, default=100_000)
    ap.add_argument("--tinydb-actions", type=int, default=100,
                    help="actions of each reviewer on the folder (fewer: it serializes every one on a file lock)")
    ap.add_argument("--sync-frames", type=int, default=10_000)
    ap.add_argument("--parts", nargs="+", default=["postgresql", "tinydb", "sync"], choices=["postgresql", "tinydb", "sync"],
                    help="what to run (all, by default)")
    ap.add_argument("--out", type=Path, default=RESULTS / "catalog.json")
    args = ap.parse_args(argv)
    if find_bin() is None:
        print("error: PostgreSQL's server is not installed: make postgres", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # the finally below stops the server
    results: dict = {"cores": os.cpu_count(), "load_before": os.getloadavg()[0], "parts": args.parts}
    with tempfile.TemporaryDirectory(prefix="harvest-bench-catalog-") as tmp_name:
        work = Path(tmp_name)
        # a catalogue server's memory as a station's would have it (tests/pg.py's default is a test's 32 MB)
        server = PgServer(find_bin(), {"shared_buffers": "2GB", "max_wal_size": "4GB"}).start()
        try:
            os.environ["PGPASSFILE"] = str(server.pgpass)
            url = server.database("catalog")
            seed = seed_mission(work)
            if "postgresql" in args.parts:
                t0 = time.perf_counter()
                names = build_catalogue(url, seed, args.missions, args.frames_per_mission, work / "files")
                results["catalogue"] = {"missions": len(names), "frames": len(names) * args.frames_per_mission,
                                        "build_s": round(time.perf_counter() - t0, 1)}
                print(f"catalogue: {json.dumps(results['catalogue'])}", flush=True)
                results["postgresql"] = run_reviewers(url, REVIEW_MISSION, args.reviewers, args.actions)
                print(f"postgresql: {json.dumps(results['postgresql'])}", flush=True)
                if args.pace_ms and len(names) > 1:  # another mission of the same catalogue, none of it reviewed
                    results["postgresql_paced"] = run_reviewers(url, names[1], args.reviewers, args.actions,
                                                                args.pace_ms / 1000)
                    print(f"postgresql, paced: {json.dumps(results['postgresql_paced'])}", flush=True)
            if "tinydb" in args.parts:
                tiny = tinydb_workspace(work, seed, args.tinydb_frames)
                results["tinydb"] = {"frames": args.tinydb_frames,
                                     **run_reviewers(str(tiny), REVIEW_MISSION, args.reviewers, args.tinydb_actions)}
                print(f"tinydb: {json.dumps(results['tinydb'])}", flush=True)
            if "sync" in args.parts:
                results["sync"] = sync_twice(work, server.database("sync"), args.sync_frames)
                print(f"sync: {json.dumps(results['sync'])}", flush=True)
        finally:
            server.stop()
    results["load_after"] = os.getloadavg()[0]
    if {"postgresql", "tinydb", "sync"} <= set(results):
        print(table(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    return 0


def table(r: dict) -> str:
    pg, tiny = r["postgresql"], r["tinydb"]
    rows = [("frames in the store", f"{r['catalogue']['frames']:,} in {r['catalogue']['missions']} missions",
             f"{tiny['frames']:,} in 1 mission", ""),
            ("actions committed / events in the log", f"{pg['committed']:,} / {pg['events']:,}",
             f"{tiny['committed']:,} / {tiny['events']:,}", "equal"),
            ("frames accepted by two reviewers", pg["frames_accepted_by_two"], tiny["frames_accepted_by_two"], "0"),
            ("an edit seen by another connection, p50 / p95 ms",
             f"{pg['edit_seen_by_another']['p50_ms']} / {pg['edit_seen_by_another']['p95_ms']}",
             f"{tiny['edit_seen_by_another']['p50_ms']} / {tiny['edit_seen_by_another']['p95_ms']}", "p95 < 100"),
            ("the next queue entry, p50 / p95 ms",
             f"{pg['next_queue_entry']['p50_ms']} / {pg['next_queue_entry']['p95_ms']}",
             f"{tiny['next_queue_entry']['p50_ms']} / {tiny['next_queue_entry']['p95_ms']}", "p95 < 100"),
            (f"sync of {r['sync']['frames']:,} frames: first / again (s)", f"{r['sync']['first_s']} / {r['sync']['again_s']}",
             "", "again < 2")]
    paced = r.get("postgresql_paced")
    if paced:
        rows += [(f"at an operator's pace ({paced['think_ms']} ms after each action): an edit seen, p50 / p95 ms",
                  f"{paced['edit_seen_by_another']['p50_ms']} / {paced['edit_seen_by_another']['p95_ms']}", "", "p95 < 100"),
                 ("at that pace: the next queue entry, p50 / p95 ms",
                  f"{paced['next_queue_entry']['p50_ms']} / {paced['next_queue_entry']['p95_ms']}", "", "p95 < 100"),
                 ("at that pace: committed / events, frames accepted by two",
                  f"{paced['committed']:,} / {paced['events']:,}, {paced['frames_accepted_by_two']}", "", "equal, 0")]
    lines = [f"| {pg['reviewers']} reviewers | PostgreSQL, {pg['actions_each']} actions each | TinyDB, "
             f"{tiny['actions_each']} actions each | target |",
             "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
