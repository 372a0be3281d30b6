"""Pure numpy detection metrics: P, R, AP (all-point and 101-point), mAP, confusion matrix, and the
two figures this project exists for: duplicates per ground-truth object, and objects lost by merging.

Conventions, so numbers can be compared with what the Ultralytics trainer prints:

* A prediction is a true positive at IoU threshold t when it overlaps an unmatched ground-truth box of
  its own class with IoU >= t; predictions are matched in descending score, each to the best
  remaining ground truth (the COCO rule).
* ``average_precision(..., method="all")`` is the method's eqs. 5-7: precision made monotone from the
  right (p_interp(r) = max p(r') for r' >= r), summed over the recall steps.
* ``method="101"`` is the 101-point interpolated variant exactly as Ultralytics computes it
  (``ultralytics.utils.metrics.compute_ap``), so mAP50 / mAP50-95 agree with ``yolo val``.
* The duplicate and loss figures are class-agnostic: a duplicate is a second box on the same object
  whatever class it claims, which is what the merge filter removes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from harvest.geometry import as_boxes, iou_matrix

IOU_THRESHOLDS = np.round(np.linspace(0.5, 0.95, 10), 2)
"""The COCO IoU thresholds 0.50:0.05:0.95 behind mAP50-95."""

_AP_X = np.linspace(0.0, 1.0, 101)


@dataclass(frozen=True)
class ImageResult:
    """Predictions and ground truth of one image (pixel xyxy)."""

    pred_boxes: np.ndarray
    pred_scores: np.ndarray
    pred_classes: np.ndarray
    gt_boxes: np.ndarray
    gt_classes: np.ndarray

    @classmethod
    def of(cls, pred_boxes, pred_scores, pred_classes, gt_boxes, gt_classes) -> ImageResult:
        return cls(
            as_boxes(pred_boxes),
            np.asarray(pred_scores, dtype=np.float64).reshape(-1),
            np.asarray(pred_classes, dtype=np.int64).reshape(-1),
            as_boxes(gt_boxes),
            np.asarray(gt_classes, dtype=np.int64).reshape(-1),
        )


# --- precision, recall, AP -------------------------------------------------------------------------


def precision_recall(tp: np.ndarray, n_gt: int) -> tuple[float, float]:
    """Precision TP/(TP+FP) and recall TP/(TP+FN) of a set of predictions (eqs. 1-2).

    ``tp`` is a boolean per prediction. With no predictions precision is 0, and with no ground truth
    recall is 0, so an empty input never looks perfect.
    """
    tp = np.asarray(tp, dtype=bool).reshape(-1)
    n_tp = int(tp.sum())
    precision = n_tp / len(tp) if len(tp) else 0.0
    recall = n_tp / n_gt if n_gt else 0.0
    return precision, recall


def pr_curve(tp: np.ndarray, scores: np.ndarray, n_gt: int) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative recall and precision of predictions taken in descending score.

    ``tp`` is ``(n,)`` or ``(n, T)``; the curves have the same shape.
    """
    tp = np.asarray(tp, dtype=np.float64)
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    tpc = np.cumsum(tp[order], axis=0)
    fpc = np.cumsum(1.0 - tp[order], axis=0)
    recall = tpc / (n_gt + 1e-16)
    precision = tpc / np.maximum(tpc + fpc, 1e-16)
    return recall, precision


def average_precision(recall, precision, method: str = "all") -> float:
    """Area under the precision-recall curve.

    ``all``: all-point interpolation (the method's eqs. 5-7). ``101``: 101-point interpolation as
    Ultralytics computes it. ``recall`` must be non-decreasing (as :func:`pr_curve` returns it).
    """
    recall = np.asarray(recall, dtype=np.float64).reshape(-1)
    precision = np.asarray(precision, dtype=np.float64).reshape(-1)
    if method == "all":
        mrec = np.concatenate(([0.0], recall, [1.0]))
        mpre = np.concatenate(([1.0], precision, [0.0]))
        mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
        steps = np.flatnonzero(mrec[1:] != mrec[:-1])
        return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))
    if method == "101":
        last = recall[-1] if len(recall) else 1.0
        mrec = np.concatenate(([0.0], recall, [last], [1.0]))
        mpre = np.concatenate(([1.0], precision, [0.0], [0.0]))
        mpre = np.flip(np.maximum.accumulate(np.flip(mpre)))
        return float(np.trapezoid(np.interp(_AP_X, mrec, mpre), _AP_X))
    raise ValueError(f"unknown AP method {method!r}; expected 'all' or '101'")


@dataclass(frozen=True)
class ClassAP:
    """AP per class (rows: ``classes``, the classes that have ground truth) and IoU threshold."""

    classes: np.ndarray
    n_gt: np.ndarray
    n_pred: np.ndarray
    ap: np.ndarray  # (n_classes, T)

    @property
    def ap50(self) -> np.ndarray:
        return self.ap[:, 0]

    @property
    def ap50_95(self) -> np.ndarray:
        return self.ap.mean(axis=1)

    @property
    def map50(self) -> float:
        return float(self.ap50.mean()) if len(self.classes) else 0.0

    @property
    def map50_95(self) -> float:
        return float(self.ap50_95.mean()) if len(self.classes) else 0.0


def ap_per_class(tp, scores, pred_classes, gt_classes, method: str = "101") -> ClassAP:
    """AP of every class that has ground truth, at each IoU threshold column of ``tp``.

    Same inputs as Ultralytics' ``ap_per_class``: ``tp`` ``(n, T)`` booleans, the scores and classes of
    the ``n`` predictions, and the classes of all ground-truth boxes.
    """
    tp = np.asarray(tp, dtype=bool)
    if tp.ndim == 1:
        tp = tp[:, None]
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    pred_classes = np.asarray(pred_classes, dtype=np.int64).reshape(-1)
    classes, n_gt = np.unique(np.asarray(gt_classes, dtype=np.int64), return_counts=True)
    ap = np.zeros((len(classes), tp.shape[1]))
    n_pred = np.zeros(len(classes), dtype=np.int64)
    for ci, cls in enumerate(classes):
        mine = pred_classes == cls
        n_pred[ci] = int(mine.sum())
        if n_pred[ci] == 0:
            continue
        recall, precision = pr_curve(tp[mine], scores[mine], int(n_gt[ci]))
        for t in range(tp.shape[1]):
            ap[ci, t] = average_precision(recall[:, t], precision[:, t], method)
    return ClassAP(classes=classes, n_gt=n_gt, n_pred=n_pred, ap=ap)


# --- matching ---------------------------------------------------------------------------------------


def match_predictions(
    pred_boxes, pred_scores, pred_classes, gt_boxes, gt_classes, iou_thresholds=IOU_THRESHOLDS
) -> np.ndarray:
    """``(n_pred, T)`` true-positive table of one image, matched the COCO way (class-aware, by score)."""
    pb, gb = as_boxes(pred_boxes), as_boxes(gt_boxes)
    ps = np.asarray(pred_scores, dtype=np.float64).reshape(-1)
    pc = np.asarray(pred_classes, dtype=np.int64).reshape(-1)
    gc = np.asarray(gt_classes, dtype=np.int64).reshape(-1)
    thresholds = np.atleast_1d(np.asarray(iou_thresholds, dtype=np.float64))
    tp = np.zeros((len(pb), len(thresholds)), dtype=bool)
    if len(pb) == 0 or len(gb) == 0:
        return tp
    iou = iou_matrix(pb, gb)
    iou[pc[:, None] != gc[None, :]] = -1.0
    order = np.argsort(-ps, kind="stable")
    for t, thr in enumerate(thresholds):
        taken = np.zeros(len(gb), dtype=bool)
        for p in order:
            row = np.where(taken, -1.0, iou[p])
            g = int(np.argmax(row))
            if row[g] >= thr:
                taken[g] = True
                tp[p, t] = True
    return tp


@dataclass(frozen=True)
class ClassRow:
    """One row of the per-class table."""

    class_id: int
    name: str
    n_gt: int
    n_pred: int
    precision: float
    recall: float
    ap50: float
    ap50_95: float


@dataclass(frozen=True)
class DetectionReport:
    rows: tuple[ClassRow, ...]
    map50: float
    map50_95: float
    precision: float
    recall: float
    conf: float

    def table(self) -> str:
        """The per-class table as aligned text, like the trainer's validation printout."""
        head = f"{'class':<18}{'gt':>7}{'pred':>7}{'P':>8}{'R':>8}{'AP50':>8}{'AP50-95':>9}"
        lines = [head]
        for r in self.rows:
            lines.append(
                f"{r.name:<18}{r.n_gt:>7}{r.n_pred:>7}{r.precision:>8.3f}{r.recall:>8.3f}"
                f"{r.ap50:>8.3f}{r.ap50_95:>9.3f}"
            )
        n_gt = sum(r.n_gt for r in self.rows)
        n_pred = sum(r.n_pred for r in self.rows)
        lines.append(
            f"{'all':<18}{n_gt:>7}{n_pred:>7}{self.precision:>8.3f}{self.recall:>8.3f}"
            f"{self.map50:>8.3f}{self.map50_95:>9.3f}"
        )
        return "\n".join(lines)


def evaluate(
    images: Iterable[ImageResult], names=None, *, conf: float = 0.25, method: str = "101"
) -> DetectionReport:
    """Per-class P and R (at score >= ``conf``, IoU 0.5), AP50 and AP50-95 over a set of images."""
    tps, scores, pcls, gcls = [], [], [], []
    for im in images:
        tps.append(match_predictions(im.pred_boxes, im.pred_scores, im.pred_classes, im.gt_boxes, im.gt_classes))
        scores.append(im.pred_scores)
        pcls.append(im.pred_classes)
        gcls.append(im.gt_classes)
    tp = np.concatenate(tps) if tps else np.zeros((0, len(IOU_THRESHOLDS)), dtype=bool)
    sc = np.concatenate(scores) if scores else np.zeros(0)
    pc = np.concatenate(pcls) if pcls else np.zeros(0, dtype=np.int64)
    gc = np.concatenate(gcls) if gcls else np.zeros(0, dtype=np.int64)
    per = ap_per_class(tp, sc, pc, gc, method)
    rows = []
    above = sc >= conf
    for ci, cls in enumerate(per.classes):
        mine = (pc == cls) & above
        p, r = precision_recall(tp[mine, 0], int(per.n_gt[ci]))
        rows.append(
            ClassRow(
                class_id=int(cls),
                name=_name(names, int(cls)),
                n_gt=int(per.n_gt[ci]),
                n_pred=int(per.n_pred[ci]),
                precision=p,
                recall=r,
                ap50=float(per.ap50[ci]),
                ap50_95=float(per.ap50_95[ci]),
            )
        )
    p_all, r_all = precision_recall(tp[above, 0], len(gc))
    return DetectionReport(tuple(rows), per.map50, per.map50_95, p_all, r_all, conf)


def _name(names, cls: int) -> str:
    if names is None:
        return str(cls)
    try:
        return str(names[cls])
    except (IndexError, KeyError):
        return str(cls)


# --- confusion matrix -------------------------------------------------------------------------------


def confusion_matrix(images: Iterable[ImageResult], n_classes: int, *, iou: float = 0.5, conf: float = 0.25):
    """``(n+1, n+1)`` counts, rows = predicted class, columns = true class; index ``n`` is background.

    Matching is class-agnostic and one-to-one, best IoU first: a matched pair counts at
    ``[pred, true]``, an unmatched prediction at ``[pred, background]`` (a false alarm), an unmatched
    ground truth at ``[background, true]`` (a miss).
    """
    m = np.zeros((n_classes + 1, n_classes + 1), dtype=np.int64)
    bg = n_classes
    for im in images:
        keep = im.pred_scores >= conf
        pb, pc = im.pred_boxes[keep], im.pred_classes[keep]
        pairs = one_to_one(pb, im.gt_boxes, iou)
        matched_p = np.zeros(len(pb), dtype=bool)
        matched_g = np.zeros(len(im.gt_boxes), dtype=bool)
        for p, g in pairs:
            m[pc[p], im.gt_classes[g]] += 1
            matched_p[p] = matched_g[g] = True
        np.add.at(m, (pc[~matched_p], bg), 1)
        np.add.at(m, (bg, im.gt_classes[~matched_g]), 1)
    return m


def one_to_one(a: np.ndarray, b: np.ndarray, thr: float) -> list[tuple[int, int]]:
    """Greedy one-to-one pairs of rows of ``a`` and ``b`` with IoU >= thr, best IoU first."""
    if len(a) == 0 or len(b) == 0:
        return []
    iou = iou_matrix(a, b)
    ia, ib = np.nonzero(iou >= thr)
    order = np.argsort(-iou[ia, ib], kind="stable")
    used_a, used_b, out = set(), set(), []
    for k in order:
        p, g = int(ia[k]), int(ib[k])
        if p not in used_a and g not in used_b:
            used_a.add(p)
            used_b.add(g)
            out.append((p, g))
    return out


# --- the merge study's figures ----------------------------------------------------------------------


def hits_per_object(pred_boxes, gt_boxes, iou: float = 0.5) -> np.ndarray:
    """Per ground-truth box: how many predictions have it as their best match with IoU >= ``iou``.

    Each prediction counts for one object at most (its best-overlapping one), whatever its class.
    """
    pb, gb = as_boxes(pred_boxes), as_boxes(gt_boxes)
    counts = np.zeros(len(gb), dtype=np.int64)
    if len(pb) == 0 or len(gb) == 0:
        return counts
    m = iou_matrix(pb, gb)
    best = np.argmax(m, axis=1)
    ok = m[np.arange(len(pb)), best] >= iou
    np.add.at(counts, best[ok], 1)
    return counts


def duplicates_per_object(pred_boxes, gt_boxes, iou: float = 0.5) -> np.ndarray:
    """Per ground-truth box: predictions matched to it at IoU >= ``iou`` beyond the first."""
    return duplicates_of(hits_per_object(pred_boxes, gt_boxes, iou))


def duplicates_of(hits: np.ndarray) -> np.ndarray:
    """Hits beyond the first: the duplicates of each object."""
    return np.clip(hits - 1, 0, None)


def lost_of(hits_before: np.ndarray, hits_after: np.ndarray) -> np.ndarray:
    """Objects some box found before the merge and no box finds after it."""
    return (hits_before > 0) & (hits_after == 0)


def objects_lost(gt_boxes, before_boxes, after_boxes, iou: float = 0.5) -> np.ndarray:
    """Indices of ground-truth objects matched before the merge and unmatched after it.

    This is the price of merging: an object whose own box was swallowed into a neighbour's.
    """
    return np.flatnonzero(lost_of(hits_per_object(before_boxes, gt_boxes, iou), hits_per_object(after_boxes, gt_boxes, iou)))


@dataclass(frozen=True)
class MergeEffect:
    """What merging did on a set of images, summed: the numbers of the method's merge study."""

    n_objects: int
    boxes_before: int
    boxes_after: int
    duplicates_before: int
    duplicates_after: int
    found_before: int
    found_after: int
    lost: int

    @property
    def duplicates_per_object_before(self) -> float:
        return self.duplicates_before / self.n_objects if self.n_objects else 0.0

    @property
    def duplicates_per_object_after(self) -> float:
        return self.duplicates_after / self.n_objects if self.n_objects else 0.0

    @property
    def recall_before(self) -> float:
        return self.found_before / self.n_objects if self.n_objects else 0.0

    @property
    def recall_after(self) -> float:
        return self.found_after / self.n_objects if self.n_objects else 0.0


def merge_effect(frames: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]], iou: float = 0.5) -> MergeEffect:
    """Sum duplicates, class-agnostic recall and losses over ``(gt, before, after)`` box triples."""
    tot = dict(n=0, bb=0, ba=0, db=0, da=0, fb=0, fa=0, lost=0)
    for gt, before, after in frames:
        gt, before, after = as_boxes(gt), as_boxes(before), as_boxes(after)
        hb, ha = hits_per_object(before, gt, iou), hits_per_object(after, gt, iou)
        tot["n"] += len(gt)
        tot["bb"] += len(before)
        tot["ba"] += len(after)
        tot["db"] += int(duplicates_of(hb).sum())
        tot["da"] += int(duplicates_of(ha).sum())
        tot["fb"] += int((hb > 0).sum())
        tot["fa"] += int((ha > 0).sum())
        tot["lost"] += int(lost_of(hb, ha).sum())
    return MergeEffect(tot["n"], tot["bb"], tot["ba"], tot["db"], tot["da"], tot["fb"], tot["fa"], tot["lost"])
