"""What an evaluation of a mission starts from: the model that recorded it (found by its sha256) at its
recorded settings, else the bundled real-footage model at its card's, with the reason. Real missions:
real SeaDronesSee frames recorded with the bundled models, and the shared SeaDronesSee ingested."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from harvest.classes import load_taxonomy
from harvest.evaluate.defaults import available_models, evaluation_default
from harvest.evaluate.report import EvaluateOptions
from harvest.merge.box_rules import DEFAULT_BOX_RULE
from harvest.onboard.options import RecordOptions
from harvest.onboard.run import RecordRun, record
from harvest.resources import DEMO_WEIGHTS, REAL_WEIGHTS

SDS_CARD = json.loads(REAL_WEIGHTS.with_suffix(".json").read_text())["recording"]
REAL_DEFAULT = EvaluateOptions(imgsz=640, tile=SDS_CARD["tile"], tile_imgsz=SDS_CARD["tile_imgsz"], full_frame=True,
                               merge_box=SDS_CARD["merge_box"])


def recorded(realdata, ws: Path, name: str, model: Path | None, options: RecordOptions, frames: int = 1):
    """Real SeaDronesSee frames (1920x1080 video frames) recorded into ``ws`` as harvest record does."""
    src = ws.parent / f"{name}-frames"
    src.mkdir(parents=True)
    for p in sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))[:frames]:
        shutil.copy(p, src)
    store, _ = record(RecordRun(source=str(src), mission_root=ws / "missions" / name, model=model), options,
                      load_taxonomy())
    return store


def test_a_mission_recorded_with_the_bundled_real_model_starts_from_it_with_its_tiles(realdata, tmp_path):
    ws = tmp_path / "ws"
    store = recorded(realdata, ws, "sds", None, RecordOptions())  # harvest record's default: the card's tiles
    start = evaluation_default(store, ws)
    assert (start.model, start.label, start.recorded) == (REAL_WEIGHTS, "harvest-sds.pt", True)
    assert start.options == REAL_DEFAULT
    assert start.reason == (f"sds was recorded with harvest-sds.pt (found by its sha256 in {REAL_WEIGHTS.parent}), "
                            f"and is evaluated as it recorded: tiles of {SDS_CARD['tile']} px at imgsz "
                            f"{SDS_CARD['tile_imgsz']} plus the whole frame at 640, merged box {SDS_CARD['merge_box']}.")


def test_a_mission_recorded_with_another_model_and_settings_starts_from_those(realdata, tmp_path):
    """The demo model on whole frames at imgsz 320 with the 'best' box: not the real model's tiles."""
    ws = tmp_path / "ws"
    store = recorded(realdata, ws, "demo", DEMO_WEIGHTS, RecordOptions(imgsz=320, tile=0, merge_box="best"))
    start = evaluation_default(store, ws)
    assert (start.model, start.recorded) == (DEMO_WEIGHTS, True)
    assert start.options == EvaluateOptions(imgsz=320, tile=0, merge_box="best")  # 0: whole, whatever a card says
    assert start.reason.endswith("as it recorded: whole frames at imgsz 320, merged box best.")


def test_a_model_in_the_workspace_is_found_by_its_bytes_whatever_its_name(realdata, tmp_path):
    ws = tmp_path / "ws"
    (ws / "models").mkdir(parents=True)
    mine = ws / "models" / "flight-model.pt"
    shutil.copy(DEMO_WEIGHTS, mine)
    store = recorded(realdata, ws, "mine", mine, RecordOptions(imgsz=256, tile=512, tile_imgsz=256,
                                                               full_frame=False))
    assert "flight-model.pt" in available_models(ws) and "harvest-sds.pt" in available_models(ws)
    start = evaluation_default(store, ws)
    assert (start.model, start.label, start.recorded) == (mine, "flight-model.pt", True)
    assert start.options == EvaluateOptions(imgsz=256, tile=512, tile_imgsz=256, full_frame=False,
                                            merge_box=DEFAULT_BOX_RULE)
    assert "tiles of 512 px at imgsz 256 (no whole-frame pass)" in start.reason


def test_a_model_that_is_not_here_falls_back_to_the_real_model_and_says_so(realdata, tmp_path):
    """Recorded with weights that are gone (as on a drone): the bundled real-footage model and its card."""
    ws = tmp_path / "ws"
    elsewhere = tmp_path / "drone" / "onboard.pt"
    elsewhere.parent.mkdir()
    shutil.copy(DEMO_WEIGHTS, elsewhere)
    with elsewhere.open("ab") as fh:  # other bytes than any model here
        fh.write(b"\0")
    store = recorded(realdata, ws, "flown", elsewhere, RecordOptions(imgsz=320, tile=0))
    sha = store.view().mission["model"]["sha256"]
    elsewhere.unlink()
    start = evaluation_default(store, ws)
    assert (start.model, start.label, start.recorded) == (REAL_WEIGHTS, "harvest-sds.pt", False)
    assert start.options == REAL_DEFAULT
    assert start.reason.startswith(f"flown was recorded with onboard.pt (sha256 {sha[:12]}), which is not among "
                                   "the models here (recorded on a drone, or brought in from elsewhere): the bundled "
                                   "real-footage model harvest-sds.pt is chosen instead, as harvest record runs it: "
                                   f"tiles of {SDS_CARD['tile']} px")


def test_an_ingested_mission_falls_back_to_the_real_model_and_says_why(sds_store):
    start = evaluation_default(sds_store, sds_store.root.parent.parent)
    assert (start.model, start.recorded, start.options) == (REAL_WEIGHTS, False, REAL_DEFAULT)
    assert start.reason.startswith("sds names no model that recorded it (its frames came in through harvest "
                                   "ingest): the bundled real-footage model harvest-sds.pt is chosen instead")


@pytest.mark.parametrize("parameters", [None, "x", {"imgsz": "big", "tiles": [1], "merge": {"box": "nope"}},
                                        {"imgsz": True, "tiles": {"tile": -5, "overlap": 2}}])
def test_recorded_settings_that_are_malformed_keep_the_defaults(realdata, tmp_path, parameters):
    ws = tmp_path / "ws"
    store = recorded(realdata, ws, "odd", DEMO_WEIGHTS, RecordOptions(imgsz=320, tile=0))
    with store.transaction() as tx:
        tx.update_mission(parameters=parameters)
    start = evaluation_default(store, ws)
    assert start.recorded and start.options == EvaluateOptions(tile=0, merge_box=DEFAULT_BOX_RULE)  # the demo card's


def test_evaluate_runs_a_model_as_record_does_and_says_what_its_card_gave(realdata, tmp_path):
    """Two real SeaDronesSee frames recorded with the bundled real-footage model at record's defaults,
    then their labels ingested as ground truth: `harvest evaluate --model models/harvest-sds.pt`
    without settings builds the detector record built (the card's tiles, tile imgsz, full-frame pass
    and merged box; only the study's lower confidence differs), and its report's first line names them."""
    import subprocess
    import sys

    from harvest.dataset.ingest import ingest

    sds = realdata / "seadronessee" / "val"
    src = tmp_path / "flight"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    for label in sorted((sds / "labels").glob("*.txt"))[:2]:
        shutil.copy(sds / "images" / f"{label.stem}.jpg", src / "images")
        shutil.copy(label, src / "labels")
    ws = tmp_path / "ws"
    root = ws / "missions" / "m"
    store, summary = record(RecordRun(source=str(src / "images"), mission_root=root, model=REAL_WEIGHTS),
                            RecordOptions(), load_taxonomy())
    assert summary.frames == 2 and summary.tiles is not None
    ingest(src, root, load_taxonomy(), names=["swimmer", "boat", "jetski", "life_saving_appliances", "buoy"],
           class_map={"jetski": "boat", "life_saving_appliances": "buoy"})

    (name, run), = EvaluateOptions().runs([REAL_WEIGHTS]).items()
    det = run.detector
    recorded = {k: v for k, v in summary.tiles.items() if k != "imgsz"}
    assert det.settings() == recorded  # tile, overlap, full-frame pass, tile imgsz, tile batch: record's
    assert (det.tiles.imgsz, det.full.imgsz) == (SDS_CARD["tile_imgsz"], summary.tiles["imgsz"])
    assert (det.tiles.conf, det.full.conf) == (0.05, 0.05)  # the study's lowest conf; record runs at 0.1
    assert run.options.merge_box == summary.merge_box == SDS_CARD["merge_box"]
    assert run.from_card == ("tile", "tile_imgsz", "merge_box")
    parameters = store.view().mission["parameters"]
    assert run.options.describe() == {"imgsz": parameters["imgsz"], "merge_box": parameters["merge"]["box"],
                                      "tiles": {"tile": parameters["tiles"]["tile"],
                                                "overlap": parameters["tiles"]["overlap"],
                                                "full_frame": parameters["tiles"]["full_frame"],
                                                "tile_imgsz": parameters["tiles"]["tile_imgsz"]}}
    # told otherwise, the card gives only what is still open
    assert EvaluateOptions(tile=0).settled(REAL_WEIGHTS)[1] == ("merge_box",)
    told, given = EvaluateOptions(merge_box="best", tile_imgsz=640).settled(REAL_WEIGHTS)
    assert (told.tile, told.tile_imgsz, told.merge_box, given) == (SDS_CARD["tile"], 640, "best", ("tile",))

    out = subprocess.run([sys.executable, "-m", "harvest.cli", "evaluate", "--model", "models/harvest-sds.pt",
                          "--mission", "m", "--workspace", str(ws), "--out", str(tmp_path / "eval"), "--quiet"],
                         capture_output=True, text=True, cwd=REAL_WEIGHTS.parent.parent)
    assert out.returncode == 0, out.stderr
    line = (f"`harvest-sds.pt`: Tiles of {SDS_CARD['tile']} px (overlap 0.2, imgsz {SDS_CARD['tile_imgsz']}) plus "
            f"the full frame at imgsz 640, merged box {SDS_CARD['merge_box']} (from its card "
            "models/harvest-sds.json: tiles, tile imgsz, merged box).")
    assert out.stdout.splitlines()[0] == f"settings: {line}"
    report = (tmp_path / "eval" / "report.md").read_text().splitlines()
    assert report[0] == "# Evaluation of mission `m`" and report[2] == f"Settings: {line}"
    saved = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert saved["inference"] == saved["models"]["models/harvest-sds.pt"]["inference"] == run.options.describe()
