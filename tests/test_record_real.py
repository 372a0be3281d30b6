"""Recording with real YOLO models: one trained in the test, and the bundled demo model."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from harvest.classes import load_taxonomy
from harvest.dataset.ingest import ingest
from harvest.media import sha256_bytes
from harvest.onboard.detect import YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.store import MissionStore
from tests.helpers import write_frames

ROOT = Path(__file__).resolve().parent.parent
SDS_NAMES = "swimmer,boat,jetski,life_saving_appliances,buoy"


def harvest(*args, env=None):
    return subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, env={**os.environ, **(env or {})})


def test_seadronessee_recorded_with_a_model_trained_here_then_its_labels_ingested(realdata, tiny_model, tmp_path):
    images = realdata / "seadronessee" / "val" / "images"
    taxonomy = load_taxonomy()
    store = MissionStore.create(tmp_path / "sds")
    detector = YoloDetector(tiny_model, conf=0.1, imgsz=160)
    summary = Recorder(store, detector, taxonomy, RecordOptions(imgsz=160)).run(iter_source(str(images)))
    files = sorted(images.glob("*.jpg"))
    assert (summary.frames, len(summary.skipped)) == (len(files), 0) == (160, 0)
    view = store.view()
    assert len(list((store.root / "originals").iterdir())) == 160
    for f in view.frames():
        assert sha256_bytes((store.root / f.original).read_bytes()) == f.frame_id
        raw = {d.det_id for d in view.detections(f.frame_id, kind="raw")}
        members = [m for d in view.detections(f.frame_id, kind="merged") for m in d.members]
        assert sorted(members) == sorted(raw)  # the merged boxes partition the raw ones

    labelled = ingest(images.parent, store.root, taxonomy, names=SDS_NAMES.split(","),
                      class_map={"jetski": "boat", "life_saving_appliances": "buoy"})
    assert (labelled.frames, labelled.labelled) == (0, 160)
    view = store.view()
    label_lines = {p.stem: len(p.read_text().splitlines()) for p in (images.parent / "labels").glob("*.txt")}
    assert view.counts()["human"] == sum(label_lines.values()) == 956
    assert view.counts()["reviewed"] == 160
    for f in view.frames():
        stem = Path(f.source_names[0]).stem
        assert len(view.detections(f.frame_id, kind="human")) == label_lines[stem]
    assert view.counts()["raw"] == summary.raw  # the model's boxes are still there beside the labels


def test_record_cli_with_the_demo_model_and_missions_json(demo_model, tmp_path):
    from harvest.demo import write_demo_frames

    frames = write_demo_frames(tmp_path / "frames", load_taxonomy(), n=6)
    out = harvest("record", frames[0].parent, "--workspace", tmp_path / "ws", "--mission", "flight", "--quiet",
                  "--model", demo_model)
    assert out.returncode == 0, out.stderr
    assert "mission flight: 6 frames recorded" in out.stdout
    listing = json.loads(harvest("missions", "--json", "--workspace", tmp_path / "ws").stdout)
    (row,) = listing
    assert (row["mission"], row["frames"], row["model"]) == ("flight", 6, "harvest-demo.pt")
    assert row["raw"] >= row["merged"] > 0
    store = MissionStore.open(tmp_path / "ws" / "missions" / "flight")
    mission = store.view().mission
    assert mission["model"]["sha256"] == json.loads(demo_model.with_suffix(".json").read_text())["sha256"]
    assert mission["parameters"]["conf"] == 0.1 and mission["parameters"]["merge"]["threshold"] == 0.8
    again = harvest("record", frames[0].parent, "--workspace", tmp_path / "ws", "--mission", "flight", "--quiet",
                    "--model", demo_model)
    assert again.returncode == 0 and "0 frames recorded (6 already" in again.stdout
    assert len(MissionStore.open(store.root).view().mission["runs"]) == 1  # a re-run adds nothing
    assert mission["parameters"]["crops"] == "ground" and not any((store.root / "crops").iterdir())
    aboard = harvest("record", frames[0].parent, "--workspace", tmp_path / "ws", "--mission", "aboard", "--quiet",
                     "--model", demo_model, "--crops", "onboard")
    assert aboard.returncode == 0, aboard.stderr
    crops = MissionStore.open(tmp_path / "ws" / "missions" / "aboard").view()
    assert crops.mission["parameters"]["crops"] == "onboard" and crops.mission["parameters"]["decoded_at_least"] is None
    assert all((crops.root / d.crop).is_file() for d in crops.detections(kind="merged"))


def test_exit_codes_and_the_workspace_variable(demo_model, tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "a.jpg").write_bytes(b"")
    (bad / "b.jpg").write_text("not an image")
    out = harvest("record", bad, "--quiet", env={"HARVEST_WORKSPACE": str(tmp_path / "ws")})
    assert out.returncode == 2
    assert f"skip: {bad / 'a.jpg'}: empty file" in out.stdout and "b.jpg: not an image" in out.stdout
    assert (tmp_path / "ws" / "missions" / "bad" / "log.json").is_file()  # the skips are recorded
    write_frames(bad, 2)
    strict = harvest("record", bad, "--quiet", "--strict", "--workspace", tmp_path / "ws2")
    assert strict.returncode == 2 and "--strict" in strict.stderr
    ok = harvest("record", bad, "--quiet", "--workspace", tmp_path / "ws3")
    assert ok.returncode == 0 and "2 frames recorded" in ok.stdout and "2 skipped" in ok.stdout
    nothing = harvest("record", tmp_path / "nowhere", "--quiet", "--workspace", tmp_path / "ws4")
    assert nothing.returncode == 2 and "no such file" in nothing.stderr


def test_a_weights_file_that_is_not_a_model_is_a_clear_error(tmp_path):
    fake = tmp_path / "model.pt"
    fake.write_bytes(b"definitely not a torch checkpoint")
    write_frames(tmp_path / "in", 1)
    out = harvest("record", tmp_path / "in", "--model", fake, "--quiet", "--workspace", tmp_path / "ws")
    assert out.returncode == 2
    assert f"{fake}: not a YOLO model" in out.stderr
    assert not (tmp_path / "ws" / "missions").exists()  # nothing was created


def test_a_camera_that_cannot_be_opened_is_an_error_and_creates_no_mission(tmp_path):
    out = harvest("record", "7", "--workspace", tmp_path / "ws", "--quiet")
    assert out.returncode == 2
    assert "camera 7: cannot be opened" in out.stderr and "WARN" not in out.stderr  # no OpenCV chatter
    assert not (tmp_path / "ws").exists()
