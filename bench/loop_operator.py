"""The simulated operator of bench/loop_real.py, on a recorded mission: its plan for a frame
(``plan_frame``, in the package: harvest.evaluate.operator, which ``harvest evaluate`` uses too) applied
through the real harvest.review actions, and the corrections counted with and without the merge.
Then the frame is accepted.
"""

from __future__ import annotations

import numpy as np

from harvest.accounts import LOCAL
from harvest.evaluate.operator import KINDS, MATCH_IOU, MOVE_IOU, plan_frame

__all__ = ["KINDS", "MATCH_IOU", "MOVE_IOU", "check_reviewed", "count_without_review", "frame_plan", "plan_frame",
           "review_frame", "review_mission", "truth_of"]


def _boxes(dets) -> tuple[np.ndarray, np.ndarray]:
    boxes = np.array([list(d.box) for d in dets], dtype=np.float64).reshape(-1, 4)
    return boxes, np.array([int(d.class_id) for d in dets], dtype=np.int64)


def truth_of(truth_view) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """frame_id -> (boxes, class ids) of an ingested ground-truth mission (its human boxes)."""
    out = {}
    for f in truth_view.frames():
        fid = f.frame_id
        out[fid] = _boxes([d for d in truth_view.detections(fid, kind="human")
                           if str(d.status) != "rejected"])
    return out


def frame_plan(view, fid: str, truth: dict) -> tuple[list, dict, int]:
    """The frame's open boxes, the operator's plan for them (``plan_frame``) and its true object count."""
    from harvest import review

    gt_boxes, gt_classes = truth.get(fid, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64)))
    dets = review.open_boxes(view, fid)
    boxes, classes = _boxes(dets)
    return dets, plan_frame(boxes, classes, gt_boxes, gt_classes), len(gt_boxes)


def review_frame(store, fid: str, truth: dict, taxonomy) -> dict:
    """Review one frame as the operator would, through the real ``harvest.review`` actions; the row:
    frame_id and the count of each kind of correction."""
    from harvest import review

    gt_boxes, gt_classes = truth.get(fid, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64)))
    dets, plan, objects = frame_plan(store.view(), fid, truth)
    ids = [d.det_id for d in dets]
    for p, g in plan["relabel"]:
        review.apply(store, review.relabel, ids[p], int(gt_classes[g]), taxonomy, user=LOCAL)
    for p, g in plan["move"]:
        review.apply(store, review.move, ids[p], gt_boxes[g].tolist(), user=LOCAL)
    if plan["delete"]:
        review.apply(store, review.delete, [ids[p] for p in plan["delete"]], user=LOCAL)
    for g in plan["add"]:
        review.apply(store, review.add_box, fid, gt_boxes[g].tolist(), int(gt_classes[g]), taxonomy, user=LOCAL)
    review.apply(store, review.accept_frame, fid, user=LOCAL)
    return {"frame_id": fid, **plan["counts"], "corrections": sum(plan["counts"][k] for k in KINDS),
            "boxes": len(dets), "objects": objects}


def review_mission(store, truth: dict, taxonomy) -> list[dict]:
    """Review every frame of ``store`` as the operator would (``review_frame``), in recording order."""
    return [review_frame(store, f.frame_id, truth, taxonomy) for f in store.view().frames()]


def count_without_review(store, truth: dict, taxonomy, rules=None) -> dict[str, dict]:
    """The operator's corrections, counted only, on the raw boxes (``none``: no merge) and on the raw
    boxes merged again with each box rule, at the recording's merge settings."""
    from harvest.merge.box_rules import BOX_RULES, cluster_boxes
    from harvest.merge.filter import merge_boxes

    view = store.view()
    merge = (view.mission or {}).get("parameters", {}).get("merge", {})
    threshold, metric = float(merge.get("threshold", 0.8)), merge.get("metric", "ios")
    rules = list(BOX_RULES) if rules is None else list(rules)
    totals = {k: dict.fromkeys(("frames", "boxes", "accept", *KINDS, "corrections"), 0) for k in ["none", *rules]}
    for f in view.frames():
        fid = f.frame_id
        gt_boxes, gt_classes = truth.get(fid, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64)))
        raw = view.detections(fid, kind="raw")
        boxes, classes = _boxes(raw)
        scores = np.array([float(d.score) for d in raw], dtype=np.float64)
        tiled = np.array([d.tile is not None for d in raw], dtype=bool)
        candidates = {"none": (boxes, classes)}
        m = merge_boxes(boxes, scores, classes, threshold=threshold, metric=metric, protected=taxonomy.protected_ids)
        for rule in rules:  # the clusters are the same for every rule: one merge, each rule's box per cluster
            candidates[rule] = (cluster_boxes(rule, boxes, scores, classes, m.owner, m.boxes, tiled), m.class_ids)
        for key, (b, c) in candidates.items():
            counts = plan_frame(b, c, gt_boxes, gt_classes)["counts"]
            t = totals[key]
            t["frames"] += 1
            t["boxes"] += len(b)
            for k, v in counts.items():
                t[k] += v
            t["corrections"] += sum(counts[k] for k in KINDS)
    for t in totals.values():
        t["per_frame"] = t["corrections"] / max(1, t["frames"])
    return totals


def check_reviewed(store, truth: dict) -> dict:
    """After the review: open boxes that do not match a true box of their class at IoU >= 0.5, and
    true boxes no open box covers (both should be 0)."""
    from harvest.review import open_boxes

    view = store.view()
    bad = uncovered = 0
    for f in view.frames():
        fid = f.frame_id
        gt_boxes, gt_classes = truth.get(fid, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64)))
        boxes, classes = _boxes(open_boxes(view, fid))
        plan = plan_frame(boxes, classes, gt_boxes, gt_classes)
        bad += sum(plan["counts"][k] for k in KINDS) - plan["counts"]["add"]
        uncovered += plan["counts"]["add"]
    return {"unmatched_open_boxes": bad, "uncovered_objects": uncovered}
