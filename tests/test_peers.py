"""The merge against its peers (harvest.evaluate.peers, method_study): the new box rules on hand-made
clusters, the peers' own code on a hand-made frame, a peer missing, and the study inside
``harvest evaluate`` on real frames with the bundled model, cross-checked against the merge and
geometry studies (different code, the same raw boxes)."""

from __future__ import annotations

import importlib.util
import shutil
import sys

import numpy as np
import pytest

from harvest.evaluate.method_study import RAW, bootstrap, method_study, paired_bootstrap, rule_name
from harvest.evaluate.operator import corrections, plan_frame
from harvest.evaluate.peers import available_peers
from harvest.merge.box_rules import medoids, within_pairs
from harvest.merge.filter import merge_boxes

HAS_SAHI = importlib.util.find_spec("sahi") is not None
HAS_WBF = importlib.util.find_spec("ensemble_boxes") is not None


def test_within_pairs_are_every_ordered_pair_of_each_cluster():
    owner = np.random.default_rng(0).integers(0, 7, 40)
    i, j = within_pairs(owner)
    got = sorted(zip(i.tolist(), j.tolist(), strict=True))
    want = sorted((a, b) for a in range(40) for b in range(40) if owner[a] == owner[b])
    assert got == want


def test_medoid_keeps_the_copies_box_where_best_keeps_a_high_scoring_box_around_them():
    copies = [[100, 100, 130, 130], [102, 101, 132, 131], [99, 100, 129, 131]]
    around = [90, 90, 150, 150]  # holds the copies (IoS 1): one cluster; the best score
    boxes, scores = np.array([around, *copies], float), [0.6, 0.3, 0.3, 0.3]
    best = merge_boxes(boxes, scores, [1] * 4, box="best").boxes
    med = merge_boxes(boxes, scores, [1] * 4, box="medoid").boxes
    assert len(best) == len(med) == 1
    assert best[0].tolist() == around
    assert med[0].tolist() in copies
    # a lone box is its own medoid
    assert medoids(boxes[:1], np.array([0.5]), np.array([0]), 1).tolist() == [0]


def test_tiles_small_encloses_tile_boxes_of_a_small_object_and_takes_the_medoid_of_a_large_one():
    small_tiles = [[200, 200, 220, 222], [203, 201, 224, 221]]
    small_full = [198, 196, 230, 230]
    large_tiles = [[600, 100, 640, 200], [560, 100, 700, 200]]  # a seam half and the whole, both from tiles
    large_full = [[562, 101, 699, 199], [561, 99, 701, 201]]
    boxes = np.array([*small_tiles, small_full, *large_tiles, *large_full], float)
    scores = np.array([0.5, 0.4, 0.6, 0.7, 0.5, 0.4, 0.4])
    tiled = np.array([True, True, False, True, True, False, False])
    m = merge_boxes(boxes, scores, [3, 3, 3, 1, 1, 1, 1], box="tiles-small", tiled=tiled)
    ref = merge_boxes(boxes, scores, [3, 3, 3, 1, 1, 1, 1], box="medoid", tiled=tiled)
    assert len(m) == 2
    small = next(b for b in m.boxes.tolist() if b[0] < 400)
    large = next(b for b in m.boxes.tolist() if b[0] >= 400)
    assert small == [200, 200, 224, 222]  # the tile boxes' enclosure; the full frame's bloated box left out
    assert large == next(b for b in ref.boxes.tolist() if b[0] >= 400)  # the medoid: a whole box, not the half
    assert large[2] - large[0] > 100
    untiled = merge_boxes(boxes, scores, [3, 3, 3, 1, 1, 1, 1], box="tiles-small")
    np.testing.assert_array_equal(untiled.boxes, ref.boxes)  # no pass information: the medoid


def _frame():
    gt = np.array([[100, 100, 140, 140], [300, 300, 330, 330]], float)
    boxes = np.array([[100, 100, 140, 140], [101, 101, 141, 141], [102, 99, 140, 139],  # three on object 0
                      [300, 300, 330, 330], [600, 600, 640, 640]], float)  # object 1; a false box
    return gt, np.array([1, 3]), boxes, np.array([0.9, 0.5, 0.4, 0.6, 0.2]), np.array([1, 1, 2, 3, 1]), None


@pytest.mark.skipif(not (HAS_SAHI and HAS_WBF), reason="the peers are not installed (pip install '.[bench]')")
def test_every_peer_runs_its_own_code_on_a_hand_made_frame():
    peers, missing = available_peers()
    assert missing == {}
    assert "numba" not in sys.modules  # ensemble-boxes' WBF module alone, not the package that needs numba
    rows, _ = method_study([_frame()], threshold=0.8, peers=peers)
    by = {r.method: r.figures() for r in rows}
    assert by[RAW] == {"recall": 1.0, "duplicates_per_object": 1.0, "boxes_per_frame": 5.0,
                       "corrections_per_frame": 3.0}  # 2 deletes of duplicates (one accept), 1 delete, 0 adds
    for name in (rule_name("tiles"), "torchvision NMS IoU 0.5, class-agnostic", "SAHI NMS IoS 0.5, class-agnostic"):
        assert by[name]["boxes_per_frame"] == 3.0 and by[name]["recall"] == 1.0, name
        assert by[name]["duplicates_per_object"] == 0.0, name
        assert by[name]["corrections_per_frame"] == 1.0, name  # the false box only
    # per class, SAHI keeps the class-2 copy of object 0: a duplicate
    assert by["SAHI NMS IoS 0.5, per class"]["duplicates_per_object"] == 0.5
    assert by["WBF IoU 0.55, class-agnostic"]["boxes_per_frame"] == 3.0


def test_a_missing_peer_is_reported_and_left_out(monkeypatch):
    monkeypatch.setitem(sys.modules, "sahi", None)  # import sahi fails as if not installed
    monkeypatch.setitem(sys.modules, "sahi.postprocess", None)
    monkeypatch.setitem(sys.modules, "sahi.postprocess.combine", None)
    rows, missing = method_study([_frame()], threshold=0.8)
    assert "sahi" in missing and "not installed" in missing["sahi"]
    assert not any(r.method.startswith("SAHI") for r in rows)
    assert any(r.method == rule_name("tiles") for r in rows) and rows[0].method == RAW


def test_a_peer_that_breaks_on_a_frame_is_said_and_the_study_goes_on():
    from harvest.evaluate.peers import Peer

    def broken(boxes, scores, classes):
        raise AttributeError("'PredictionList' object has no attribute 'to_xyxy'")  # another version's API

    rows, missing = method_study([_frame()], threshold=0.8, peers=[Peer("SAHI, a newer one", "sahi", broken)])
    assert "to_xyxy" in missing["sahi"] and "SAHI, a newer one failed" in missing["sahi"]
    assert [r.method for r in rows][0] == RAW and not any(r.method.startswith("SAHI") for r in rows)


def test_bootstrap_intervals_hold_the_figure_and_a_method_against_itself_is_zero():
    frames = [_frame(), (np.array([[10, 10, 50, 50]], float), np.array([0]), np.zeros((0, 4)), np.zeros(0),
                         np.zeros(0, dtype=np.int64), None)]
    rows, _ = method_study(frames, threshold=0.8, peers=[])
    tiles = next(r for r in rows if r.method == rule_name("tiles"))
    assert tiles.figures()["recall"] == 2 / 3
    lo, hi = bootstrap(tiles, "recall")
    assert lo <= 2 / 3 <= hi and lo < hi
    assert paired_bootstrap(tiles, tiles, "recall") == (0.0, 0.0)
    one, _ = method_study(frames[:1], threshold=0.8, peers=[])
    with pytest.raises(ValueError, match="not one study's rows"):
        paired_bootstrap(tiles, next(r for r in one if r.method == rule_name("tiles")), "recall")


def test_the_operator_counts_relabels_moves_deletes_and_adds():
    gt, gc = np.array([[0, 0, 10, 10], [50, 50, 60, 60], [80, 80, 90, 90]], float), np.array([1, 1, 2])
    pred = np.array([[0, 0, 10, 10], [52, 52, 62, 64], [200, 200, 210, 210]], float)
    plan = plan_frame(pred, [2, 1, 1], gt, gc)
    assert plan["counts"] == {"accept": 0, "relabel": 1, "move": 1, "delete": 1, "add": 1}
    assert corrections(pred, [2, 1, 1], gt, gc) == 4


def test_evaluate_reports_the_peers_beside_the_rules_on_real_frames(realdata, tmp_path):
    """The bundled model on two real North Sea frames, tiled as its card records; the method study's
    raw and rule rows agree with the merge study and the geometry study (other code, same boxes)."""
    from harvest.classes import load_taxonomy
    from harvest.dataset.ingest import ingest
    from harvest.evaluate.report import EvaluateOptions, evaluate_models
    from harvest.resources import SOURCE_ROOT
    from harvest.store import MissionStore

    src = realdata / "seadronessee" / "val"
    folder = tmp_path / "frames"
    for sub in ("images", "labels"):
        (folder / sub).mkdir(parents=True)
    stems = sorted(p.stem for p in (src / "images").glob("*.jpg"))[:2]
    for stem in stems:
        shutil.copy(src / "images" / f"{stem}.jpg", folder / "images")
        shutil.copy(src / "labels" / f"{stem}.txt", folder / "labels")
    taxonomy = load_taxonomy()
    root = tmp_path / "ws" / "missions" / "m"
    ingest(folder, root, taxonomy, names=["swimmer", "boat", "jetski", "life_saving_appliances", "buoy"],
           class_map={"jetski": "boat", "life_saving_appliances": "buoy"})
    model = SOURCE_ROOT / "models" / "harvest-sds.pt"
    options = EvaluateOptions(imgsz=640, tile=640, tile_imgsz=320, merge_box="tiles")
    report = evaluate_models(MissionStore.open(root), options.detectors([model]), taxonomy, tmp_path / "eval",
                             options=options)
    m = report["models"][str(model)]
    methods = {r["method"]: r for r in m["methods"]}
    study = next(r for r in m["merge_study"] if r["conf"] == 0.1 and r["threshold"] == 0.8)
    objects = report["objects"]
    assert objects > 0 and all(r["objects"] == objects and r["frames"] == 2 for r in methods.values())
    assert methods[RAW]["found"] == study["found_before"]
    assert methods[RAW]["boxes_per_frame"] * 2 == study["boxes_before"]
    geometry = {g["rule"]: g for g in m["merge_geometry"] if g["size"] == "all"}
    for rule, g in geometry.items():
        r = methods[rule_name(rule)]
        assert r["found"] == g["found_after"], rule
        assert r["boxes_per_frame"] * 2 == study["boxes_after"], rule  # the same clusters for every rule
        assert r["duplicates_per_object"] == pytest.approx(g["duplicates_per_object"]), rule
    assert methods[rule_name("tiles")]["boxes_per_frame"] < methods[RAW]["boxes_per_frame"]
    assert methods[rule_name("tiles")]["corrections_per_frame"] < methods[RAW]["corrections_per_frame"]
    md = (tmp_path / "eval" / "report.md").read_text()
    assert "The merge against its peers" in md and "harvest `tiles`" in md
    if report["peers_missing"]:
        assert "Peers missing" in md
    else:
        assert "SAHI GREEDYNMM IoS 0.5, per class (SAHI's default)" in methods
