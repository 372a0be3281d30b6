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
        """The row for report.json, per-frame counts included (a bootstrap needs them)."""
        return {"method": self.method, "kind": self.kind, "frames": self.frames, "objects": self.total("objects"),
                "found": self.total("found"), **self.figures(),
                "per_frame": {k: v.tolist() for k, v in self.per_frame.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> MethodRow:
        """A row of report.json back (``make model-sds`` bootstraps the card's figures from it)."""
        return cls(d["method"], d["kind"], {k: np.asarray(d["per_frame"][k], dtype=np.int64) for k in FIELDS})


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
    broken: set[str] = set()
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
            if p.name in broken:
                continue
            try:
                kb, _ks, kc = p.run(b, s, c)
            except Exception as exc:  # an optional peer of another version: said, the study goes on
                broken.add(p.name)
                missing[p.package] = f"{p.name} failed: {type(exc).__name__}: {exc}"
                continue
            counts[p.name].append(_score(kb, kc, gt, gc))
    rows = []
    for name, kind in zip(names, kinds, strict=True):
        if name in broken:
            continue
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
    """Interval for ``a``'s figure minus ``b``'s, the same resampled frames for both (paired): the two
    rows must count the same frames in the same order (one study's rows)."""
    if a.frames != b.frames:
        raise ValueError(f"{a.method} counts {a.frames} frames and {b.method} {b.frames}: not one study's rows")
    return paired_interval(lambda sel: a.figures(sel)[figure] - b.figures(sel)[figure], a.frames, n, seed, level)


def paired_interval(difference, frames: int, n: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """The percentile interval of ``difference(sel)`` (two figures of the same frames ``sel``, one
    minus the other) over ``n`` resamples of ``frames`` frames with replacement: the paired bootstrap
    of :func:`paired_bootstrap`, for any two figures (``make bench-order``'s shares of two orders)."""
    rng = np.random.default_rng(seed)
    if frames == 0:
        return 0.0, 0.0
    diffs = [difference(rng.integers(0, frames, frames)) for _ in range(n)]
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


MAX_DUPLICATES = 0.05
"""A method with more duplicates per object than this is not a candidate (issue 23's bar)."""


def choose(candidates: list[tuple[object, MethodRow]], prior) -> dict:
    """The choice on a validation part among ``candidates`` ((key, row) pairs, rows of the same frames):
    the most recall among rows at <= MAX_DUPLICATES duplicates per object (ties: fewer corrections).
    It replaces ``prior`` (the key chosen before; it must be a candidate) only when its recall gain over
    it has a paired bootstrap interval above 0: a validation part of tens of frames cannot tell a few
    objects from noise. Returns ``{"chosen", "top", "gain", "gain_interval", "why"}``."""
    ok = [(k, r) for k, r in candidates if r.figures()["duplicates_per_object"] <= MAX_DUPLICATES]
    if not ok:
        raise ValueError(f"no candidate at <= {MAX_DUPLICATES} duplicates per object")
    ok.sort(key=lambda c: (-c[1].figures()["recall"], c[1].figures()["corrections_per_frame"]))
    top_key, top = ok[0]
    prior_row = dict(candidates).get(prior)
    if prior_row is None or prior_row.figures()["duplicates_per_object"] > MAX_DUPLICATES:
        return {"chosen": top_key, "top": top_key, "gain": None, "gain_interval": None,
                "why": "the top of the validation part (the prior is no candidate)"}
    gain = top.figures()["recall"] - prior_row.figures()["recall"]
    interval = paired_bootstrap(top, prior_row, "recall")
    beyond = top_key == prior or interval[0] > 0
    return {"chosen": top_key if beyond else prior, "top": top_key, "gain": gain, "gain_interval": interval,
            "why": "the top of the validation part" if beyond else
                   "the prior: the top's recall gain on the validation part is within its bootstrap interval"}
