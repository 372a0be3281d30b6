"""harvest record: the pipeline on real files and a real store (model stand-in here, real YOLO below)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from harvest.classes import load_taxonomy
from harvest.media import sha256_bytes
from harvest.onboard.recorder import Recorder, RecordError, RecordOptions, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, decompression_bomb, write_frames, write_video

ROOT = Path(__file__).resolve().parent.parent


def record(folder, mission_root, **opts):
    store = MissionStore(mission_root)
    if not store.exists():
        store = MissionStore.create(mission_root)
    rec = Recorder(store, ClusterDetector(), load_taxonomy(), RecordOptions(**opts))
    return store, rec.run(iter_source(str(folder)))


def test_records_raw_and_merged_detections_originals_and_crops(tmp_path):
    paths = write_frames(tmp_path / "in", 5)
    store, summary = record(tmp_path / "in", tmp_path / "m", crops="onboard")  # ground: tests/test_crops_ground.py
    assert (summary.frames, summary.raw, summary.merged, len(summary.skipped)) == (5, 20, 10, 0)
    view = store.view()
    for p in paths:
        fid = sha256_bytes(p.read_bytes())
        f = view.frame(fid)
        assert f.source_names == (str(p),) and (f.width, f.height) == (160, 120)
        assert (store.root / f.original).read_bytes() == p.read_bytes()  # bytes as received
        merged = view.detections(fid, kind="merged")
        raw = view.detections(fid, kind="raw")
        assert len(raw) == 4 and len(merged) == 2
        cluster = max(merged, key=lambda d: len(d.members))
        assert sorted(cluster.members) == sorted(d.det_id for d in raw if d.class_name != "buoy")
        assert cluster.class_name == "boat" and cluster.class_scores == {"boat": 0.6, "ship": 0.4}
        for d in merged:
            assert (store.root / d.crop).is_file()


def test_running_again_adds_nothing_and_does_not_rewrite_the_log(tmp_path):
    write_frames(tmp_path / "in", 4)
    store, _ = record(tmp_path / "in", tmp_path / "m")
    stamp = store.log_path.stat().st_mtime_ns, store.log_path.read_bytes()
    _, again = record(tmp_path / "in", tmp_path / "m")
    assert (again.frames, again.already) == (0, 4)
    assert (store.log_path.stat().st_mtime_ns, store.log_path.read_bytes()) == stamp
    write_frames(tmp_path / "in", 2, start=4)  # new frames join the same mission
    _, more = record(tmp_path / "in", tmp_path / "m")
    assert (more.frames, more.already) == (2, 4)
    assert len(store.view().frames()) == 6


def test_the_same_image_under_two_names_is_one_frame_with_two_source_names(tmp_path):
    (p,) = write_frames(tmp_path / "in", 1)
    (tmp_path / "in" / "copy_of_frame.jpg").write_bytes(p.read_bytes())
    store, summary = record(tmp_path / "in", tmp_path / "m")
    assert (summary.frames, summary.already) == (1, 1)
    (f,) = store.view().frames()
    assert sorted(Path(n).name for n in f.source_names) == ["copy_of_frame.jpg", "frame_0000.jpg"]
    assert len(list((store.root / "originals").iterdir())) == 1


def _bad_inputs(folder: Path) -> dict[str, str]:
    """Each bad input and the words its skip reason must contain."""
    good = write_frames(folder, 3)
    data = good[0].read_bytes()
    (folder / "truncated.jpg").write_bytes(data[: len(data) // 2])
    (folder / "empty.jpg").write_bytes(b"")
    (folder / "notes.jpg").write_text("this is not a picture\n")
    decompression_bomb(folder / "bomb.png")
    return {"truncated.jpg": "truncated", "empty.jpg": "empty file", "notes.jpg": "not an image",
            "bomb.png": "decompression bomb"}


def test_bad_images_are_skipped_with_their_reason_and_the_rest_is_recorded(tmp_path):
    expected = _bad_inputs(tmp_path / "in")
    store, summary = record(tmp_path / "in", tmp_path / "m")
    assert summary.frames == 3
    reasons = {Path(p.name).name: p.reason for p in summary.skipped}
    assert set(reasons) == set(expected)
    for name, words in expected.items():
        assert words in reasons[name], (name, reasons[name])
    stored = {Path(s["source"]).name: s["reason"] for s in store.view().skipped()}
    assert stored == reasons  # recorded in the mission as skipped
    assert store.view().counts()["skipped"] == 4


def test_strict_stops_at_the_first_bad_input_keeping_what_came_before(tmp_path):
    _bad_inputs(tmp_path / "in")
    store = MissionStore.create(tmp_path / "m")
    rec = Recorder(store, ClusterDetector(), load_taxonomy(), RecordOptions(strict=True, batch=1))
    with pytest.raises(RecordError, match="--strict"):
        rec.run(iter_source(str(tmp_path / "in")))
    assert len(store.view().skipped()) == 1


def test_an_unreadable_video_is_a_skip_not_a_crash(tmp_path):
    video = tmp_path / "flight.mp4"
    video.write_bytes(b"\x00\x00\x00\x18ftypmp42 this is no real video" * 10)
    items = list(iter_source(str(video)))
    assert len(items) == 1 and "cannot open video" in items[0].reason


def test_video_frames_every_k(tmp_path):
    video = write_video(tmp_path / "flight.avi", 10, fps=10)
    items = list(iter_source(str(video), every=3))
    assert [i.name for i in items] == [f"flight.avi#frame={k:06d}" for k in (0, 3, 6, 9)]
    store = MissionStore.create(tmp_path / "m")
    summary = Recorder(store, ClusterDetector(), load_taxonomy()).run(iter(items))
    assert summary.frames == 4
    again = Recorder(store, ClusterDetector(), load_taxonomy()).run(iter_source(str(video), every=3))
    assert (again.frames, again.already) == (0, 4)  # re-decoded frames hash the same



def test_the_queue_names_a_video_s_frames_by_their_video_and_time(tmp_path, capsys):
    """``harvest queue`` shows a video's frame as its video, frame number and time in the video (10 fps:
    frame 3 is at 0.3 s), and its JSON keeps frame_id and adds source and video_s."""
    import json

    from harvest.cli.main import main

    video = write_video(tmp_path / "flight.avi", 10, fps=10)
    store = MissionStore.create(tmp_path / "ws" / "missions" / "m")
    Recorder(store, ClusterDetector(), load_taxonomy()).run(iter_source(str(video), every=3))
    times = {f.source_names[0]: f.video_s for f in store.view().frames()}
    assert times == {f"flight.avi#frame={k:06d}": pytest.approx(k / 10) for k in (0, 3, 6, 9)}
    assert main(["queue", "--mission", "m", "--workspace", str(tmp_path / "ws"), "--json"]) == 0
    items = json.loads(capsys.readouterr().out)
    assert {i["source"]: i["video_s"] for i in items} == times and all(len(i["frame_id"]) == 64 for i in items)
    assert main(["queue", "--mission", "m", "--workspace", str(tmp_path / "ws")]) == 0
    assert "flight.avi#frame=000003 at 0:00.30" in capsys.readouterr().out


def test_sigkill_halfway_then_run_again_finishes_with_each_frame_once(tmp_path):
    write_frames(tmp_path / "in", 40)
    mission = tmp_path / "m"
    script = textwrap.dedent(f"""
        import harvest.onboard.recorder as r
        from harvest.classes import load_taxonomy
        from harvest.store import MissionStore
        from tests.helpers import ClusterDetector
        r.MIN_COMMIT_FRAMES = 4
        store = MissionStore({str(mission)!r})
        if not store.exists():
            store = MissionStore.create({str(mission)!r})
        rec = r.Recorder(store, ClusterDetector(delay=0.05), load_taxonomy(), r.RecordOptions(batch=2))
        print(rec.run(r.iter_source({str(tmp_path / 'in')!r})).line(), flush=True)
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", script], env=env, cwd=ROOT)
    log = mission / "log.json"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if log.is_file() and len(MissionStore(mission).view().frames()) >= 8:
            break
        time.sleep(0.05)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    halfway = len(MissionStore(mission).view().frames())
    assert 8 <= halfway < 40
    done = subprocess.run([sys.executable, "-c", script], env=env, cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    view = MissionStore.open(mission).view()
    ids = [f.frame_id for f in view.frames()]
    assert len(ids) == 40 and len(set(ids)) == 40
    assert all(len(view.detections(i, kind="merged")) == 2 for i in ids)
    assert f"{40 - halfway} frames recorded ({halfway} already" in done.stdout
    named = {f.original for f in view.frames()} | {d.crop for d in view.detections() if d.crop}
    on_disk = {f"{p.parent.name}/{p.name}" for folder in ("originals", "crops") for p in (mission / folder).iterdir()
               if not p.name.startswith(".")}
    assert on_disk == named  # what the killed run wrote and never committed is gone, nothing else
