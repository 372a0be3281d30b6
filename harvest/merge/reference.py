"""The merge rule written the plain way: full O(n^2) overlap matrices and a Python union-find.

An executable specification of :func:`harvest.merge.filter.merge_boxes`, kept deliberately simple so that it
can be read against design.md. The tests check the fast filter against it on random scenes, and
``make bench`` times both. Too slow for real use above a few thousand boxes.
"""

from __future__ import annotations

import numpy as np

from harvest.geometry import overlap_matrix
from harvest.merge.filter import SAME_EXTENT_IOU

ROW_CHUNK = 1024


def merge_reference(boxes, scores, class_ids, *, threshold=0.8, metric="ios", protected=()):
    """Return ``(boxes, scores, class_ids, members)`` with members as sorted tuples, in no set order."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    class_ids = np.asarray(class_ids, dtype=np.int64).reshape(-1)
    protected = set(int(p) for p in protected)
    groups = [[i] for i in range(len(boxes))]
    while True:
        cur = np.array([_enclose(boxes[g]) for g in groups]).reshape(-1, 4)
        guard = np.array([any(int(class_ids[i]) in protected for i in g) for g in groups], dtype=bool)
        edges, same = _edges(cur, threshold, metric)
        if not edges:
            break
        if guard.any():
            area = (cur[:, 2] - cur[:, 0]) * (cur[:, 3] - cur[:, 1])
            changed = True
            while changed:  # an unguarded box that may join a guarded one becomes guarded
                changed = False
                for a, b in edges:
                    if guard[a] != guard[b]:
                        g, u = (a, b) if guard[a] else (b, a)
                        if (a, b) in same or area[u] <= area[g]:
                            guard[u] = True
                            changed = True
            edges = [(a, b) for a, b in edges if guard[a] == guard[b]]
        if not edges:
            break
        roots = _union_find(len(groups), edges)
        merged: dict[int, list[int]] = {}
        for k, g in enumerate(groups):
            merged.setdefault(roots[k], []).extend(g)
        groups = [sorted(g) for g in merged.values()]
    out_b, out_s, out_c, members = [], [], [], []
    for g in groups:
        best = min(g, key=lambda i: (-scores[i], class_ids[i]))
        out_b.append(_enclose(boxes[g]))
        out_s.append(scores[best])
        out_c.append(class_ids[best])
        members.append(tuple(g))
    return np.array(out_b).reshape(-1, 4), np.array(out_s), np.array(out_c, dtype=np.int64), members


def _enclose(b: np.ndarray) -> np.ndarray:
    return np.array([b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()])


def _edges(cur: np.ndarray, threshold: float, metric: str):
    edges, same = [], []
    for start in range(0, len(cur), ROW_CHUNK):
        rows = cur[start : start + ROW_CHUNK]
        ov = overlap_matrix(rows, cur, metric)
        iou = overlap_matrix(rows, cur, "iou")
        for a, b in zip(*np.nonzero(ov >= threshold), strict=True):
            a = int(a) + start
            if a < b:
                edges.append((a, int(b)))
                if iou[a - start, b] >= SAME_EXTENT_IOU:
                    same.append((a, int(b)))
    return edges, set(same)


def _union_find(n: int, edges) -> list[int]:
    parent = list(range(n))

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for a, b in edges:
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    return [find(k) for k in range(n)]
