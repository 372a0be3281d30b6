"""Where boxes come from, with tiled inference: which pass finds each object, and which passes
make the duplicates the merge must remove.

A tiled run has one full-frame pass and one pass per tile, and every raw box remembers its pass
(:class:`harvest.onboard.tiles.TiledDetections`). On ground truth that answers three questions a user of
tiling asks (the SAHI issue tracker asks them too):

* **Recall by pass**: objects found (IoU >= 0.5, any class) by the full frame only, by tiles only,
  by both. Tiles that find nothing the full frame does not are not worth their cost.
* **Duplicates by source**: an object's extra boxes from one pass (the model firing several boxes
  at a low confidence) against extra boxes from overlapping passes (the same object in two tiles,
  or in a tile and the full frame).
* **Seam fragments**: boxes that lie inside an object (IoS >= 0.8) without matching it, found in a
  tile whose border cuts the object: the half-objects of slice borders.
"""

from __future__ import annotations

import numpy as np

from harvest.geometry import as_boxes, ios_matrix, iou_matrix

MATCH_IOU = 0.5
FRAGMENT_IOS = 0.8


def _cut_by_window(gt: np.ndarray, window: np.ndarray) -> bool:
    x1, y1, x2, y2 = window
    inside_x = gt[0] < x1 < gt[2] or gt[0] < x2 < gt[2]
    inside_y = gt[1] < y1 < gt[3] or gt[1] < y2 < gt[3]
    return bool(inside_x or inside_y)


def pass_study(frames) -> dict:
    """``frames``: (gt boxes, raw boxes, windows) per frame, windows NaN for the full-frame pass."""
    tot = {"objects": 0, "found_full_only": 0, "found_tiles_only": 0, "found_both": 0, "missed": 0,
           "duplicates_within_pass": 0, "duplicates_across_passes": 0, "seam_fragments": 0,
           "boxes_full": 0, "boxes_tiles": 0}
    for gt, boxes, windows in frames:
        gt, boxes = as_boxes(gt), as_boxes(boxes)
        windows = np.asarray(windows, dtype=np.float64).reshape(-1, 4)
        full = np.isnan(windows[:, 0])
        tot["objects"] += len(gt)
        tot["boxes_full"] += int(full.sum())
        tot["boxes_tiles"] += int((~full).sum())
        if not len(gt):
            continue
        if not len(boxes):
            tot["missed"] += len(gt)
            continue
        iou = iou_matrix(boxes, gt)
        best = np.argmax(iou, axis=1)
        matched = iou[np.arange(len(boxes)), best] >= MATCH_IOU
        for g in range(len(gt)):
            mine = np.flatnonzero(matched & (best == g))
            by_full, by_tiles = bool(full[mine].any()), bool((~full[mine]).any())
            key = ("found_both" if by_full and by_tiles else "found_full_only" if by_full
                   else "found_tiles_only" if by_tiles else "missed")
            tot[key] += 1
            if len(mine) > 1:
                passes = {"full" if np.isnan(w[0]) else tuple(w) for w in windows[mine]}
                tot["duplicates_across_passes"] += len(passes) - 1
                tot["duplicates_within_pass"] += len(mine) - len(passes)
        ios = ios_matrix(boxes, gt)
        for b in np.flatnonzero(~matched & ~full):
            g = int(np.argmax(ios[b]))
            if ios[b, g] >= FRAGMENT_IOS and _cut_by_window(gt[g], windows[b]):
                tot["seam_fragments"] += 1
    n = max(1, tot["objects"])
    tot["recall_full"] = (tot["found_full_only"] + tot["found_both"]) / n
    tot["recall_tiles"] = (tot["found_tiles_only"] + tot["found_both"]) / n
    tot["recall_any"] = (tot["objects"] - tot["missed"]) / n
    return tot
