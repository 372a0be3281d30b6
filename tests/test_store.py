"""The mission log on a real TinyDB file: atomic commits, rollback, locks, other processes, schema. The
queries of the store's contract run on both backends (the ``backend`` fixture: the folder, and the same
mission in the catalogue); the rest is about the folder's files."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import textwrap
from dataclasses import replace

import numpy as np
import pytest

from harvest.store import MissionStore, StoreError
from harvest.store import schema as schema_module
from harvest.types import Detection, Frame, FrameStatus, Kind


def original(k: int) -> bytes:
    return b"frame %d" % k


def frame(k: int, status=FrameStatus.PENDING) -> Frame:
    """A frame whose id is its original's sha256, as a recorded one's is (a sync checks it on arrival)."""
    sha = hashlib.sha256(original(k)).hexdigest()
    return Frame(frame_id=sha, original=f"originals/{sha}.jpg", source_names=(f"f{k}.jpg",),
                 width=640, height=480, status=status)


def det(k: int, frame_id: str, kind=Kind.MERGED, cls="boat") -> Detection:
    return Detection(det_id=f"d{k}", frame_id=frame_id, box=(1.0, 2.0, 30.0, 40.0), class_id=0, class_name=cls,
                     score=np.float32(0.5), kind=kind)


@pytest.fixture
def store(tmp_path):
    return MissionStore.create(tmp_path / "m1", vehicle="test-drone")


def test_create_writes_a_mission_record_with_schema_version(store):
    view = store.view()
    assert view.mission["name"] == "m1"
    assert view.mission["schema_version"] == schema_module.SCHEMA_VERSION
    assert view.mission["vehicle"] == "test-drone"
    assert (store.root / "originals").is_dir() and (store.root / "crops").is_dir()
    with pytest.raises(StoreError, match="already exists"):
        MissionStore.create(store.root)


def test_commit_is_one_atomic_write_keeping_a_backup_and_numpy_becomes_plain_json(store):
    before = store.log_path.read_bytes()
    with store.transaction() as tx:
        for k in range(3):
            tx.add_frame(frame(k))
            tx.add_detections([det(k, frame(k).frame_id)])
    assert (store.root / "log.json.bak").read_bytes() == before
    manifest = json.loads(store.log_path.read_text())
    block = json.loads((store.root / manifest["segments"]["1"]["file"]).read_text())
    scores = [d["score"] for d in block["detections"].values()]
    assert scores == [0.5, 0.5, 0.5] and all(type(s) is float for s in scores)
    assert not list(store.root.glob(".*.tmp"))  # no temp files left behind


def test_an_exception_inside_a_transaction_changes_nothing(store):
    with store.transaction() as tx:
        tx.add_frame(frame(1))
    before = store.log_path.read_bytes()
    with pytest.raises(RuntimeError), store.transaction() as tx:
        tx.add_frame(frame(2))
        raise RuntimeError("boom")
    assert store.log_path.read_bytes() == before
    assert [f.frame_id for f in store.view().frames()] == [frame(1).frame_id]


def test_non_finite_numbers_are_refused_and_nothing_is_written(store):
    before = store.log_path.read_bytes()
    bad = Detection(det_id="x", frame_id="f", box=(0, 0, 1, 1), class_id=0, class_name="boat",
                    score=float("nan"), kind=Kind.RAW)
    with pytest.raises(StoreError, match="non-finite"), store.transaction() as tx:
        tx.add_detections([bad])
    assert store.log_path.read_bytes() == before


def test_a_frame_is_never_added_twice(store):
    with store.transaction() as tx:
        tx.add_frame(frame(1))
        with pytest.raises(StoreError, match="already"):
            tx.add_frame(frame(1))


def test_queries_the_app_needs(store, backend):
    with store.transaction() as tx:
        for k in range(10):
            f = frame(k, FrameStatus.REVIEWED if k % 3 == 0 else FrameStatus.PENDING)
            (store.root / f.original).write_bytes(original(k))
            tx.add_frame(f)
            tx.add_detections([det(2 * k, f.frame_id, Kind.RAW), det(2 * k + 1, f.frame_id, cls="buoy" if k % 2 else "boat")])
        tx.record_skip("bad.jpg", "not an image")
    view = backend(store).view()
    assert len(view.frames()) == 10
    assert [f.frame_id for f in view.frames(FrameStatus.REVIEWED)] == [frame(k).frame_id for k in (0, 3, 6, 9)]
    assert [f.frame_id for f in view.page(offset=4, limit=3)] == [frame(k).frame_id for k in (4, 5, 6)]
    assert view.page(offset=20, limit=5) == []
    assert {d.kind for d in view.detections(frame(2).frame_id)} == {"raw", "merged"}
    assert len(view.detections(frame(2).frame_id, kind="merged")) == 1
    counts = view.counts()
    assert counts == {
        "frames": 10, "raw": 10, "merged": 10, "human": 0, "skipped": 1, "reviewed": 4,
        "by_class": {"boat": 5, "buoy": 5}, "by_status": {"pending": 10},
    }
    assert view.frame_of_source("f3.jpg") == frame(3).frame_id
    assert view.has_frame(frame(3).frame_id) and not view.has_frame("f" * 64)
    assert [r["frame_id"] for r in view.digest_rows()] == [frame(k).frame_id for k in range(10)]
    assert (view.root / view.frame(frame(3).frame_id).original).read_bytes() == original(3)


def test_a_transaction_reads_the_latest_state_and_an_exception_in_it_changes_nothing(store, backend):
    """What review and the tracker do in a transaction, on either backend: read, set a frame's fields and
    the mission's, put a box (the tracker's track id); a failure inside writes nothing at all."""
    with store.transaction() as tx:
        for k in range(3):
            (store.root / frame(k).original).write_bytes(original(k))
            tx.add_frame(frame(k))
            tx.add_detections([det(k, frame(k).frame_id)])
    mission = backend(store)
    fid = frame(1).frame_id
    before = mission.view()
    with pytest.raises(RuntimeError), mission.transaction() as tx:
        tx.set_frame_status(fid, FrameStatus.REVIEWED)
        raise RuntimeError("boom")
    assert mission.view().state == before.state and mission.view().frame(fid).status == FrameStatus.PENDING
    with mission.transaction() as tx:
        box = tx.detection("d1")
        tx.add_detections([replace(box, track_id="g-1")])
        tx.set_frame_status(fid, FrameStatus.REVIEWED)
        tx.update_mission(tracks={"frames": 3})
        assert tx.mission["tracks"] == {"frames": 3}
    after = mission.view()
    assert after.state != before.state
    assert after.detection("d1").track_id == "g-1" and after.frame(fid).status == FrameStatus.REVIEWED
    assert after.mission["tracks"] == {"frames": 3} and after.counts()["reviewed"] == 1
    assert {r["frame_id"]: r["status"] for r in after.digest_rows()}[fid] == FrameStatus.REVIEWED
    assert after.events() == before.events() == []  # no review: no event


def test_a_reader_in_another_process_sees_committed_writes(store):
    code = textwrap.dedent(f"""
        from harvest.store import MissionStore
        print(MissionStore.open({str(store.root)!r}).view().counts()["frames"])
    """)

    def read():
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout

    assert read().strip() == "0"
    with store.transaction() as tx:
        tx.add_frame(frame(7))
    assert read().strip() == "1"


def test_the_lock_keeps_a_second_writer_out_and_says_so(store):
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys, time
            from harvest.store import MissionStore
            s = MissionStore.open({str(store.root)!r})
            with s.transaction() as tx:
                print("locked", flush=True)
                sys.stdin.readline()
                tx.add_frame(__import__("harvest.types", fromlist=["Frame"]).Frame(
                    frame_id="a" * 64, original="originals/a.jpg", source_names=("a.jpg",), width=1, height=1))
        """)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        impatient = MissionStore.open(store.root)
        impatient.lock_timeout = 0.3
        impatient._lock.timeout = 0.3
        with pytest.raises(StoreError, match="locked by another process"), impatient.transaction():
            pass
        holder.stdin.write("\n")
        holder.stdin.flush()
        assert holder.wait(timeout=30) == 0
    finally:
        holder.kill()
    with store.transaction() as tx:  # the lock is free again and the other writer's frame is there
        assert tx.has_frame("a" * 64)


def test_malformed_logs_are_named_errors_and_left_alone(tmp_path):
    root = tmp_path / "bad"
    root.mkdir()
    log = root / "log.json"
    for content, message in [(b"", "empty"), (b"{not json", "not valid JSON"), (b"[1, 2]", "JSON object"),
                             (b'{"frames": 3}', "table 'frames'")]:
        log.write_bytes(content)
        store = MissionStore.open(root)
        with pytest.raises(StoreError, match=message) as err:
            store.view()
        assert str(log) in str(err.value)
        with pytest.raises(StoreError), store.transaction():
            pass
        assert log.read_bytes() == content  # nothing stored changes
    with pytest.raises(StoreError, match="no mission log"):
        MissionStore.open(tmp_path / "nothing")


def test_schema_newer_than_ours_is_refused(store):
    data = json.loads(store.log_path.read_text())
    data["mission"]["1"]["schema_version"] = schema_module.SCHEMA_VERSION + 1
    store.log_path.write_text(json.dumps(data))
    with pytest.raises(StoreError, match="newer than this harvest"):
        MissionStore.open(store.root).view()
    with pytest.raises(StoreError, match="newer than this harvest"), MissionStore(store.root).transaction():
        pass
    assert json.loads(store.log_path.read_text()) == data  # left as it is


def whole_log(view, version: int) -> dict:
    """The one-file log.json of schema 1 or 2 (what harvest wrote before the segmented layout)."""
    mission = {**view.mission, "schema_version": version}
    return {"mission": {"1": mission},
            "frames": {str(k + 1): f.to_doc() for k, f in enumerate(view.frames())},
            "detections": {str(k + 1): d.to_doc() for k, d in enumerate(view.detections())},
            "skipped": {str(k + 1): d for k, d in enumerate(view.skipped())},
            "events": {str(k + 1): e for k, e in enumerate(view.events())}}


def test_a_version_1_log_is_migrated_and_its_ingested_ground_truth_gets_predictions(tmp_path):
    """A log as harvest wrote it before schema 2: no ``predicted`` on frames. The frame that only has
    human boxes is ground truth the model never saw; recording it adds predictions, once."""
    from harvest.classes import load_taxonomy
    from harvest.onboard.recorder import Recorder, iter_source
    from tests.helpers import ClusterDetector, write_frames

    paths = write_frames(tmp_path / "frames", 2)
    store = MissionStore.create(tmp_path / "m")
    Recorder(store, ClusterDetector(), load_taxonomy()).run(iter_source(str(paths[0])))
    log = whole_log(store.view(), 1)
    for f in log["frames"].values():
        del f["predicted"]
    from harvest.media import sha256_bytes

    sha = sha256_bytes(paths[1].read_bytes())
    log["frames"]["99"] = {"frame_id": sha, "original": f"originals/{sha}.jpg", "source_names": [str(paths[1])],
                           "width": 160, "height": 120, "taken_at": None, "position": None, "status": "reviewed",
                           "recorded_at": None}
    (store.root / "originals" / f"{sha}.jpg").write_bytes(paths[1].read_bytes())
    log["detections"]["999"] = {"det_id": "h1", "frame_id": sha, "box": [1, 1, 20, 20], "class_id": 0,
                                "class_name": "boat", "score": 1.0, "kind": "human", "status": "accepted",
                                "members": [], "class_scores": {"boat": 1.0}, "flagged": False, "crop": None}
    store.log_path.write_text(json.dumps(log))
    view = MissionStore.open(store.root).view()
    assert {f.frame_id == sha: f.predicted for f in view.frames()} == {True: False, False: True}
    summary = Recorder(MissionStore.open(store.root), ClusterDetector(), load_taxonomy()).run(
        iter_source(str(tmp_path / "frames")))
    assert (summary.frames, summary.already, summary.ground_truth) == (1, 1, 1)
    after = MissionStore.open(store.root).view()
    assert len(after.detections(sha, kind="merged")) == 2 and after.frame(sha).status == "reviewed"
    on_disk = json.loads(store.log_path.read_text())
    assert on_disk["mission"]["1"]["schema_version"] == schema_module.SCHEMA_VERSION
