"""Every ``--merge-box`` rule beside the peers (harvest.evaluate.peers), on the same raw boxes.

One row per method: the raw boxes unmerged, the merge filter with each box rule of
harvest.merge.box_rules (the filter's clusters at IoS 0.8, protected classes guarded), and each peer
that is installed. Per method, over the frames:

* ``recall``: objects some kept box finds (IoU >= 0.5, any class) over all objects;
* ``duplicates_per_object``: kept boxes matched to an object beyond the first, over all objects;
* ``boxes_per_frame``: kept boxes per frame (what review shows);
* ``corrections_per_frame``: the simulated operator's corrections (harvest.evaluate.operator) to
  turn the kept boxes into the ground truth, per frame: the work the method leaves to a person.

Each row keeps its per-frame counts, so ``bootstrap`` can put an interval over frames on a figure
(the parts are small: tens of frames, and an object count per frame that varies a lot).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.evaluate.metrics import duplicates_of, hits_per_object
from harvest.evaluate.operator import corrections
from harvest.evaluate.peers import available_peers
from harvest.geometry import as_boxes
from harvest.merge.box_rules import BOX_RULES, cluster_boxes
from harvest.merge.filter import merge_boxes

MATCH_IOU = 0.5
RAW = "raw boxes, no merge"
FIELDS = ("objects", "found", "duplicates", "boxes", "corrections")


def rule_name(rule: str) -> str:
    return f"harvest `{rule}`"


@dataclass
class MethodRow:
    """One method's figures over the frames, and its per-frame counts (``per_frame[field]``)."""

    method: str
    kind: str  # "raw", "rule" or "peer"
    per_frame: dict[str, np.ndarray] = field(repr=False)

    @property
    def frames(self) -> int:
        return len(self.per_frame["objects"])

    def total(self, name: str) -> int:
        return int(self.per_frame[name].sum())

    def figures(self, sel=None) -> dict[str, float]:
        """recall, duplicates per object, boxes and corrections per frame (over the frames ``sel``)."""
        f = {k: (v if sel is None else v[sel]) for k, v in self.per_frame.items()}
        objects, n = max(1, int(f["objects"].sum())), max(1, len(f["objects"]))
        return {"recall": f["found"].sum() / objects, "duplicates_per_object": f["duplicates"].sum() / objects,
                "boxes_per_frame": f["boxes"].sum() / n, "corrections_per_frame": f["corrections"].sum() / n}

    def as_dict(self) -> dict:
        return {"method": self.method, "kind": self.kind, "frames": self.frames, "objects": self.total("objects"),
                "found": self.total("found"), **self.figures()}


def _score(kept_boxes, kept_classes, gt, gt_classes) -> tuple[int, int, int, int, int]:
    hits = hits_per_object(kept_boxes, gt, MATCH_IOU)
    return (len(gt), int((hits > 0).sum()), int(duplicates_of(hits).sum()), len(kept_boxes),
            corrections(kept_boxes, kept_classes, gt, gt_classes))


def method_study(frames, *, threshold: float, protected=(), peers=None, rules=BOX_RULES) -> tuple[list[MethodRow], dict]:
    """``frames``: (gt boxes, gt classes, raw boxes, scores, classes, tiled or None) per frame, the raw
    boxes already at the conf studied. ``peers``: harvest.evaluate.peers.Peer list (default: every
    installed one). Returns the rows (raw, each rule, each peer) and the peers missing (package ->
    why)."""
    missing: dict = {}
    if peers is None:
        peers, missing = available_peers()
    names = [RAW, *(rule_name(r) for r in rules), *(p.name for p in peers)]
    kinds = ["raw", *(["rule"] * len(rules)), *(["peer"] * len(peers))]
    counts = {n: [] for n in names}
    for gt, gt_classes, boxes, scores, classes, *rest in frames:
        tiled = rest[0] if rest else None
        gt, b = as_boxes(gt), as_boxes(boxes)
        s, c = np.asarray(scores, np.float64), np.asarray(classes, np.int64)
        gc = np.asarray(gt_classes, np.int64)
        counts[RAW].append(_score(b, c, gt, gc))
        m = merge_boxes(b, s, c, threshold=threshold, protected=protected)  # the clusters: the same for every rule
        for rule in rules:
            kept = cluster_boxes(rule, b, s, c, m.owner, m.boxes, tiled)
            counts[rule_name(rule)].append(_score(kept, m.class_ids, gt, gc))
        for p in peers:
            kb, _ks, kc = p.run(b, s, c)
            counts[p.name].append(_score(kb, kc, gt, gc))
    rows = []
    for name, kind in zip(names, kinds, strict=True):
        arr = np.array(counts[name], dtype=np.int64).reshape(-1, len(FIELDS))
        rows.append(MethodRow(name, kind, {k: arr[:, i] for i, k in enumerate(FIELDS)}))
    return rows, missing


def bootstrap(row: MethodRow, figure: str, n: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """A percentile bootstrap interval over frames (frames resampled with replacement) for ``figure``."""
    rng = np.random.default_rng(seed)
    k = row.frames
    if k == 0:
        return 0.0, 0.0
    values = [row.figures(rng.integers(0, k, k))[figure] for _ in range(n)]
    lo, hi = np.quantile(values, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def paired_bootstrap(a: MethodRow, b: MethodRow, figure: str, n: int = 2000, seed: int = 0,
                     level: float = 0.95) -> tuple[float, float]:
    """Interval for ``a``'s figure minus ``b``'s, the same resampled frames for both (paired)."""
    rng = np.random.default_rng(seed)
    k = a.frames
    if k == 0:
        return 0.0, 0.0
    diffs = []
    for _ in range(n):
        sel = rng.integers(0, k, k)
        diffs.append(a.figures(sel)[figure] - b.figures(sel)[figure])
    lo, hi = np.quantile(diffs, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def markdown_table(rows: list[MethodRow], intervals: dict | None = None) -> list[str]:
    """The study as Markdown lines; ``intervals``: method -> {figure: (lo, hi)} to show beside it."""
    intervals = intervals or {}

    def cell(r: MethodRow, fig: str, fmt: str) -> str:
        v = format(r.figures()[fig], fmt)
        iv = intervals.get(r.method, {}).get(fig)
        return f"{v} [{format(iv[0], fmt)}, {format(iv[1], fmt)}]" if iv else v

    out = ["| method | recall | duplicates per object | boxes per frame | operator corrections per frame |",
           "| --- | --- | --- | --- | --- |"]
    for r in rows:
        out.append(f"| {r.method} | {cell(r, 'recall', '.3f')} | {cell(r, 'duplicates_per_object', '.3f')} "
                   f"| {cell(r, 'boxes_per_frame', '.1f')} | {cell(r, 'corrections_per_frame', '.2f')} |")
    return out
