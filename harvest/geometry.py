"""Pure numpy box geometry: areas, intersections, IoU / IoS, coordinate conversions.

Boxes are ``(n, 4)`` float arrays of ``x1, y1, x2, y2`` in original pixel coordinates, as in
supervision. Everything here is vectorised and has no side effects; merge and metrics build on it.

Two shapes of every overlap are offered: *pairwise* (``n x m`` matrices, for matching predictions to
ground truth) and *paired* (element-wise over two aligned arrays, for the candidate pairs the merge
filter generates, where a full matrix would not fit in memory).
"""

from __future__ import annotations

import numpy as np

OVERLAP_METRICS = ("ios", "both", "iou")


def as_boxes(boxes) -> np.ndarray:
    """Return ``boxes`` as a float64 ``(n, 4)`` array (an empty input gives ``(0, 4)``)."""
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.size == 0:
        return arr.reshape(0, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"boxes must have shape (n, 4), got {arr.shape}")
    return arr


def area(boxes: np.ndarray) -> np.ndarray:
    """Areas of xyxy boxes; zero for degenerate boxes."""
    b = as_boxes(boxes)
    return np.maximum(b[:, 2] - b[:, 0], 0.0) * np.maximum(b[:, 3] - b[:, 1], 0.0)


def paired_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection areas of ``a[k]`` and ``b[k]`` for every k (aligned arrays)."""
    w = np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0])
    h = np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1])
    return np.maximum(w, 0.0) * np.maximum(h, 0.0)


def intersection_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, m)`` intersection areas between every box of ``a`` and every box of ``b``."""
    a, b = as_boxes(a), as_boxes(b)
    w = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    h = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    return np.maximum(w, 0.0) * np.maximum(h, 0.0)


def _ratio(inter: np.ndarray, denom: np.ndarray) -> np.ndarray:
    """inter / denom, with 0 where the denominator is 0 (degenerate boxes overlap nothing)."""
    out = np.zeros_like(inter, dtype=np.float64)
    np.divide(inter, denom, out=out, where=denom > 0)
    return out


def _overlap(inter: np.ndarray, area_a: np.ndarray, area_b: np.ndarray, metric: str) -> np.ndarray:
    if metric == "ios":
        return _ratio(inter, np.minimum(area_a, area_b))
    if metric == "both":
        return _ratio(inter, np.maximum(area_a, area_b))
    if metric == "iou":
        return _ratio(inter, area_a + area_b - inter)
    raise ValueError(f"unknown overlap metric {metric!r}; expected one of {', '.join(OVERLAP_METRICS)}")


def paired_overlap(a: np.ndarray, b: np.ndarray, metric: str = "ios") -> np.ndarray:
    """Overlap of ``a[k]`` with ``b[k]``.

    ``ios``: intersection over the smaller box (the method's measure); ``both``: intersection over the
    larger box, i.e. the smaller of the two coverage ratios; ``iou``: intersection over union.
    """
    return _overlap(paired_intersection(a, b), area(a), area(b), metric)


def overlap_matrix(a: np.ndarray, b: np.ndarray, metric: str = "iou") -> np.ndarray:
    """``(n, m)`` overlap matrix (see :func:`paired_overlap` for the metrics)."""
    a, b = as_boxes(a), as_boxes(b)
    return _overlap(intersection_matrix(a, b), area(a)[:, None], area(b)[None, :], metric)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, m)`` intersection over union."""
    return overlap_matrix(a, b, "iou")


def ios_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, m)`` intersection over the smaller box."""
    return overlap_matrix(a, b, "ios")


def xyxy_to_xywhn(boxes: np.ndarray, width: float, height: float) -> np.ndarray:
    """Pixel xyxy to normalised centre-x, centre-y, width, height (the YOLO label format)."""
    b = as_boxes(boxes)
    out = np.empty_like(b)
    out[:, 0] = (b[:, 0] + b[:, 2]) / 2 / width
    out[:, 1] = (b[:, 1] + b[:, 3]) / 2 / height
    out[:, 2] = (b[:, 2] - b[:, 0]) / width
    out[:, 3] = (b[:, 3] - b[:, 1]) / height
    return out


def xywhn_to_xyxy(xywhn: np.ndarray, width: float, height: float) -> np.ndarray:
    """Normalised YOLO xywh to pixel xyxy."""
    b = as_boxes(xywhn)
    out = np.empty_like(b)
    half_w, half_h = b[:, 2] / 2, b[:, 3] / 2
    out[:, 0] = (b[:, 0] - half_w) * width
    out[:, 1] = (b[:, 1] - half_h) * height
    out[:, 2] = (b[:, 0] + half_w) * width
    out[:, 3] = (b[:, 1] + half_h) * height
    return out
