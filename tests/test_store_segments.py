"""The segmented mission log: a schema-2 log written by the previous harvest is migrated on open, and
two reviewing processes and a recorder write one mission of many blocks at once without losing a write."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

from tinydb import TinyDB

from harvest import review
from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from harvest.types import Detection, Frame, Kind, Status
from tests.helpers import ClusterDetector, write_frames

ROOT = Path(__file__).resolve().parent.parent
SCHEMA2 = ROOT / "tests" / "data" / "mission-schema2"  # recorded, reviewed and undone by harvest at schema 2


def test_a_schema_2_log_is_migrated_on_open_with_everything_kept(tmp_path):
    mission = tmp_path / "m"
    shutil.copytree(SCHEMA2, mission)
    old = json.loads((mission / "log.json").read_text())
    old_bytes = (mission / "log.json").read_bytes()
    # a reader that may not write (a copy being ingested) sees it all, and changes nothing
    in_memory = MissionStore(mission).view()
    assert len(in_memory.frames()) == len(old["frames"]) and (mission / "log.json").read_bytes() == old_bytes

    store = MissionStore.open(mission)
    assert (mission / "log.json.schema2").read_bytes() == old_bytes  # the old log stays, byte for byte
    manifest = json.loads((mission / "log.json").read_text())
    assert manifest["mission"]["1"]["schema_version"] == 3 and "frames" not in manifest
    view = store.view()
    strip = lambda docs: sorted(json.dumps(d, sort_keys=True) for d in docs)  # noqa: E731
    assert strip(f.to_doc() for f in view.frames()) == strip(old["frames"].values())  # the records hold it all
    assert strip(d.to_doc() for d in view.detections()) == strip(old["detections"].values())
    assert [e["event_id"] for e in view.events()] == [e["event_id"] for e in old["events"].values()]
    assert view.skipped()[0]["source"].endswith("broken.jpg")
    assert view.mission["vehicle"] == "test-drone"
    for seg in manifest["segments"].values():  # each block is a TinyDB database TinyDB itself reads
        db = TinyDB(mission / seg["file"])
        assert len(db.table("frames")) == seg["counts"]["frames"]
        db.close()
    # the audit trail still undoes: the relabel of the old log is reverted
    relabel = next(e for e in view.events() if e["action"] == "relabel")
    (det_id,) = relabel["after"]
    assert view.detection(det_id).class_name == "swimmer"
    review.apply(store, review.undo, relabel["frame_id"], user=LOCAL)
    assert store.view().detection(det_id).class_name == relabel["before"][det_id]["class_name"]
    # and recording the same frames again adds nothing
    frames = write_frames(tmp_path / "frames", 4)  # the generator the fixture was recorded from
    summary = Recorder(MissionStore.open(mission), ClusterDetector(), load_taxonomy()).run(
        iter_source(str(frames[0].parent)))
    assert summary.frames == 0 and summary.already == 4


def _mission_of_many_blocks(root: Path, frames: int) -> list[str]:
    """A mission written through the store, with one merged box per frame; its merged det_ids."""
    store = MissionStore.create(root)
    merged = []
    with store.transaction() as tx:
        for k in range(frames):
            fid = f"{k:064x}"
            tx.add_frame(Frame(frame_id=fid, original=f"originals/{fid}.jpg", source_names=(f"f{k}.jpg",),
                               width=640, height=480))
            det = Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=(10.0, 10.0, 50.0, 40.0), class_id=0,
                            class_name="boat", score=0.6, kind=Kind.MERGED)
            tx.add_detections([det])
            merged.append(det.det_id)
    return merged


START = textwrap.dedent("""
    import os, pathlib, time
    def start_together(name):  # imports done: say so, then wait for the others (a loaded CI starts us apart)
        go = pathlib.Path(os.environ["HARVEST_TEST_GO"])
        (go.parent / f"ready-{name}").touch()
        deadline = time.monotonic() + 120
        while not go.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
""")

REVIEWER = START + textwrap.dedent("""
    import sys, time
    import harvest.store.segments as layout
    layout.SEGMENT_FRAMES = layout.JOURNAL_EVENTS = 8
    from harvest import review
    from harvest.accounts import LOCAL
    from harvest.classes import load_taxonomy
    from harvest.store import MissionStore
    store, tax = MissionStore.open(sys.argv[1]), load_taxonomy()
    start_together(sys.argv[2])
    times = []
    for det_id in sys.argv[3:]:
        review.apply(store, review.relabel, det_id, int(sys.argv[2]), tax, user=LOCAL)
        times.append(time.time())
        time.sleep(0.06)  # an operator's pace, so the writers overlap for seconds
    print(times[0], times[-1])
""")

RECORDER = START + textwrap.dedent("""
    import sys, time
    import harvest.onboard.recorder as r
    import harvest.store.segments as layout
    layout.SEGMENT_FRAMES = layout.JOURNAL_EVENTS = 8
    r.MIN_COMMIT_FRAMES = 3
    from harvest.classes import load_taxonomy
    from harvest.store import MissionStore
    from tests.helpers import ClusterDetector
    rec = r.Recorder(MissionStore.open(sys.argv[1]), ClusterDetector(delay=0.1), load_taxonomy(),
                     r.RecordOptions(batch=1))
    start_together("recorder")
    start = time.time()
    line = rec.run(r.iter_source(sys.argv[2])).line()
    print(start, time.time())
    print(line, flush=True)
""")


def test_two_reviewers_and_a_recorder_write_one_mission_of_many_blocks_at_once(tmp_path, monkeypatch):
    import harvest.store.segments as layout

    monkeypatch.setattr(layout, "SEGMENT_FRAMES", 8)
    monkeypatch.setattr(layout, "JOURNAL_EVENTS", 8)
    mission = tmp_path / "m"
    merged = _mission_of_many_blocks(mission, 96)  # 12 blocks
    assert len(json.loads((mission / "log.json").read_text())["segments"]) == 12
    new_frames = write_frames(tmp_path / "new", 30)
    go = tmp_path / "go"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HARVEST_TEST_GO": str(go)}
    ship, buoy = load_taxonomy().resolve("ship"), load_taxonomy().resolve("buoy")
    procs = [
        subprocess.Popen([sys.executable, "-c", RECORDER, str(mission), str(new_frames[0].parent)], env=env, cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True),
        subprocess.Popen([sys.executable, "-c", REVIEWER, str(mission), str(ship), *merged[0::2]], env=env, cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True),
        subprocess.Popen([sys.executable, "-c", REVIEWER, str(mission), str(buoy), *merged[1::2]], env=env, cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True),
    ]
    try:
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob("ready-*"))) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        go.touch()  # all three have imported and opened the mission: they start at once
        results = [p.communicate(timeout=240) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, 9)
    for p, (_, err) in zip(procs, results, strict=True):
        assert p.returncode == 0, err
    assert "30 frames recorded" in results[0][0]
    spans = [tuple(map(float, out.split()[:2])) for out, _ in results]
    assert max(a for a, _ in spans) < min(b for _, b in spans), spans  # all three were writing at once

    view = MissionStore.open(mission).view()
    assert len(view.frames()) == 96 + 30 and len({f.frame_id for f in view.frames()}) == 126
    for k, det_id in enumerate(merged):  # every action of both reviewers landed
        d = view.detection(det_id)
        assert (d.class_name, d.status) == ("ship" if k % 2 == 0 else "buoy", Status.RELABELLED)
    assert sum(1 for e in view.events() if e["action"] == "relabel") == 96
    manifest = json.loads((mission / "log.json").read_text())
    assert len(manifest["segments"]) == 126 // 8 + 1 and len(manifest["journal"]) == 96 // 8
    named = {s["file"] for s in manifest["segments"].values()} | {s["digest"] for s in manifest["segments"].values()}
    named |= {j["file"] for j in manifest["journal"].values()}
    retired = {r["file"] for r in manifest["log"]["1"]["retired"]}
    on_disk = {f"log/{p.name}" for p in (mission / "log").iterdir()}
    assert named <= on_disk and on_disk <= named | retired  # nothing unnamed: superseded files wait, retired
    assert retired & on_disk  # (superseded less than GRACE_S ago, for readers of an older state)
    # and the last of them can be undone
    last = view.events()[-1]
    review.apply(MissionStore.open(mission), review.undo, user=LOCAL)
    assert MissionStore.open(mission).view().events()[-1]["undoes"] == last["event_id"]


def test_a_reader_of_an_older_state_still_reads_it_and_retired_files_go_after_the_grace(tmp_path, monkeypatch):
    import harvest.store.files as files
    import harvest.store.segments as layout

    monkeypatch.setattr(layout, "SEGMENT_FRAMES", 8)
    merged = _mission_of_many_blocks(tmp_path / "m", 40)  # 5 blocks
    reader = MissionStore.open(tmp_path / "m").view()  # an export begins: it has read no block yet
    app, taxonomy = MissionStore.open(tmp_path / "m"), load_taxonomy()
    for det_id in merged[:2] + merged[:2]:  # block 0 superseded four times
        review.apply(app, review.relabel, det_id, taxonomy.resolve("ship"), taxonomy, user=LOCAL)
    assert len(reader.frames()) == 40 and reader.detection(merged[0]).class_name == "boat"  # its own state
    retired = json.loads((tmp_path / "m" / "log.json").read_text())["log"]["1"]["retired"]
    assert len(retired) >= 6 and all((tmp_path / "m" / r["file"]).is_file() for r in retired)
    monkeypatch.setattr(files, "GRACE_S", 0.0)
    review.apply(app, review.relabel, merged[10], taxonomy.resolve("ship"), taxonomy, user=LOCAL)
    left = json.loads((tmp_path / "m" / "log.json").read_text())["log"]["1"]["retired"]
    assert {r["file"] for r in left}.isdisjoint(r["file"] for r in retired)  # the old ones are gone
    assert not any((tmp_path / "m" / r["file"]).exists() for r in retired)


def test_a_mission_recorded_anew_in_the_same_folder_is_not_served_from_a_cache(tmp_path):
    def one_frame_mission(name: str):
        store = MissionStore.create(tmp_path / "m")
        with store.transaction() as tx:
            tx.add_frame(Frame(frame_id=name * 64, original="originals/x.jpg", source_names=(name,), width=8,
                               height=8))
        return store

    app = one_frame_mission("a")  # the app has it open
    assert [f.frame_id for f in app.view().frames()] == ["a" * 64]
    shutil.rmtree(tmp_path / "m")
    one_frame_mission("b")
    assert [f.frame_id for f in app.view().frames()] == ["b" * 64]


def test_a_box_of_a_frame_the_log_lacks_is_kept_and_read_by_another_process(tmp_path):
    store = MissionStore.create(tmp_path / "m")
    with store.transaction() as tx:
        tx.add_frame(Frame(frame_id="f" * 64, original="originals/f.jpg", source_names=("f",), width=8, height=8))
        tx.add_detections([Detection(det_id=d, frame_id=fid, box=(1.0, 1.0, 4.0, 4.0), class_id=0,
                                     class_name="boat", score=0.5, kind=Kind.MERGED)
                           for d, fid in (("known", "f" * 64), ("stray", "0" * 64))])
    fresh = MissionStore(tmp_path / "m").view()
    assert {d.det_id for d in fresh.detections()} == {"known", "stray"}
    assert [d.det_id for d in fresh.detections("f" * 64)] == ["known"]


def test_an_old_log_that_cannot_be_migrated_here_is_read_in_memory(tmp_path):
    """As on a read-only disk: the lock file cannot be created (here a folder holds its name, which
    stops root too), so open() leaves the old log as it is and views cut it in memory."""
    mission = tmp_path / "m"
    shutil.copytree(SCHEMA2, mission)
    (mission / ".log.lock").mkdir()
    before = (mission / "log.json").read_bytes()
    view = MissionStore.open(mission).view()
    assert len(view.frames()) == 4 and len(view.events()) == 5
    assert (mission / "log.json").read_bytes() == before and not (mission / "log").exists()
