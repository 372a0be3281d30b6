"""The merge filter's graph: which boxes can touch (a uniform grid hash), and the connected
components of the overlap graph (vectorised hooking with pointer jumping). No Python loop runs
over boxes or pairs.
"""

from __future__ import annotations

import numpy as np

from harvest.geometry import paired_intersection

SMALL = 64
"""Up to this many boxes, all pairs are compared directly (a frame's worth: cheaper than the grid)."""


def candidate_pairs(
    boxes: np.ndarray, active: np.ndarray | None = None, groups: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """All pairs of boxes whose interiors intersect, each once, via a uniform grid hash.

    ``active`` (bool per box) restricts the output to pairs with at least one active box; ``groups``
    (int per box) to pairs within one group. Boxes of zero width or height intersect nothing.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    if len(boxes) <= SMALL:
        return _all_pairs(boxes, active, groups)
    return grid_pairs(boxes, active, groups)


def grid_pairs(
    boxes: np.ndarray, active: np.ndarray | None = None, groups: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`candidate_pairs` through the grid hash, whatever the number of boxes.

    Each group gets its own copy of the grid (the group id is the high part of the cell id)."""
    empty = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
    w = boxes[:, 2] - boxes[:, 0]
    h = boxes[:, 3] - boxes[:, 1]
    idx = np.flatnonzero((w > 0) & (h > 0))
    if active is not None and not active[idx].any():
        return empty
    if len(idx) < 2:
        return empty
    bx = boxes[idx]
    x0, y0 = bx[:, 0].min(), bx[:, 1].min()
    cell = float(np.median(np.maximum(w[idx], h[idx])))
    budget = 8 * len(idx) + 1024
    gid = np.zeros(len(idx), dtype=np.int64) if groups is None else np.asarray(groups, dtype=np.int64)[idx]
    gid = gid - gid.min()
    n_groups = int(gid.max()) + 1
    while True:
        gx0 = np.floor((bx[:, 0] - x0) / cell).astype(np.int64)
        gy0 = np.floor((bx[:, 1] - y0) / cell).astype(np.int64)
        nx = np.floor((bx[:, 2] - x0) / cell).astype(np.int64) - gx0 + 1
        ny = np.floor((bx[:, 3] - y0) / cell).astype(np.int64) - gy0 + 1
        counts = nx * ny
        width = int((gx0 + nx).max()) + 1
        height = int((gy0 + ny).max()) + 1
        if counts.sum() <= budget and n_groups * width * height < 2**62:
            break
        cell *= 2.0
    plane = width * height

    total = int(counts.sum())
    owner = np.repeat(np.arange(len(idx)), counts)
    k = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    nx_e = nx[owner]
    cid = gid[owner] * plane + (gy0[owner] + k // nx_e) * width + (gx0[owner] + k % nx_e)
    order = np.argsort(cid, kind="stable")
    cid, owner = cid[order], owner[order]

    starts = np.flatnonzero(np.r_[True, cid[1:] != cid[:-1]])
    ends = np.r_[starts[1:], total]
    group_end = np.repeat(ends, ends - starts)
    n_after = group_end - np.arange(total) - 1
    if active is not None:
        act = active[idx][owner].astype(np.int8)
        group_active = np.maximum.reduceat(act, starts).astype(bool)
        n_after = np.where(np.repeat(group_active, ends - starts), n_after, 0)
    n_pairs = int(n_after.sum())
    if n_pairs == 0:
        return empty
    p = np.repeat(np.arange(total), n_after)
    q = p + 1 + (np.arange(n_pairs) - np.repeat(np.cumsum(n_after) - n_after, n_after))
    a, b = owner[p], owner[q]
    # report each pair once: in the cell holding the top-left corner of the pair's intersection
    px = np.maximum(bx[a, 0], bx[b, 0])
    py = np.maximum(bx[a, 1], bx[b, 1])
    home = (
        gid[a] * plane
        + np.floor((py - y0) / cell).astype(np.int64) * width
        + np.floor((px - x0) / cell).astype(np.int64)
    )
    keep = home == cid[p]
    if active is not None:
        act_b = active[idx]
        keep &= act_b[a] | act_b[b]
    a, b = a[keep], b[keep]
    keep = paired_intersection(bx[a], bx[b]) > 0
    return idx[a[keep]], idx[b[keep]]


def _all_pairs(boxes: np.ndarray, active: np.ndarray | None, groups: np.ndarray | None = None):
    i, j = np.triu_indices(len(boxes), k=1)
    keep = paired_intersection(boxes[i], boxes[j]) > 0
    if active is not None:
        keep &= active[i] | active[j]
    if groups is not None:
        keep &= groups[i] == groups[j]
    return i[keep], j[keep]


def connected_components(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Label ``0..k-1`` of the connected component of each of ``n`` nodes given edges ``(i, j)``.

    Vectorised hooking (each root hooks onto the smallest root it touches) with full pointer
    jumping; labels are numbered by each component's smallest node, so they do not depend on the
    order of the edges.
    """
    parent = np.arange(n)
    i = np.asarray(i, dtype=np.int64)
    j = np.asarray(j, dtype=np.int64)
    while len(i):
        ri, rj = parent[i], parent[j]
        lo, hi = np.minimum(ri, rj), np.maximum(ri, rj)
        differ = lo != hi
        if not differ.any():
            break
        np.minimum.at(parent, hi[differ], lo[differ])
        while True:
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
        live = differ  # edges already inside one component never matter again
        i, j = i[live], j[live]
    # every root is its component's smallest node; number components in the order of their roots
    rank = np.cumsum(parent == np.arange(n)) - 1
    return rank[parent]
