"""The merged box's geometry: enclose (the paper), best, weighted, anchored, fuse, tiles; same clusters for all."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.merge.box_rules import BOX_RULES
from harvest.merge.filter import merge_boxes
from harvest.synth import duplicate_scene

SHIFTED = np.array([[100, 100, 130, 130], [104, 102, 134, 132], [97, 99, 127, 129]], float)
SCORES = np.array([0.6, 0.3, 0.1])


def test_shifted_copies_enclose_bloats_weighted_and_fuse_average_best_keeps_its_box():
    boxes = {r: merge_boxes(SHIFTED, SCORES, [3, 3, 3], box=r).boxes for r in BOX_RULES}
    assert all(len(b) == 1 for b in boxes.values())
    assert boxes["enclose"][0].tolist() == [97, 99, 134, 132]
    assert boxes["best"][0].tolist() == [100, 100, 130, 130]
    expected = (SHIFTED * SCORES[:, None]).sum(0) / SCORES.sum()
    np.testing.assert_allclose(boxes["weighted"][0], expected)
    np.testing.assert_allclose(boxes["fuse"][0], expected)  # all three are copies of the best
    w = lambda b: b[2] - b[0]  # noqa: E731
    assert w(boxes["enclose"][0]) > w(boxes["weighted"][0])


def test_fuse_encloses_a_seam_half_into_the_whole_box_where_averaging_would_shrink_it():
    """The best score is on the half a tile border cut; the neighbouring tile saw the whole."""
    half, whole = [600, 100, 640, 130], [580, 100, 660, 130]
    m = {r: merge_boxes([half, whole], [0.7, 0.5], [0, 0], box=r).boxes[0].tolist() for r in BOX_RULES}
    assert m["fuse"] == whole and m["enclose"] == whole
    assert m["best"] == half
    assert m["weighted"][2] - m["weighted"][0] < 80  # the average is shorter than the object


def test_a_part_inside_the_best_box_changes_nothing_under_fuse():
    whole, part = [100, 100, 200, 160], [110, 110, 150, 150]
    assert merge_boxes([whole, part], [0.6, 0.4], [0, 0], box="fuse").boxes[0].tolist() == whole


@pytest.mark.parametrize("seed", range(5))
def test_every_rule_keeps_the_clusters_scores_and_classes_and_stays_inside_the_enclosure(seed):
    scene = duplicate_scene(400, seed=seed)
    ref = merge_boxes(scene.boxes, scene.scores, scene.class_ids, protected=(3, 4))
    some_tiled = np.random.default_rng(seed).random(len(scene.boxes)) < 0.5  # exercises the tiles rule's own path
    for rule, tiled in [(r, None) for r in BOX_RULES] + [("tiles", some_tiled), ("tiles", ~some_tiled)]:
        m = merge_boxes(scene.boxes, scene.scores, scene.class_ids, protected=(3, 4), box=rule, tiled=tiled)
        assert [x.tolist() for x in m.members] == [x.tolist() for x in ref.members]
        np.testing.assert_array_equal(m.scores, ref.scores)
        np.testing.assert_array_equal(m.class_ids, ref.class_ids)
        assert (m.boxes[:, :2] >= ref.boxes[:, :2] - 1e-9).all() and (m.boxes[:, 2:] <= ref.boxes[:, 2:] + 1e-9).all()
        assert (m.boxes[:, 2:] > m.boxes[:, :2]).all()


def test_an_unknown_rule_is_refused():
    with pytest.raises(ValueError, match="merge box rule"):
        merge_boxes(SHIFTED, SCORES, [0, 0, 0], box="median")


def test_geometry_study_counts_losses_and_tightness_by_size():
    from harvest.evaluate.geometry_study import geometry_study

    gt = np.array([[100, 100, 129, 129], [400, 400, 600, 600]], float)  # a 29-px swimmer, a 200-px boat
    boxes = np.array([[100, 100, 129, 129], [108, 106, 140, 140], [92, 96, 124, 126],   # shifted copies
                      [400, 400, 600, 600], [405, 400, 600, 605]], float)
    scores = np.array([0.6, 0.5, 0.4, 0.9, 0.5])
    rows = geometry_study([(gt, boxes, scores, np.array([3, 3, 3, 0, 0]))], threshold=0.5)
    by = {(r["rule"], r["size"]): r for r in rows}
    small_enclose, small_best = by[("enclose", "small <32")], by[("best", "small <32")]
    assert small_enclose["objects"] == 1 and small_enclose["found_before"] == 1
    assert small_enclose["lost"] == 1 and small_enclose["found_after"] == 0  # the union outgrew the swimmer
    assert small_best["lost"] == 0 and small_best["mean_iou"] == 1.0
    assert by[("enclose", "large >96")]["lost"] == 0
    assert by[("fuse", "all")]["objects"] == 2
    assert small_enclose["lost_geometry"] == 1 and small_enclose["lost_joined"] == 0  # one object, a bad box


def test_an_object_lost_because_the_filter_joined_it_with_another_is_told_apart():
    """Two swimmers side by side and a box around both: the three form one cluster, so one merged box
    cannot find both swimmers whatever the rule; the study says the loss was a join, not the box."""
    from harvest.evaluate.geometry_study import geometry_study, joined_objects
    from harvest.merge.filter import merge_boxes

    gt = np.array([[100, 100, 120, 130], [121, 100, 141, 130]], float)
    boxes = np.array([[100, 100, 120, 130], [121, 100, 141, 130], [99, 99, 142, 131]], float)
    scores = np.array([0.5, 0.4, 0.6])
    m = merge_boxes(boxes, scores, [3, 3, 3], threshold=0.8)
    assert len(m) == 1
    assert joined_objects(m.members, boxes, gt).tolist() == [True, True]
    rows = {r["rule"]: r for r in geometry_study([(gt, boxes, scores, np.array([3, 3, 3]))], threshold=0.8)
            if r["size"] == "all"}
    for rule, r in rows.items():
        assert r["found_before"] == 2 and r["lost"] >= 1, rule
        assert r["lost_joined"] == r["lost"] and r["lost_geometry"] == 0, rule


def test_anchored_keeps_the_best_swimmer_of_a_joined_group_where_weighted_lands_between_them():
    """Two swimmers side by side and a box around both form one cluster. ``weighted`` averages all
    three into a box that finds neither; ``anchored`` averages only the best box's copies (here none
    but itself), so one swimmer is still found."""
    a, b, group = [100, 100, 120, 130], [121, 100, 141, 130], [99, 99, 142, 131]
    boxes, scores = np.array([a, b, group], float), np.array([0.6, 0.4, 0.5])
    out = {r: merge_boxes(boxes, scores, [3, 3, 3], box=r).boxes for r in ("weighted", "anchored")}
    assert out["anchored"][0].tolist() == a
    from harvest.geometry import iou_matrix

    assert iou_matrix(out["weighted"], np.array([a, b], float)).max() < 0.5
    shifted = {r: merge_boxes(SHIFTED, SCORES, [3, 3, 3], box=r).boxes[0] for r in ("weighted", "anchored")}
    np.testing.assert_allclose(shifted["anchored"], shifted["weighted"])  # copies of one object: the same box


def test_tiles_encloses_what_the_tiles_found_and_leaves_the_full_frames_loose_box_out():
    """One swimmer: a seam half from one tile, its whole from the next, and the full-frame pass's looser
    box around it; and an object only the full frame saw, which keeps the weighted box of its boxes."""
    half, whole, loose = [600, 100, 640, 130], [590, 100, 650, 130], [584, 94, 658, 138]
    far = np.array([[900, 500, 960, 560], [904, 502, 966, 564]], float)
    boxes = np.array([half, whole, loose, *far], float)
    scores = np.array([0.7, 0.5, 0.6, 0.4, 0.2])
    tiled = [True, True, False, False, False]
    m = merge_boxes(boxes, scores, [3] * 5, box="tiles", tiled=tiled)
    assert len(m) == 2
    got = {tuple(np.round(b).astype(int).tolist()) for b in m.boxes}
    weighted_far = (far * scores[3:, None]).sum(0) / scores[3:].sum()
    assert tuple(whole) in got  # the tiles' enclosing box: the whole, not the loose full-frame one
    assert tuple(np.round(weighted_far).astype(int).tolist()) in got
    # without pass information (an untiled recording) it is the weighted box
    untiled = merge_boxes(boxes, scores, [3] * 5, box="tiles")
    np.testing.assert_allclose(untiled.boxes, merge_boxes(boxes, scores, [3] * 5, box="weighted").boxes)
    with pytest.raises(ValueError, match="tiled has 2 entries for 5 boxes"):
        merge_boxes(boxes, scores, [3] * 5, box="tiles", tiled=[True, False])
