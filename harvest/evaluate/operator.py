"""The simulated operator: the corrections a person makes to a frame's boxes to reach its ground truth.

Used by ``harvest evaluate`` (corrections per frame for every merge rule and peer in the method study,
harvest.evaluate.method_study) and by the benches of the loop (bench/loop_operator.py applies the same
plan through the real harvest.review actions).

Open boxes and true boxes are paired one-to-one, greedily by IoU (highest first, any class): IoU >=
MATCH_IOU of the same class is accepted as it is, of another class relabelled; IoU in [MOVE_IOU,
MATCH_IOU) is moved onto the true box (and relabelled when the class is wrong); an unpaired prediction
is deleted; an unpaired true box is drawn. A moved and relabelled box is one move and one relabel:
corrections = relabels + moves + deletes + adds.
"""

from __future__ import annotations

import numpy as np

from harvest.evaluate.metrics import one_to_one
from harvest.geometry import iou_matrix

MATCH_IOU, MOVE_IOU = 0.5, 0.1
KINDS = ("relabel", "move", "delete", "add")


def plan_frame(pred_boxes, pred_classes, gt_boxes, gt_classes) -> dict:
    """The operator's decisions for one frame: a greedy one-to-one pairing by IoU (highest first, any
    class) of predictions and true boxes. Returns lists of indices: ``accept`` (pred), ``relabel``
    (pred, gt), ``move`` (pred, gt), ``delete`` (pred), ``add`` (gt), and ``counts`` per kind."""
    pb = np.asarray(pred_boxes, dtype=np.float64).reshape(-1, 4)
    gb = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    pc = np.asarray(pred_classes, dtype=np.int64).reshape(-1)
    gc = np.asarray(gt_classes, dtype=np.int64).reshape(-1)
    iou = iou_matrix(pb, gb) if len(pb) and len(gb) else np.zeros((len(pb), len(gb)))
    pairs = one_to_one(pb, gb, MOVE_IOU)  # the evaluation's own greedy pairing, highest IoU first
    used_p, used_g = {p for p, _ in pairs}, {g for _, g in pairs}
    plan = {"accept": [], "relabel": [], "move": [], "delete": [], "add": []}
    for p, g in pairs:
        if pc[p] != gc[g]:
            plan["relabel"].append((p, g))
        if iou[p, g] >= MATCH_IOU:
            if pc[p] == gc[g]:
                plan["accept"].append(p)
        else:
            plan["move"].append((p, g))
    plan["delete"] = [p for p in range(len(pb)) if p not in used_p]
    plan["add"] = [g for g in range(len(gb)) if g not in used_g]
    plan["counts"] = {k: len(plan[k]) for k in ("accept", *KINDS)}
    return plan


def corrections(pred_boxes, pred_classes, gt_boxes, gt_classes) -> int:
    """How many corrections (relabel, move, delete, add) the operator makes on one frame."""
    counts = plan_frame(pred_boxes, pred_classes, gt_boxes, gt_classes)["counts"]
    return sum(counts[k] for k in KINDS)
