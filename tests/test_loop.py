"""The whole loop on real data, through the CLI: ingest SeaDronesSee with its labels, export, train a
tiny model, record the frames at conf 0.1, evaluate with the merge study."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def harvest(*args):
    out = subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True,
                         cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_ingest_export_train_record_evaluate_on_seadronessee(realdata, tmp_path):
    ws = tmp_path / "ws"
    sds = realdata / "seadronessee" / "val"
    harvest("ingest", sds, "--mission", "sds", "--workspace", ws, "--quiet",
            "--names", "swimmer,boat,jetski,life_saving_appliances,buoy",
            "--class-map", "jetski=boat,life_saving_appliances=buoy")
    harvest("export", "--mission", "sds", "--workspace", ws, "--out", tmp_path / "export", "--quiet")
    harvest("train", tmp_path / "export", "--model", "yolov8n.yaml", "--epochs", "2", "--imgsz", "160",
            "--batch", "16", "--out-dir", tmp_path / "models", "--name", "tiny", "--quiet")
    weights = tmp_path / "models" / "tiny.pt"
    card = json.loads((tmp_path / "models" / "tiny.json").read_text())
    manifest = json.loads((tmp_path / "export" / "manifest.json").read_text())
    assert card["export_hash"] == manifest["export_hash"] and card["classes"][3] == "swimmer"
    assert card["export"] is None  # outside the clone: the hash names it, never this machine's path
    recorded = harvest("record", sds / "images", "--mission", "sds", "--workspace", ws, "--model", weights,
                       "--imgsz", "160", "--quiet")
    # the frames came in as ground truth: recording adds the model's predictions to them, once
    assert "160 frames recorded (0 already in the mission; 160 of them ingested ground truth" in recorded
    again = harvest("record", sds / "images", "--mission", "sds", "--workspace", ws, "--model", weights,
                    "--imgsz", "160", "--quiet")
    assert "0 frames recorded (160 already in the mission)" in again
    out = harvest("evaluate", "--model", weights, "--mission", "sds", "--workspace", ws, "--imgsz", "160",
                  "--out", tmp_path / "eval", "--quiet")
    assert "best merge threshold at conf 0.1" in out
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert report["frames"] == 160 and report["objects"] == 956
    study = report["models"][str(weights)]["merge_study"]
    assert len(study) == 4 * 6
    # a higher confidence keeps fewer boxes and finds no more objects; a lower merge threshold merges more
    by = {(r["conf"], r["threshold"]): r for r in study}
    confs, thresholds = sorted({c for c, _ in by}), sorted({t for _, t in by})
    for lo, hi in zip(confs, confs[1:], strict=False):
        assert by[(lo, 0.8)]["boxes_before"] >= by[(hi, 0.8)]["boxes_before"]
        assert by[(lo, 0.8)]["found_before"] >= by[(hi, 0.8)]["found_before"]
    for conf in confs:
        after = [by[(conf, t)]["boxes_after"] for t in thresholds]
        assert after == sorted(after)
    # evaluate's raw boxes at conf 0.1 are what the recorder stored for the same model and frames (the
    # mission's raw boxes are all the recorder's: ingested labels are human boxes)
    from harvest.store import MissionStore

    recorded_raw = len(MissionStore.open(ws / "missions" / "sds").view().detections(kind="raw"))
    assert by[(0.1, 0.8)]["boxes_before"] == recorded_raw
    for png in ("confusion_tiny.png", "pr_tiny.png", "merge_study_tiny.png"):
        assert (tmp_path / "eval" / png).stat().st_size > 5000
    assert "Merge study" in (tmp_path / "eval" / "report.md").read_text()
