"""The post-processing filter of the method: merge the duplicate boxes a low-confidence detector fires.

A detector run at conf 0.1 so that nothing is missed puts several boxes on one object, often of
different classes. Two boxes are one object when they overlap enough::

    overlap(A, B) = area(A ∩ B) / min(area(A), area(B))      metric="ios" (the method's measure)
                  = area(A ∩ B) / max(area(A), area(B))      metric="both" (both boxes covered)
                  = area(A ∩ B) / area(A ∪ B)                metric="iou"

and ``overlap >= threshold`` (0.8 by default). The boxes of one object become one box: the enclosing
rectangle of all of them, with the best member's score and class. Growing a box can create new
overlaps, so the filter repeats on the grown boxes until no pair of output boxes reaches the
threshold (a fixed point).

Why connected components and not a greedy pass: SAHI's ``greedy_nmm`` and supervision's ``with_nmm``
compare every candidate against the keeper's *original* box in score order. That is order-dependent
and leaves a box behind when the model also fires on part of an object. Here each round takes the
connected components of the overlap graph of the current boxes, so the same *set* of boxes gives the
same output in any order, and rounds repeat until nothing changes.

Protected classes (swimmer, drowning_person in the default taxonomy): a box holding a protected
member is *guarded*, and is never swallowed by a larger unguarded box that merely contains it. An
unguarded box still joins a guarded one when it is no larger (a fragment of the swimmer) or of the
same extent (IoU >= 0.5 on top of the overlap rule: the same object seen as two classes), and what
joins a guarded box is guarded, transitively, before the round merges. So a swimmer by a boat keeps
its own box even when the detector also called it "boat": its boat-labelled twin joins the swimmer,
not the boat. Guarding follows the members, not the winning class, because a weak model often
scores the wrong class higher; a guarded box whose best member is a boat keeps its guard. Merging the output again with the same
protected classes changes nothing, except for such a box: its class ids alone no longer say that a
swimmer is inside. A merge that joined a protected class with any other class is ``flagged`` so
review shows it first.

Speed: candidate pairs come from a uniform grid hash (cell size adapted to the box sizes, each pair
reported once, in the cell that holds the top-left corner of the pair's intersection); components
come from vectorised hooking with pointer jumping; after the first round only pairs that touch a
grown box are examined, plus those of an unchanged box that the round's guard closure newly guards
(its pairs with other unchanged boxes may merge now). No Python loop runs over boxes or pairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from harvest.geometry import OVERLAP_METRICS, paired_overlap
from harvest.merge.box_rules import check_box_rule, cluster_boxes
from harvest.merge.graph import SMALL, _all_pairs, candidate_pairs, connected_components, grid_pairs

__all__ = ["SAME_EXTENT_IOU", "SMALL", "Merged", "_all_pairs", "candidate_pairs", "connected_components",
           "grid_pairs", "guard_closure", "merge_boxes"]

SAME_EXTENT_IOU = 0.5
"""A protected box still merges with an unprotected one of the same extent: IoU at least this."""


@dataclass(frozen=True)
class Merged:
    """The filter's output: ``m`` merged boxes, each the union of the raw predictions in ``members``.

    Rows are in a canonical order (score descending, then coordinates, then class), so the same set of
    input boxes in any order gives identical arrays. ``members[i]`` holds indices into the input, in
    ascending order; together the members are a partition of ``range(n)``.
    """

    boxes: np.ndarray
    scores: np.ndarray
    class_ids: np.ndarray
    owner: np.ndarray = field(repr=False)
    """For every input index, the row of the merged box it went into (the inverse of ``members``)."""
    guarded: np.ndarray = field(repr=False)
    """Per merged box: it holds a member of a protected class, so no unprotected box may swallow it."""
    groups: np.ndarray = field(repr=False, default=None)
    """Per merged box: the group (frame) its members came from; all zeros when no groups were given."""
    rounds: int = 0
    """How many rounds of merging it took to reach the fixed point (0: nothing merged)."""
    _input_scores: np.ndarray = field(repr=False, default=None)
    _input_classes: np.ndarray = field(repr=False, default=None)

    def __len__(self) -> int:
        return len(self.boxes)

    @cached_property
    def members(self) -> list[np.ndarray]:
        """Input indices of each merged box (ascending)."""
        if len(self.boxes) == 0:
            return []
        order = np.argsort(self.owner, kind="stable")
        bounds = np.searchsorted(self.owner[order], np.arange(1, len(self.boxes)))
        return np.split(order, bounds)

    @cached_property
    def sizes(self) -> np.ndarray:
        """How many raw predictions each merged box holds."""
        return np.bincount(self.owner, minlength=len(self.boxes))

    @cached_property
    def class_scores(self) -> list[dict[int, float]]:
        """Per merged box, the best score of each class among its members, best first.

        This is what review shows as "boat 0.41 / ship 0.38" and what flags a class disagreement.
        """
        out: list[dict[int, float]] = [{} for _ in range(len(self.boxes))]
        if len(self.owner) == 0:
            return out
        order = np.lexsort((-self._input_scores, self._input_classes, self.owner))
        o, c, s = self.owner[order], self._input_classes[order], self._input_scores[order]
        first = np.ones(len(o), dtype=bool)
        first[1:] = (o[1:] != o[:-1]) | (c[1:] != c[:-1])
        o, c, s = o[first], c[first], s[first]
        # best class first within each box
        order = np.lexsort((c, -s, o))
        for box, cls, score in zip(o[order].tolist(), c[order].tolist(), s[order].tolist(), strict=True):
            out[box][cls] = score
        return out

    @cached_property
    def disagreement(self) -> np.ndarray:
        """Per merged box: its members carried more than one class."""
        if len(self.owner) == 0:
            return np.zeros(0, dtype=bool)
        order = np.lexsort((self._input_classes, self.owner))
        o, c = self.owner[order], self._input_classes[order]
        first = np.r_[True, (o[1:] != o[:-1]) | (c[1:] != c[:-1])]
        return np.bincount(o[first], minlength=len(self.boxes)) > 1

    @property
    def flagged(self) -> np.ndarray:
        """Per merged box: its members joined a protected class with another class (review it first)."""
        return self.guarded & self.disagreement


def merge_boxes(
    boxes,
    scores,
    class_ids,
    *,
    threshold: float = 0.8,
    metric: str = "ios",
    protected=(),
    groups=None,
    box: str = "enclose",
    tiled=None,
) -> Merged:
    """Merge overlapping predictions into one box per object (see the module docstring for the rule).

    Args:
        boxes: ``(n, 4)`` pixel ``x1, y1, x2, y2``.
        scores: ``(n,)`` confidences.
        class_ids: ``(n,)`` integer class ids.
        threshold: two boxes are one object when their overlap is at least this, in ``(0, 1]``.
        metric: ``"ios"`` (intersection over the smaller box), ``"both"`` or ``"iou"``.
        protected: class ids whose boxes an unprotected box of another extent never swallows.
        groups: optional ``(n,)`` ints; boxes of different groups never merge. The recorder merges a
            whole batch of frames in one call this way (group = frame), which costs far less than a
            call per frame. Output rows are then ordered by group first.
        box: how a cluster becomes one box (harvest.merge.box_rules): ``"enclose"`` (the paper's
            enclosing rectangle, used while merging), ``"best"``, ``"weighted"``, ``"anchored"``,
            ``"fuse"`` or ``"tiles"``. The clusters, scores and classes are the same for every rule.
        tiled: optional ``(n,)`` bools, True for a box the tile pass of a tiled recording found; the
            ``"tiles"`` rule encloses those (harvest.merge.box_rules).

    Raises:
        ValueError: on mismatched lengths, NaN/inf, negative width or height (naming the index), a
            threshold outside ``(0, 1]`` or an unknown metric.
    """
    b, s, c = _validate(boxes, scores, class_ids, threshold, metric)
    check_box_rule(box)
    n = len(b)
    if tiled is not None and len(tiled) != n:  # before any work: a wrong mask fails at once
        raise ValueError(f"tiled has {len(tiled)} entries for {n} boxes")
    protected_ids = np.unique(np.asarray(list(protected), dtype=np.int64))
    g = _as_groups(groups, n)

    owner = np.arange(n)
    cur_b, cur_s, cur_c, cur_g = b, s, c, g
    guard = np.isin(c, protected_ids)  # the box holds a protected member
    active = np.ones(n, dtype=bool)  # boxes whose pairs have not been judged yet
    rounds = 0
    while True:
        i, j = _allowed_pairs(cur_b, guard, active, cur_g if groups is not None else None, threshold, metric)
        if len(i) == 0:
            break
        rounds += 1
        comp = connected_components(len(cur_b), i, j)
        cur_b, cur_s, cur_c, cur_g, sizes = _reduce(comp, cur_b, cur_s, cur_c, cur_g)
        guard = np.bincount(comp, weights=guard.astype(np.float64)) > 0
        owner = comp[owner]
        active = sizes > 1

    cur_b = cluster_boxes(box, b, s, c, owner, cur_b, tiled)
    # canonical order: best score first, then coordinates and class, so any input order gives the same arrays
    order = np.lexsort((cur_c, cur_b[:, 3], cur_b[:, 2], cur_b[:, 1], cur_b[:, 0], -cur_s, cur_g))
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    owner = rank[owner]
    out_b, out_s, out_c = cur_b[order], cur_s[order], cur_c[order]
    return Merged(
        boxes=out_b,
        scores=out_s,
        class_ids=out_c,
        owner=owner,
        guarded=guard[order],
        groups=cur_g[order],
        rounds=rounds,
        _input_scores=s,
        _input_classes=c,
    )


def _validate(boxes, scores, class_ids, threshold, metric):
    if metric not in OVERLAP_METRICS:
        raise ValueError(f"unknown overlap metric {metric!r}; expected one of {', '.join(OVERLAP_METRICS)}")
    if not (0.0 < float(threshold) <= 1.0):
        raise ValueError(f"threshold must be in (0, 1], got {threshold}")
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0 and b.ndim <= 2:
        b = b.reshape(0, 4)
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"boxes must have shape (n, 4), got {b.shape}")
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    c_raw = np.asarray(class_ids).reshape(-1)
    if not (len(b) == len(s) == len(c_raw)):
        raise ValueError(
            f"mismatched lengths: {len(b)} boxes, {len(s)} scores, {len(c_raw)} class ids"
        )
    bad = ~np.isfinite(b).all(axis=1) | ~np.isfinite(s)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"box {k} has a non-finite value: box={b[k].tolist()} score={s[k]}")
    neg = (b[:, 2] < b[:, 0]) | (b[:, 3] < b[:, 1])
    if neg.any():
        k = int(np.argmax(neg))
        raise ValueError(f"box {k} has a negative width or height: {b[k].tolist()} (expected x1 <= x2, y1 <= y2)")
    c = _as_class_ids(c_raw)
    return b, s, c


def _as_class_ids(c_raw: np.ndarray) -> np.ndarray:
    if c_raw.dtype.kind in "iub":
        return c_raw.astype(np.int64)
    try:
        cf = c_raw.astype(np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"class ids must be integers: {exc}") from None
    bad = ~np.isfinite(cf) | (cf != np.round(cf))
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"class id {k} is not an integer: {c_raw[k]!r}")
    return cf.astype(np.int64)


def _allowed_pairs(boxes, guard, active, groups, threshold, metric):
    """Index pairs of current boxes that the rule merges this round (see :func:`guard_closure`).

    Only pairs touching an ``active`` (grown) box are examined: a pair of two unchanged boxes was
    judged in an earlier round, with the same boxes and the same guards, and did not merge, so it is
    a guarded box next to a larger unguarded one. That stops holding when this round's guard closure
    guards the unguarded one (it may join a guarded box that grew): its pairs with the other unchanged
    boxes are then examined too, and the closure taken again, until no unchanged box gains a guard.
    """
    i, j = _overlapping_pairs(boxes, active, groups, threshold, metric)
    if guard.any() and len(i):
        seen = np.ones(len(boxes), dtype=bool) if active is None else active.copy()
        while True:
            closed = guard_closure(boxes, guard, i, j)
            fresh = closed & ~guard & ~seen  # unchanged boxes that this round guards
            if not fresh.any():
                break
            ni, nj = _overlapping_pairs(boxes, fresh, groups, threshold, metric)
            new = ~seen[ni] & ~seen[nj]  # a pair with a box seen before is in (i, j) already
            i, j = np.r_[i, ni[new]], np.r_[j, nj[new]]
            seen |= fresh
        allowed = closed[i] == closed[j]
        i, j = i[allowed], j[allowed]
    return i, j


def _overlapping_pairs(boxes, active, groups, threshold, metric):
    """Candidate pairs (at least one box ``active``) whose overlap reaches the threshold."""
    i, j = candidate_pairs(boxes, active, groups)
    if len(i) == 0:
        return i, j
    keep = paired_overlap(boxes[i], boxes[j], metric) >= threshold
    return i[keep], j[keep]


def guard_closure(boxes: np.ndarray, guard: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Spread the guard of protected boxes over the overlapping pairs ``(i, j)`` that may join them.

    An unguarded box may join a guarded one when it is no larger (a fragment of the swimmer) or of
    the same extent (IoU >= 0.5: the swimmer seen as "boat"). Whatever may join a guarded box is
    guarded itself, transitively, so it can no longer carry the swimmer into a larger boat box. After
    this, guarded and unguarded boxes never merge.
    """
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    same = paired_overlap(boxes[i], boxes[j], "iou") >= SAME_EXTENT_IOU
    guard = guard.copy()
    while True:
        mixed = guard[i] != guard[j]
        if not mixed.any():
            return guard
        g = np.where(guard[i], i, j)
        u = np.where(guard[i], j, i)
        joins = mixed & (same | (areas[u] <= areas[g]))
        if not joins.any():
            return guard
        guard[u[joins]] = True


def _as_groups(groups, n: int) -> np.ndarray:
    if groups is None:
        return np.zeros(n, dtype=np.int64)
    g = np.asarray(groups).reshape(-1)
    if len(g) != n:
        raise ValueError(f"mismatched lengths: {n} boxes, {len(g)} group ids")
    return g.astype(np.int64)


def _reduce(comp, boxes, scores, classes, groups):
    """Collapse each component into its enclosing box, best score and the best member's class."""
    k = int(comp.max()) + 1
    order = np.lexsort((classes, -scores, comp))  # per component: best score first, ties by class id
    sorted_comp = comp[order]
    starts = np.flatnonzero(np.r_[True, sorted_comp[1:] != sorted_comp[:-1]])
    sb = boxes[order]
    out = np.empty((k, 4))
    out[:, 0] = np.minimum.reduceat(sb[:, 0], starts)
    out[:, 1] = np.minimum.reduceat(sb[:, 1], starts)
    out[:, 2] = np.maximum.reduceat(sb[:, 2], starts)
    out[:, 3] = np.maximum.reduceat(sb[:, 3], starts)
    best = order[starts]
    sizes = np.diff(np.r_[starts, len(comp)])
    return out, scores[best], classes[best], groups[best], sizes
