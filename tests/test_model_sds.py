"""The bundled real-footage model: it loads, records a real 4K frame with the tiles its card names,
and finds the swimmer the labels have."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from harvest.geometry import iou_matrix
from harvest.store import MissionStore

ROOT = Path(__file__).resolve().parent.parent
SDS_WEIGHTS = ROOT / "models" / "harvest-sds.pt"


def test_the_card_names_its_source_licence_classes_recipe_and_checksum():
    from harvest.onboard.detect import file_sha256

    card = json.loads(SDS_WEIGHTS.with_suffix(".json").read_text())
    assert card["sha256"] == file_sha256(SDS_WEIGHTS)
    chosen = card["selection"]["chosen"]  # chosen on the held-out part's val half (harvest.model.sds)
    assert card["selection"]["on"] == "val"
    assert card["recording"] == {"tile": 640, "tile_imgsz": int(chosen["variant"].rsplit("-", 1)[1]),
                                 "merge_box": chosen["box_rule"]}
    test = card["test"]  # reported on the test half, with its bootstrap interval
    lo, hi = test["intervals"]["recall"]
    assert lo <= test["recall"] <= hi and test["methods"][f"harvest `{chosen['box_rule']}`"]["recall"] == test["recall"]
    assert test["duplicates_per_object"] <= 0.05
    from harvest.model.sds_split import COCO, frame_groups, heldout_parts, split_parts

    groups = frame_groups(COCO)
    halves = heldout_parts(split_parts(groups, seed=0), groups)
    assert test["frames"] == sum(h == "test" for h in halves.values()) > 0  # the test half, not the whole part
    text = SDS_WEIGHTS.with_suffix(".md").read_text()
    for words in ("SeaDronesSee", "Varga", "WACV 2022", "No licence from the authors", "research use",
                  "boat (includes jetski)", "buoy (includes life-saving appliances)", card["sha256"]):
        assert words in text, words


def test_record_uses_the_real_footage_model_and_finds_the_swimmer_in_a_4k_frame(realdata, tmp_path):
    # 3840x2160, DJI M210: boats and one swimmer at the bottom edge. Its flight is in the held-out part
    # of harvest.model.sds_split, so the model never trained on it (it finds that swimmer in 1 of the 7 frames;
    # docs/real-data.md)
    stem = "15976"
    from harvest.model.sds_split import COCO, frame_groups, split_parts

    assert split_parts(frame_groups(COCO))[f"{stem}.jpg"] == "heldout"  # never trained on
    frames = tmp_path / "frames"
    frames.mkdir()
    shutil.copy(realdata / "seadronessee" / "val" / "images" / f"{stem}.jpg", frames)
    out = subprocess.run([sys.executable, "-m", "harvest.cli", "record", str(frames), "--workspace",
                          str(tmp_path / "ws"), "--mission", "k4", "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "model: harvest-sds.pt, tiles of 640 px at imgsz 320" in out.stdout  # the card's settings, by default
    card = json.loads(SDS_WEIGHTS.with_suffix(".json").read_text())
    assert f"merged box: {card['recording']['merge_box']}" in out.stdout
    view = MissionStore.open(tmp_path / "ws" / "missions" / "k4").view()
    assert any(d.tile for d in view.detections(kind="raw"))
    labels = [line.split() for line in (realdata / "seadronessee" / "val" / "labels" / f"{stem}.txt").open()]
    swimmers = np.array([[(float(x) - float(w) / 2) * 3840, (float(y) - float(h) / 2) * 2160,
                          (float(x) + float(w) / 2) * 3840, (float(y) + float(h) / 2) * 2160]
                         for c, x, y, w, h in labels if c == "0"])
    merged = [d for d in view.detections(kind="merged") if d.class_name == "swimmer"]
    assert len(swimmers) == 1 and merged
    assert iou_matrix(np.array([d.box for d in merged]), swimmers).max() >= 0.5


def test_the_cards_merge_box_applies_unless_one_is_asked_for():
    from harvest.merge.box_rules import DEFAULT_BOX_RULE
    from harvest.onboard.recorder import RecordOptions
    from harvest.onboard.run import card_settings

    card = json.loads(SDS_WEIGHTS.with_suffix(".json").read_text())
    assert card["recording"]["merge_box"] != DEFAULT_BOX_RULE  # else this test could not fail
    assert card_settings(SDS_WEIGHTS, RecordOptions()).merge_box == card["recording"]["merge_box"]
    assert card_settings(SDS_WEIGHTS, RecordOptions(merge_box="best")).merge_box == "best"
    # --tile given: the card's tiles yield, its merged box still applies (an untiled run makes it weighted)
    assert card_settings(SDS_WEIGHTS, RecordOptions(tile=0)).merge_box == card["recording"]["merge_box"]
    # a model whose card names no rule (the demo model) records with the default
    from harvest.model.demo import DEMO_WEIGHTS

    assert card_settings(DEMO_WEIGHTS, RecordOptions()).merge_box == DEFAULT_BOX_RULE


def test_a_card_naming_an_unknown_merge_box_is_an_error_that_names_the_card(tmp_path):
    import pytest

    from harvest.onboard.detect import DetectorError
    from harvest.onboard.recorder import RecordOptions
    from harvest.onboard.run import card_settings

    weights = tmp_path / "m.pt"
    weights.write_bytes(b"never loaded")
    (tmp_path / "m.json").write_text(json.dumps({"recording": {"tile": 640, "merge_box": "median"}}))
    with pytest.raises(DetectorError, match=r"m\.json: recording\.merge_box 'median' is not a merged-box rule"):
        card_settings(weights, RecordOptions())
    assert card_settings(weights, RecordOptions(merge_box="best")).merge_box == "best"  # asked for: the card yields


def test_a_card_whose_tile_settings_are_not_numbers_is_an_error_that_names_the_card(tmp_path):
    """A hand-edited card ("tile": "640", a fraction for the tile imgsz, "full_frame": "no") is refused
    naming the card and the field, before any model loads; a card that says full_frame false drops
    the full-frame pass (record and evaluate read it alike: harvest.onboard.run.card_choices)."""
    import pytest

    from harvest.onboard.detect import DetectorError
    from harvest.onboard.recorder import RecordOptions
    from harvest.onboard.run import card_choices

    weights = tmp_path / "m.pt"
    weights.write_bytes(b"never loaded")
    card = tmp_path / "m.json"
    for recording, field in (({"tile": "640"}, "tile '640'"), ({"tile": 640, "tile_imgsz": 320.5}, "tile_imgsz 320.5"),
                             ({"tile": 640, "full_frame": "no"}, "full_frame 'no'")):
        card.write_text(json.dumps({"recording": recording}))
        with pytest.raises(DetectorError, match=rf"m\.json: recording\.{field} is not a"):
            card_choices(weights, RecordOptions())
    card.write_text(json.dumps({"recording": {"tile": 512, "tile_imgsz": 256, "full_frame": False}}))
    options, from_card = card_choices(weights, RecordOptions())
    assert (options.tile, options.tile_imgsz, options.full_frame) == (512, 256, False)
    assert from_card == ("tile", "tile_imgsz", "full_frame")
    options, from_card = card_choices(weights, RecordOptions(tile_imgsz=512, merge_box="best"))
    assert (options.tile, options.tile_imgsz, from_card) == (512, 512, ("tile", "full_frame"))  # given: kept
