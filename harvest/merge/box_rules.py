"""How a cluster of boxes that the merge filter joined becomes one box: the merged box's geometry.

The clusters are the filter's (connected components on the grown boxes, protected classes guarded);
only the final box differs:

* ``enclose``: the rectangle enclosing every member, the paper's rule. On a small object the
  union of slightly shifted boxes grows past the object: on real 29-px SeaDronesSee swimmers it lost
  40 of 143 found objects to IoU < 0.5.
* ``best``: the best-scoring member's own box.
* ``weighted``: the score-weighted mean of the members' coordinates, as in weighted box fusion.
* ``anchored``: the score-weighted mean of the best member and its shifted copies (IoU >= 0.5 with
  it) only. What else the cluster holds -- a box around a group of swimmers, a part, a neighbour the
  filter joined -- moves nothing, so where ``weighted`` averages two swimmers into a box between them,
  this keeps the better one, and where the members are copies of one object it is ``weighted``.
* ``fuse``: the shifted copies of the best member (IoU >= 0.5 with it, neither nested in it nor
  holding it) are averaged by score. A member that holds that average (covers at least 0.8 of it and
  is larger: the best box was a seam half or a part of the object) is enclosed; a member that is a
  part of it changes nothing. So it encloses where enclosing is right (a box cut by a tile seam and
  the whole box from the neighbouring tile) and averages where enclosing bloats.
* ``tiles``: for a tiled recording, the rectangle enclosing the members the tile pass found; the
  full-frame pass's boxes shape it only where no tile saw the object (then ``weighted`` of them).
  On a tile the model sees an object at the scale it was trained at, so copies from overlapping tiles
  agree and a seam half lies inside its whole: enclosing them restores the whole without bloat. The
  full-frame pass sees a small object at a third to a sixth of that scale; mixed in, its boxes bloat
  an enclosing box and pull a mean off (the bundled model on held-out frames: tiles alone, enclosing
  keeps 94 % of what they found; the full frame alone, ``weighted`` 95 %; both, ``weighted`` 86 %,
  ``tiles`` 92 %). Without pass information (untiled) it is ``weighted``.
* ``medoid``: the member the others agree on most, its own box: per member, the sum over the cluster
  of score x IoU with it; the largest wins. Where the best-scoring member is an outlier (a box around
  two swimmers, a part) the copies outvote it; where they are copies of one object it is near ``best``.
* ``tiles-small``: ``tiles`` where the tile pass found the object and its box is small (side under
  ``SMALL_SIDE`` px: the full frame sees it at a third of the scale), else ``medoid``: a large object
  the full frame sees well is not enlarged by the tiles' seam fragments and shifted copies.

The two last rules come from issue 23's directions; on the held-out validation half (bench/merge_peers.py)
neither beat ``tiles`` beyond its bootstrap interval, so the bundled model's card keeps ``tiles``.

Every rule is vectorised over all clusters at once (no loop over boxes or clusters).
"""

from __future__ import annotations

import numpy as np

from harvest.geometry import area, paired_intersection, paired_overlap

BOX_RULES = ("enclose", "best", "weighted", "anchored", "fuse", "tiles", "medoid", "tiles-small")
DEFAULT_BOX_RULE = "weighted"
"""What record (for a model whose card names no rule of its own), merge, demo and evaluate use
unless told otherwise. Measured with ``harvest evaluate``
(conf 0.1, IoS 0.8; objects found before the merge that no merged box finds at IoU 0.5), on the 51
held-out real SeaDronesSee frames of ``harvest.model.sds_split`` with five tile-trained models (the bundled
one; ``make loop``'s A and B of two seeds), 841 objects found: enclose lost 258, fuse 215, best 182,
tiles 170, weighted 160, anchored 157, at the same duplicates (the clusters are the same). The
simulated operator of ``make loop`` needed the fewest corrections with ``weighted`` (6.64 a frame;
anchored 6.75, best 6.88, enclose 8.37, no merge 31.7). On five earlier boat-heavy runs (120 found):
enclose 23, fuse 13, weighted 11, best 8. For the bundled model alone ``tiles`` lost 17 against 30,
so its card names ``tiles`` (``recording.merge_box``).

Its cost: a large object cut by a tile seam averages its halves with its whole, so its box shrinks
(mean IoU 0.57 on boats over 96 px for the bundled model; ``anchored`` 0.68). ``merge_boxes`` itself
keeps the paper's enclosing rule as its default: it is the filter's definition, and its properties
are stated on it."""
COPY_IOU = 0.5
"""A member with at least this IoU with the best member is a shifted copy of it."""
NESTED_IOS, SAME_IOU = 0.95, 0.8
"""A member that lies inside the best member or holds it (IoS >= 0.95) and is not the same box
(IoU < 0.8) is nested: a part or a whole, never a copy (a tile seam's half has IoU 0.5 with its whole)."""
CONTAINS = 0.8
"""A member covering at least this share of the fused copies' box holds it (the copies were a part)."""
SMALL_SIDE = 64.0
"""``tiles-small``: a tile-pass box whose side (square root of its area) is under this is a small object."""


def check_box_rule(rule: str) -> str:
    if rule not in BOX_RULES:
        raise ValueError(f"unknown merge box rule {rule!r}; expected one of {', '.join(BOX_RULES)}")
    return rule


def best_members(owner: np.ndarray, scores: np.ndarray, classes: np.ndarray, k: int) -> np.ndarray:
    """Index of the best-scoring input box of each of the ``k`` clusters (ties: lower class id)."""
    order = np.lexsort((classes, -scores, owner))
    starts = np.flatnonzero(np.r_[True, owner[order][1:] != owner[order][:-1]])
    best = np.empty(k, dtype=np.int64)
    best[owner[order][starts]] = order[starts]
    return best


def _weighted_mean(boxes: np.ndarray, weights: np.ndarray, owner: np.ndarray, k: int) -> np.ndarray:
    total = np.bincount(owner, weights=weights, minlength=k)
    total = np.where(total > 0, total, 1.0)
    return np.column_stack([np.bincount(owner, weights=weights * boxes[:, j], minlength=k) / total for j in range(4)])


def _enclosing(boxes: np.ndarray, members: np.ndarray, owner: np.ndarray, k: int) -> np.ndarray:
    """Per cluster, the rectangle enclosing its boxes where ``members`` (NaN for a cluster with none)."""
    out = np.column_stack([np.full(k, np.inf), np.full(k, np.inf), np.full(k, -np.inf), np.full(k, -np.inf)])
    idx = np.flatnonzero(members)
    for j, at in ((0, np.minimum), (1, np.minimum), (2, np.maximum), (3, np.maximum)):
        at.at(out[:, j], owner[idx], boxes[idx, j])
    out[~np.isfinite(out[:, 0])] = np.nan
    return out


def cluster_boxes(rule: str, boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, owner: np.ndarray,
                  enclosed: np.ndarray, tiled: np.ndarray | None = None) -> np.ndarray:
    """The box of each cluster under ``rule``. ``owner[i]``: the cluster of input box i; ``enclosed``:
    the clusters' enclosing boxes (the filter's own output, returned as it is for ``enclose``);
    ``tiled[i]``: box i came from the tile pass (only ``tiles`` reads it; None: no tile pass)."""
    k = len(enclosed)
    if rule == "enclose" or k == 0:
        return enclosed
    weights = np.maximum(scores, 1e-12)
    if rule == "weighted":
        return _weighted_mean(boxes, weights, owner, k)
    if rule == "tiles":
        mean = _weighted_mean(boxes, weights, owner, k)
        if tiled is None:
            return mean
        tile_box = _enclosing(boxes, np.asarray(tiled, dtype=bool), owner, k)
        return np.where(np.isnan(tile_box[:, :1]), mean, tile_box)
    if rule in ("medoid", "tiles-small"):
        med = boxes[medoids(boxes, scores, owner, k)]
        if rule == "medoid" or tiled is None:
            return med
        tile_box = _enclosing(boxes, np.asarray(tiled, dtype=bool), owner, k)
        small = np.sqrt(np.maximum(area(np.nan_to_num(tile_box)), 0.0)) < SMALL_SIDE
        return np.where((small & ~np.isnan(tile_box[:, 0]))[:, None], tile_box, med)
    best = best_members(owner, scores, classes, k)
    if rule == "best":
        return boxes[best].copy()
    if rule == "anchored":
        copies = paired_overlap(boxes, boxes[best[owner]], "iou") >= COPY_IOU  # the best member is its own copy
        return _weighted_mean(boxes, np.where(copies, weights, 0.0), owner, k)
    # fuse
    ref = boxes[best[owner]]
    iou = paired_overlap(boxes, ref, "iou")
    nested = (paired_overlap(boxes, ref, "ios") >= NESTED_IOS) & (iou < SAME_IOU)  # a part, or a whole
    copies = (iou >= COPY_IOU) & ~nested
    core = _weighted_mean(boxes, np.where(copies, weights, 0.0), owner, k)
    core_of = core[owner]
    holds = (~copies & (area(boxes) > area(core_of))
             & (paired_intersection(boxes, core_of) >= CONTAINS * np.maximum(area(core_of), 1e-12)))
    held = _enclosing(boxes, holds, owner, k)  # NaN where no member holds the core: fmin/fmax keep the core
    return np.column_stack([np.fmin(core[:, :2], held[:, :2]), np.fmax(core[:, 2:], held[:, 2:])])


def within_pairs(owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every ordered pair (i, j) of input boxes in one cluster, i == j included (sum of sizes squared)."""
    order = np.argsort(owner, kind="stable")
    sizes = np.bincount(owner)
    starts = np.cumsum(sizes) - sizes
    size_of = sizes[owner[order]]  # per sorted box, its cluster's size
    i = np.repeat(order, size_of)
    first = np.repeat(starts[owner[order]], size_of)
    k = np.arange(len(i)) - np.repeat(np.cumsum(size_of) - size_of, size_of)
    return i, order[first + k]


def medoids(boxes: np.ndarray, scores: np.ndarray, owner: np.ndarray, k: int) -> np.ndarray:
    """Per cluster, the member the others agree on most: the largest sum over the members of score x
    IoU with it (its own score included). Ties: the better score."""
    i, j = within_pairs(owner)
    support = np.bincount(i, weights=np.maximum(scores[j], 1e-12) * paired_overlap(boxes[i], boxes[j], "iou"),
                          minlength=len(boxes))
    support = support + 1e-9 * scores  # ties: the better-scoring member
    order = np.lexsort((-support, owner))
    starts = np.flatnonzero(np.r_[True, owner[order][1:] != owner[order][:-1]])
    out = np.empty(k, dtype=np.int64)
    out[owner[order][starts]] = order[starts]
    return out
