"""Where tiled boxes come from: the pass study's counts on hand-made cases, and evaluate --tile on
real 4K frames through the CLI."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from harvest.evaluate.pass_study import pass_study

ROOT = Path(__file__).resolve().parent.parent
NAN = [np.nan] * 4


def test_recall_by_pass_duplicates_by_source_and_seam_fragments():
    gt = np.array([[100, 100, 140, 140], [600, 100, 700, 160], [900, 900, 930, 930]], float)
    tile_a, tile_b = [0, 0, 640, 640], [512, 0, 1152, 640]
    boxes = np.array([
        [100, 100, 140, 140],  # object 0 by the full frame
        [101, 100, 141, 140],  # object 0 again by the full frame: a duplicate within a pass
        [100, 101, 140, 141],  # object 0 by tile a: a duplicate across passes
        [600, 100, 700, 160],  # object 1 by tile b only
        [600, 100, 640, 160],  # object 1 cut by tile a's border: a seam fragment
    ], float)
    windows = np.array([NAN, NAN, tile_a, tile_b, tile_a], float)
    s = pass_study([(gt, boxes, windows)])
    assert (s["objects"], s["found_both"], s["found_tiles_only"], s["found_full_only"], s["missed"]) == (3, 1, 1, 0, 1)
    assert s["duplicates_within_pass"] == 1 and s["duplicates_across_passes"] == 1
    assert s["seam_fragments"] == 1
    assert s["recall_full"] == 1 / 3 and s["recall_tiles"] == 2 / 3 and s["recall_any"] == 2 / 3
    assert s["boxes_full"] == 2 and s["boxes_tiles"] == 3


def test_evaluate_tiled_on_real_4k_frames_reports_the_passes(realdata, demo_model, tmp_path):
    src = realdata / "seadronessee" / "val"
    folder = tmp_path / "k4"
    for sub in ("images", "labels"):
        (folder / sub).mkdir(parents=True)
    for stem in ("15971", "15972"):
        shutil.copy(src / "images" / f"{stem}.jpg", folder / "images")
        shutil.copy(src / "labels" / f"{stem}.txt", folder / "labels")
    ws = tmp_path / "ws"

    def harvest(*args):
        out = subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True,
                             cwd=ROOT)
        assert out.returncode == 0, out.stdout + out.stderr
        return out.stdout

    harvest("ingest", folder, "--mission", "k4", "--workspace", ws, "--quiet",
            "--names", "swimmer,boat,jetski,life_saving_appliances,buoy")
    harvest("evaluate", "--model", demo_model, "--mission", "k4", "--workspace", ws, "--tile", "640",
            "--out", tmp_path / "eval", "--quiet")
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert report["inference"]["tiles"] == {"tile": 640, "overlap": 0.2, "full_frame": True, "tile_imgsz": 640}
    passes = report["models"][str(demo_model)]["passes"]
    assert passes["objects"] == report["objects"] == 10
    assert passes["boxes_tiles"] > 0
    # the pass study and the merge study count the same raw boxes at conf 0.1, by different code
    row = next(r for r in report["models"][str(demo_model)]["merge_study"] if r["conf"] == 0.1)
    assert passes["boxes_full"] + passes["boxes_tiles"] == row["boxes_before"]
    assert passes["found_full_only"] + passes["found_tiles_only"] + passes["found_both"] == row["found_before"]
    md = (tmp_path / "eval" / "report.md").read_text()
    assert "Tiles of 640 px" in md and "Where boxes come from" in md


def test_two_models_of_one_name_keep_their_own_plots(realdata, demo_model, tmp_path):
    """An FP32 and an FP16 export of one model share a file stem; evaluating them side by side must
    not draw the second's plots over the first's."""
    from harvest.classes import load_taxonomy
    from harvest.evaluate.report import evaluate_models
    from harvest.onboard.detect import YoloDetector

    folder = tmp_path / "one"
    for sub in ("images", "labels"):
        (folder / sub).mkdir(parents=True)
    shutil.copy(realdata / "seadronessee" / "val" / "images" / "13925.jpg", folder / "images")
    shutil.copy(realdata / "seadronessee" / "val" / "labels" / "13925.txt", folder / "labels")
    taxonomy = load_taxonomy()
    ws = tmp_path / "ws"
    harvest_cli = [sys.executable, "-m", "harvest.cli"]
    subprocess.run([*harvest_cli, "ingest", folder, "--mission", "one", "--workspace", ws, "--quiet", "--names",
                    "swimmer,boat,jetski,life_saving_appliances,buoy"], check=True, cwd=ROOT)
    copies = []
    for sub in ("fp32", "fp16"):
        (tmp_path / sub).mkdir()
        copies.append(Path(shutil.copy(demo_model, tmp_path / sub / "model.pt")))
    from harvest.store import MissionStore

    store = MissionStore.open(ws / "missions" / "one")
    out = tmp_path / "eval"
    evaluate_models(store, {str(p): YoloDetector(p, conf=0.05, imgsz=320) for p in copies}, taxonomy, out)
    assert {p.name for p in out.glob("pr_*.png")} == {"pr_model.png", "pr_model-2.png"}
    md = (out / "report.md").read_text()
    assert "pr_model.png" in md and "pr_model-2.png" in md
