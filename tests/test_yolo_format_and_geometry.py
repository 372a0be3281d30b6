"""YOLO label text and box conversions."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.geometry import ios_matrix, iou_matrix, overlap_matrix, xywhn_to_xyxy, xyxy_to_xywhn
from harvest.yolo_format import LabelError, format_yolo_txt, parse_yolo_txt


def test_round_trip_of_label_text():
    text = "0 0.500000 0.500000 0.200000 0.100000 0.910000\n3 0.100000 0.200000 0.050000 0.050000 0.120000\n"
    labels = parse_yolo_txt(text)
    assert labels.class_ids.tolist() == [0, 3]
    assert labels.conf.tolist() == [0.91, 0.12]
    assert format_yolo_txt(labels.class_ids, labels.xywhn, labels.conf) == text
    assert parse_yolo_txt("\n\n").class_ids.shape == (0,)
    assert parse_yolo_txt("1 0.5 0.5 0.1 0.1\n").conf is None


def test_a_segmentation_polygon_is_read_as_its_bounding_box_beside_plain_boxes():
    text = "2 0.1 0.2 0.3 0.2 0.3 0.6 0.1 0.6\n0 0.5 0.5 0.2 0.1\n4 0.70 0.70 0.90 0.75 0.80 0.95\n"
    labels = parse_yolo_txt(text)
    assert labels.class_ids.tolist() == [2, 0, 4] and labels.conf is None
    np.testing.assert_allclose(labels.xywhn, [[0.2, 0.4, 0.2, 0.4], [0.5, 0.5, 0.2, 0.1], [0.8, 0.825, 0.2, 0.25]])
    # a segment model's prediction with save_conf=True: the polygon, then its confidence
    predicted = parse_yolo_txt("1 0.1 0.1 0.3 0.1 0.2 0.4 0.87\n")
    np.testing.assert_allclose(predicted.xywhn, [[0.2, 0.25, 0.2, 0.3]])
    assert predicted.conf.tolist() == [0.87]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("0 0.5 0.5 0.1\n", "line 1: expected"),
        ("0 0.1 0.1 0.2 0.1 0.2 1.4\n", "polygon points outside"),
        ("0 0.1 0.1 0.1 0.1 0.1 0.1\n", "positive"),  # a polygon of one point has no area
        ("0 0.5 0.5 0.1 0.1\n0 0.5 x 0.1 0.1\n", "line 2: not a number"),
        ("0 1.2 0.5 0.1 0.1\n", "outside \\[0, 1\\]"),
        ("0 0.5 0.5 -0.1 0.1\n", "positive"),
        ("1.5 0.5 0.5 0.1 0.1\n", "class must be a non-negative integer"),
        ("-1 0.5 0.5 0.1 0.1\n", "class must be"),
        ("0 nan 0.5 0.1 0.1\n", "line 1: not a finite number: cx 'nan'$"),
        ("0 0.5 0.5 inf 0.1\n", "line 1: not a finite number: w 'inf'$"),
        ("0 0.5 0.5 0.1 0.1 NaN\n", "not a finite number: conf 'NaN'$"),
        ("nan 0.5 0.5 0.1 0.1\n", "not a finite number: class 'nan'$"),
        ("0 0.1 0.1 0.3 -inf 0.2 0.4\n", "not a finite number: y2 '-inf'$"),
    ],
)
def test_malformed_label_lines_are_named(text, message):
    with pytest.raises(LabelError, match=message):
        parse_yolo_txt(text)


def test_xyxy_and_normalised_xywh_invert_each_other():
    boxes = np.array([[10, 20, 110, 70], [0, 0, 1920, 1080]], float)
    xywhn = xyxy_to_xywhn(boxes, 1920, 1080)
    np.testing.assert_allclose(xywhn[1], [0.5, 0.5, 1, 1])
    np.testing.assert_allclose(xywhn_to_xyxy(xywhn, 1920, 1080), boxes)


def test_overlap_matrices_by_hand():
    a = np.array([[0, 0, 10, 10]], float)
    b = np.array([[5, 0, 15, 10], [2, 2, 4, 4], [20, 20, 30, 30]], float)
    np.testing.assert_allclose(iou_matrix(a, b), [[50 / 150, 4 / 100, 0]])
    np.testing.assert_allclose(ios_matrix(a, b), [[0.5, 1.0, 0]])
    np.testing.assert_allclose(overlap_matrix(a, b, "both"), [[0.5, 0.04, 0]])
    assert overlap_matrix(np.zeros((0, 4)), b).shape == (0, 3)
    degenerate = np.array([[3, 3, 3, 3]], float)
    assert ios_matrix(degenerate, a).tolist() == [[0.0]]
