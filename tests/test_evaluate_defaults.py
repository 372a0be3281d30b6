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
    assert start.options == EvaluateOptions(imgsz=320, tile=None, merge_box="best")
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
    assert start.options == EvaluateOptions(imgsz=256, tile=512, tile_imgsz=256, full_frame=False)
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
    assert start.recorded and start.options == EvaluateOptions()
