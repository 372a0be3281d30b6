"""Metrics on hand-computed cases, and cross-checked against Ultralytics' own ap_per_class."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.evaluate.metrics import (
    IOU_THRESHOLDS,
    ImageResult,
    ap_per_class,
    average_precision,
    confusion_matrix,
    duplicates_per_object,
    evaluate,
    match_predictions,
    merge_effect,
    objects_lost,
    pr_curve,
    precision_recall,
)


def test_precision_and_recall_by_their_definitions():
    assert precision_recall([True, False, True, True], n_gt=6) == (0.75, 0.5)
    assert precision_recall([], n_gt=3) == (0.0, 0.0)
    assert precision_recall([True], n_gt=0) == (1.0, 0.0)


def test_all_point_ap_by_hand():
    # ranked: TP, FP, TP with 3 objects -> recall 1/3, 1/3, 2/3; precision 1, 1/2, 2/3
    recall, precision = pr_curve([1, 0, 1], [0.9, 0.8, 0.7], n_gt=3)
    np.testing.assert_allclose(recall, [1 / 3, 1 / 3, 2 / 3])
    np.testing.assert_allclose(precision, [1, 0.5, 2 / 3])
    # envelope: 1 up to r=1/3, then 2/3 up to r=2/3, then 0: area 1/3 * 1 + 1/3 * 2/3 = 5/9
    assert average_precision(recall, precision, "all") == pytest.approx(5 / 9)


def test_precision_is_made_monotone_from_the_right():
    # the FP-then-TP zigzag: precision 1, 1/2, 2/3, 3/4 at recall 1/4 .. 3/4 -> envelope 1, 3/4, 3/4, 3/4
    recall, precision = pr_curve([1, 0, 1, 1], [4, 3, 2, 1], n_gt=4)
    assert average_precision(recall, precision, "all") == pytest.approx(0.25 * 1 + 0.5 * 0.75)


def test_perfect_and_useless_detectors():
    r, p = pr_curve([1, 1, 1], [0.9, 0.5, 0.2], n_gt=3)
    assert average_precision(r, p, "all") == pytest.approx(1.0)
    assert average_precision(r, p, "101") == pytest.approx(1.0, abs=0.01)
    r, p = pr_curve([0, 0], [0.9, 0.5], n_gt=3)
    assert average_precision(r, p, "all") == 0.0
    assert average_precision(r, p, "101") == 0.0
    with pytest.raises(ValueError, match="unknown AP method"):
        average_precision(r, p, "voc07")


def test_matching_is_class_aware_one_to_one_and_by_score():
    gt = [[0, 0, 10, 10], [20, 0, 30, 10]]
    gt_cls = [0, 1]
    pred = [[0, 0, 10, 10], [0, 0, 10, 11], [20, 0, 30, 10], [20, 0, 30, 10]]
    scores = [0.9, 0.95, 0.8, 0.7]
    classes = [0, 0, 0, 1]
    tp = match_predictions(pred, scores, classes, gt, gt_cls, [0.5, 0.95])
    # the 0.95 box takes object 0 first (IoU 0.91), so the exact 0.9 box is a duplicate: FP
    assert tp[:, 0].tolist() == [False, True, False, True]
    # at IoU 0.95 the 0.95 box (IoU 0.909) misses, so the exact box gets the object after all
    assert tp[:, 1].tolist() == [True, False, False, True]


def test_evaluate_gives_map_and_per_class_rows():
    im = ImageResult.of(
        pred_boxes=[[0, 0, 10, 10], [50, 50, 60, 60], [20, 0, 30, 10]],
        pred_scores=[0.9, 0.8, 0.3],
        pred_classes=[0, 0, 1],
        gt_boxes=[[0, 0, 10, 10], [20, 0, 30, 10]],
        gt_classes=[0, 1],
    )
    rep = evaluate([im], names=["boat", "ship"], conf=0.25, method="all")
    boat, ship = rep.rows
    assert (boat.name, boat.n_gt, boat.n_pred) == ("boat", 1, 2)
    assert boat.precision == 0.5 and boat.recall == 1.0
    assert boat.ap50 == pytest.approx(1.0) and boat.ap50_95 == pytest.approx(1.0)
    assert ship.ap50 == pytest.approx(1.0)
    assert rep.map50 == pytest.approx(1.0)
    assert rep.precision == pytest.approx(2 / 3) and rep.recall == 1.0
    assert "boat" in rep.table() and "all" in rep.table().splitlines()[-1]
    high = evaluate([im], names=["boat", "ship"], conf=0.5)
    assert high.rows[1].recall == 0.0  # the ship scored 0.3


def test_confusion_matrix_has_background_row_and_column():
    im = ImageResult.of(
        pred_boxes=[[0, 0, 10, 10], [20, 0, 30, 10], [100, 100, 110, 110], [0, 0, 10, 10]],
        pred_scores=[0.9, 0.9, 0.9, 0.1],
        pred_classes=[1, 1, 2, 0],
        gt_boxes=[[0, 0, 10, 10], [20, 0, 30, 10], [60, 60, 70, 70]],
        gt_classes=[0, 1, 2],
    )
    m = confusion_matrix([im], n_classes=3, conf=0.25)
    expected = np.zeros((4, 4), int)
    expected[1, 0] = 1  # a boat called ship
    expected[1, 1] = 1  # a ship called ship
    expected[2, 3] = 1  # a false alarm
    expected[3, 2] = 1  # a missed buoy
    np.testing.assert_array_equal(m, expected)
    assert m.sum() == 4


def test_duplicates_per_object_and_objects_lost():
    gt = np.array([[0, 0, 10, 10], [30, 0, 40, 10], [60, 0, 70, 10]], float)
    before = np.array([[0, 0, 10, 10], [0, 0, 10, 11], [1, 0, 10, 10], [30, 0, 40, 10], [60, 0, 70, 10]], float)
    assert duplicates_per_object(before, gt).tolist() == [2, 0, 0]
    # a merge that swallowed object 2 into object 1's box and cleaned object 0
    after = np.array([[0, 0, 10, 11], [30, 0, 70, 10]], float)
    assert duplicates_per_object(after, gt).tolist() == [0, 0, 0]
    assert objects_lost(gt, before, after).tolist() == [1, 2]
    eff = merge_effect([(gt, before, after)])
    assert (eff.n_objects, eff.boxes_before, eff.boxes_after) == (3, 5, 2)
    assert eff.duplicates_per_object_before == pytest.approx(2 / 3)
    assert eff.duplicates_per_object_after == 0.0
    assert eff.recall_before == 1.0 and eff.recall_after == pytest.approx(1 / 3)
    assert eff.lost == 2


def test_empty_inputs_do_not_crash_and_score_zero():
    empty = ImageResult.of(np.zeros((0, 4)), [], [], np.zeros((0, 4)), [])
    rep = evaluate([empty])
    assert rep.rows == () and rep.map50 == 0.0
    assert confusion_matrix([empty], 2).sum() == 0
    assert duplicates_per_object([], [[0, 0, 1, 1]]).tolist() == [0]


# --- cross-check against Ultralytics -------------------------------------------------------------


def _random_detections(rng, n_pred, n_gt, n_classes):
    """A tp table that is monotone in IoU (a hit at 0.9 is a hit at 0.5), unique scores."""
    pred_cls = rng.integers(0, n_classes, n_pred)
    target_cls = rng.integers(0, n_classes, n_gt)
    best_iou = np.where(rng.random(n_pred) < 0.6, rng.uniform(0.3, 1.0, n_pred), 0.0)
    tp = best_iou[:, None] >= IOU_THRESHOLDS[None, :]
    conf = rng.permutation(n_pred) / n_pred + rng.uniform(0, 1e-4, n_pred)
    return tp, conf, pred_cls, target_cls


@pytest.mark.parametrize("seed", range(25))
def test_ap_per_class_agrees_with_ultralytics(seed):
    from harvest.onboard.detect import import_ultralytics

    import_ultralytics()
    from ultralytics.utils.metrics import ap_per_class as ul_ap_per_class
    from ultralytics.utils.metrics import compute_ap

    rng = np.random.default_rng(seed)
    n_pred = int(rng.integers(1, 300))
    tp, conf, pred_cls, target_cls = _random_detections(rng, n_pred, int(rng.integers(1, 200)), 6)
    ours = ap_per_class(tp, conf, pred_cls, target_cls, method="101")
    theirs = ul_ap_per_class(tp, conf, pred_cls, target_cls)
    ul_ap, ul_classes = theirs[5], theirs[6]
    np.testing.assert_array_equal(ours.classes, ul_classes)
    np.testing.assert_allclose(ours.ap, ul_ap, atol=1e-6, rtol=0)
    # and the single-curve function on one curve of the table
    r, p = pr_curve(tp[:, 0], conf, n_gt=len(target_cls))
    assert average_precision(r, p, "101") == pytest.approx(compute_ap(r, p)[0], abs=1e-6)
