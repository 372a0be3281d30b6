"""What the learned review order (harvest.review.order) knows of a frame before anyone reviews it.

A frame's uncertainty, from its merged boxes as the recorder left them: scores, the class margin of
``class_scores``, flagged merges, the members, the tile pass and the full frame disagreeing, box
sizes. Computed with the block's digest (harvest.store.segments) whenever the block is written, so a
fit over 100,000 frames reads digests only, never a block or an original.

The features are the same before and after a review: they read only what review leaves as recorded
(a merged box's score, ``class_scores``, members and flag stay through a relabel, a delete keeps the
box as rejected, a split keeps the merge; boxes split out of it or drawn by hand are left out, and a
box is sized by its largest raw member, which a move leaves as it was). So a reviewed frame's row holds what the model saw of
it when it was pending: what a fit learns from.
"""

from __future__ import annotations

import math

from harvest.types import Kind

FEATURES = (
    "boxes", "min_score", "mean_score", "low_scores", "min_margin", "small_margins", "flagged", "merges",
    "max_members", "one_pass", "min_size", "small_boxes", "mean_size", "mixed",
)
"""The feature vector's names, in order (a digest row's ``feat``)."""
NEUTRAL = {"boxes": 0.0, "min_score": 1.0, "mean_score": 1.0, "low_scores": 0.0, "min_margin": 1.0,
           "small_margins": 0.0, "flagged": 0.0, "merges": 0.0, "max_members": 0.0, "one_pass": 0.0,
           "min_size": 1.0, "small_boxes": 0.0, "mean_size": 1.0, "mixed": 0.0}
"""Each feature's value where nothing says otherwise: a frame with no merged box."""


def vector(values: dict[str, float]) -> list[float]:
    """``values`` (feature name -> value, the rest NEUTRAL) as a feature vector in FEATURES order."""
    return [float(values.get(name, NEUTRAL[name])) for name in FEATURES]
LOW = 0.25
"""A score under this is low; the review queue's "low score" too (harvest.review.LOW_SCORE)."""
SMALL_MARGIN = 0.2
"""A class margin (best class score minus the next) under this is small."""
SMALL_SIDE = 16.0
"""A box whose square-root area is under this many pixels is small."""


def _side(box) -> float:
    x1, y1, x2, y2 = (float(v) for v in box)
    return math.sqrt(max(0.0, x2 - x1) * max(0.0, y2 - y1))


def margin(class_scores: dict | None) -> float:
    """The best class score minus the next (1.0 with one class or none): how sure the merge is of its class."""
    scores = sorted((float(v) for v in (class_scores or {}).values()), reverse=True)
    if len(scores) < 2:
        return 1.0
    return scores[0] - scores[1]


def frame_features(detections: list[dict], width: float, height: float) -> list[float]:
    """The feature vector (``FEATURES``) of one frame from all its stored detections (dicts)."""
    raw = {d["det_id"]: d for d in detections if d.get("kind") == Kind.RAW}
    merged = [d for d in detections if d.get("kind") == Kind.MERGED and not d.get("split_from")]
    diag = math.sqrt(max(1.0, float(width) * float(height)))
    tiled = any(d.get("tile") is not None for d in raw.values())
    scores, margins, sizes = [], [], []
    flagged = merges = max_members = one_pass = mixed = 0
    for d in merged:
        scores.append(float(d.get("score", 1.0)))
        margins.append(margin(d.get("class_scores")))
        members = [raw[m] for m in d.get("members") or () if m in raw]
        # sized by its largest raw member, which review never changes (a move changes the merged box)
        sizes.append(max(_side(m["box"]) for m in members) if members else _side(d["box"]))
        flagged += bool(d.get("flagged"))
        n = len(d.get("members") or ())
        merges += n > 1
        max_members = max(max_members, n)
        mixed += len(d.get("class_scores") or {}) > 1
        if tiled and members:
            passes = {m.get("tile") is None for m in members}
            one_pass += len(passes) == 1  # found by the tiles only, or by the full frame only
    if not merged:
        return vector({})
    return vector({
        "boxes": len(merged), "min_score": min(scores), "mean_score": sum(scores) / len(scores),
        "low_scores": sum(s < LOW for s in scores), "min_margin": min(margins),
        "small_margins": sum(m < SMALL_MARGIN for m in margins), "flagged": flagged, "merges": merges,
        "max_members": max_members, "one_pass": one_pass, "min_size": min(sizes) / diag,
        "small_boxes": sum(s < SMALL_SIDE for s in sizes), "mean_size": sum(sizes) / len(sizes) / diag,
        "mixed": mixed,
    })
