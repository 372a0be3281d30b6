"""The merged box's geometry, measured: each rule of harvest.merge.box_rules by object size.

For every rule the clusters are the same (the filter's), so the rules differ only in the box they
keep. Objects are bucketed by size (the square root of the ground-truth area: under 32 px, 32-96,
over 96, the COCO cut-offs). Per bucket and rule:

* ``duplicates_per_object``: merged boxes matched to an object (IoU >= 0.5) beyond the first;
* ``lost``: objects some raw box found (IoU >= 0.5) that no merged box finds;
* ``mean_iou``: the mean IoU of each found object with its best merged box (how tight labels are);
* why each lost object was lost: ``lost_joined``, its cluster also holds a raw box that finds another
  object (the filter made two found objects one; one box cannot find both, whatever the rule), or
  ``lost_geometry``, no raw box in its cluster finds another object and the rule's box missed it
  (what a better rule could save; boxes that find nothing, a box around a group say, may be there);
  ``lost_near``: lost objects whose best merged box still has IoU >= 0.4 with them (near misses).

The default rule is read from this table (see README).
"""

from __future__ import annotations

import numpy as np

from harvest.evaluate.metrics import duplicates_of, hits_per_object, lost_of
from harvest.geometry import as_boxes, iou_matrix
from harvest.merge.box_rules import BOX_RULES, cluster_boxes
from harvest.merge.filter import merge_boxes

SIZES = (("small <32", 0.0, 32.0), ("medium 32-96", 32.0, 96.0), ("large >96", 96.0, np.inf))
MATCH_IOU = 0.5
NEAR_IOU = 0.4
"""A lost object whose best merged box still has this IoU with it is a near miss (``lost_near``)."""


def _bucket(gt: np.ndarray) -> np.ndarray:
    side = np.sqrt(np.maximum(gt[:, 2] - gt[:, 0], 0) * np.maximum(gt[:, 3] - gt[:, 1], 0))
    out = np.zeros(len(gt), dtype=np.int64)
    for k, (_, lo, hi) in enumerate(SIZES):
        out[(side >= lo) & (side < hi)] = k
    return out


def joined_objects(members, raw_boxes, gt: np.ndarray) -> np.ndarray:
    """Per object: True when a cluster holds a raw box that finds it (IoU >= 0.5, its best match) and
    a raw box that finds another object. The clusters are the same for every rule, so this is too."""
    out = np.zeros(len(gt), dtype=bool)
    raw = as_boxes(raw_boxes)
    if not len(raw) or not len(gt):
        return out
    m = iou_matrix(raw, gt)
    best = np.argmax(m, axis=1)
    finds = np.where(m[np.arange(len(raw)), best] >= MATCH_IOU, best, -1)
    for member in members:
        objects = np.unique(finds[np.asarray(member, dtype=np.int64)])
        objects = objects[objects >= 0]
        if len(objects) > 1:
            out[objects] = True
    return out


def geometry_study(frames, *, threshold: float, protected=()) -> list[dict]:
    """``frames``: (gt boxes, raw boxes, scores, classes[, tiled]) per frame, raw boxes already at the
    conf studied; ``tiled`` (bools, or None untiled): which boxes a tile pass found, for the ``tiles``
    rule. One row per rule and size bucket, plus an "all" bucket per rule."""
    acc = {(r, k): {"objects": 0, "found_before": 0, "found_after": 0, "lost": 0, "lost_joined": 0, "lost_near": 0,
                    "duplicates": 0, "iou_sum": 0.0} for r in BOX_RULES for k in range(len(SIZES) + 1)}
    for gt, boxes, scores, classes, *rest in frames:
        tiled = rest[0] if rest else None
        gt = as_boxes(gt)
        if not len(gt):
            continue
        bucket = _bucket(gt)
        hits_before = hits_per_object(boxes, gt, MATCH_IOU)
        # the clusters are the same for every rule: merge once, then make each rule's box per cluster
        m = merge_boxes(boxes, scores, classes, threshold=threshold, protected=protected)
        joined = joined_objects(m.members, boxes, gt)
        raw = (as_boxes(boxes), np.asarray(scores, np.float64), np.asarray(classes, np.int64))
        for rule in BOX_RULES:
            kept = cluster_boxes(rule, *raw, m.owner, m.boxes, tiled)
            hits = hits_per_object(kept, gt, MATCH_IOU)
            best_iou = iou_matrix(kept, gt).max(axis=0) if len(kept) else np.zeros(len(gt))
            lost = lost_of(hits_before, hits)
            near = lost & (best_iou >= NEAR_IOU)
            for k in (*range(len(SIZES)), len(SIZES)):
                sel = bucket == k if k < len(SIZES) else np.ones(len(gt), bool)
                a = acc[(rule, k)]
                a["objects"] += int(sel.sum())
                a["found_before"] += int((hits_before[sel] > 0).sum())
                a["found_after"] += int((hits[sel] > 0).sum())
                a["lost"] += int(lost[sel].sum())
                a["lost_joined"] += int((lost & joined)[sel].sum())
                a["lost_near"] += int(near[sel].sum())
                a["duplicates"] += int(duplicates_of(hits[sel]).sum())
                a["iou_sum"] += float(best_iou[sel & (hits > 0)].sum())
    rows = []
    names = [s[0] for s in SIZES] + ["all"]
    for (rule, k), a in acc.items():
        rows.append({
            "rule": rule, "size": names[k], "objects": a["objects"], "found_before": a["found_before"],
            "found_after": a["found_after"], "lost": a["lost"], "lost_joined": a["lost_joined"],
            "lost_geometry": a["lost"] - a["lost_joined"], "lost_near": a["lost_near"],
            "duplicates_per_object": a["duplicates"] / a["objects"] if a["objects"] else 0.0,
            "mean_iou": a["iou_sum"] / a["found_after"] if a["found_after"] else 0.0,
            "kept_share": a["found_after"] / a["found_before"] if a["found_before"] else 0.0,
        })
    return rows


def plot_geometry_study(rows: list[dict], path, title: str) -> None:
    """Two panels by size bucket: objects kept by the merge (share of those found before), mean IoU."""
    from harvest.evaluate.plots import plt_agg, save_figure

    plt = plt_agg()
    sizes = [s[0] for s in SIZES] + ["all"]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / len(BOX_RULES)
    for n, rule in enumerate(BOX_RULES):
        mine = {r["size"]: r for r in rows if r["rule"] == rule}
        x = np.arange(len(sizes)) + n * width
        a1.bar(x, [mine[s]["kept_share"] for s in sizes], width, label=rule)
        a2.bar(x, [mine[s]["mean_iou"] for s in sizes], width, label=rule)
    for ax, label in ((a1, "objects kept by the merge (of those found before)"), (a2, "mean IoU of the kept box")):
        ax.set_xticks(np.arange(len(sizes)) + 0.4 - width / 2, sizes)
        ax.set_ylabel(label)
        ax.set_ylim(0, 1.05)
    a1.legend(fontsize=8)
    fig.suptitle(f"merged box geometry: {title}")
    save_figure(fig, path)
    plt.close(fig)
