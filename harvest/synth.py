"""Procedural scenes with exact ground truth: for the demo, the tests and the benchmarks.

Two levels:

* :func:`duplicate_scene` — boxes only, at any scale: objects on a jittered grid (never touching), each
  seen by a simulated low-confidence detector as a cluster of jittered whole-object boxes and boxes on
  *parts* of the object, of mixed classes. The true object count is known, so a merge filter can be
  scored on it. Part boxes are what a single greedy pass cannot merge: a bow box and a stern box
  both lie inside the hull box, but not inside each other.
* :func:`water_image` — a picture of water (waves, glint) with the objects drawn in it, to look at.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

JITTER = 0.04
"""Each coordinate of a whole-object box moves by up to this fraction of the object size; with 4 %
two such boxes still overlap by >= 0.85 (IoS), so every cluster is one object at threshold 0.8."""


@dataclass(frozen=True)
class Scene:
    """Simulated raw predictions with the object each one belongs to."""

    width: int
    height: int
    objects: np.ndarray  # (k, 4) true boxes
    object_classes: np.ndarray  # (k,)
    boxes: np.ndarray  # (n, 4) raw predictions
    scores: np.ndarray  # (n,)
    class_ids: np.ndarray  # (n,)
    object_of: np.ndarray  # (n,) index into objects

    @property
    def n_objects(self) -> int:
        return len(self.objects)


def duplicate_scene(
    n_boxes: int,
    width: int = 640,
    height: int = 640,
    *,
    n_classes: int = 6,
    seed: int = 0,
    isolated: float = 0.3,
    max_duplicates: int = 8,
    part_share: float = 0.35,
    relabel: float = 0.3,
) -> Scene:
    """About ``n_boxes`` raw predictions on well-separated objects in a ``width x height`` frame.

    ``isolated`` of the objects get a single box; the others a cluster of 2..``max_duplicates`` boxes,
    ``part_share`` of them on halves or quarters of the object, ``relabel`` of them with a wrong class.
    """
    rng = np.random.default_rng(seed)
    mean_boxes = isolated + (1 - isolated) * (2 + max_duplicates) / 2
    k = max(1, int(round(n_boxes / mean_boxes)))
    counts = np.where(rng.random(k) < isolated, 1, rng.integers(2, max_duplicates + 1, size=k))
    # trim or pad to exactly n_boxes
    excess = int(counts.sum()) - n_boxes
    while excess != 0:
        i = rng.integers(k)
        step = 1 if excess < 0 else -1
        if 1 <= counts[i] + step <= max_duplicates:
            counts[i] += step
            excess += step
    objects = _place_objects(k, width, height, rng)
    object_classes = rng.integers(0, n_classes, size=k)
    return simulate_detections(
        width, height, objects, object_classes, counts, rng,
        n_classes=n_classes, part_share=part_share, relabel=relabel,
    )


def simulate_detections(
    width: int,
    height: int,
    objects: np.ndarray,
    object_classes: np.ndarray,
    counts: np.ndarray,
    rng: np.random.Generator,
    *,
    n_classes: int = 6,
    part_share: float = 0.35,
    relabel: float = 0.3,
    confusions: dict[int, list[int]] | None = None,
    min_part_size: float = 0.0,
) -> Scene:
    """What a low-confidence detector fires on known objects: ``counts[i]`` boxes on object ``i``.

    The first box of each object covers the whole object (jittered); the others are jittered whole
    boxes or, with probability ``part_share``, a half or quarter of the object; ``relabel`` of them
    carry another class: one of ``confusions[true class]`` when given (a model's typical mistakes),
    else any class. Objects smaller than ``min_part_size`` pixels get no part boxes (a detector does
    not fire on the arm of a 20 px swimmer). Scores are uniform in [0.1, 0.9]. The boxes come out shuffled.
    """
    objects = np.asarray(objects, dtype=np.float64).reshape(-1, 4)
    object_classes = np.asarray(object_classes, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    k = len(objects)
    object_of = np.repeat(np.arange(k), counts)
    n = len(object_of)
    obj = objects[object_of]
    size = np.stack([obj[:, 2] - obj[:, 0], obj[:, 3] - obj[:, 1]], axis=1)
    first = np.r_[0, np.cumsum(counts)[:-1]]
    is_first = np.zeros(n, dtype=bool)
    is_first[first[counts > 0]] = True
    is_part = (rng.random(n) < part_share) & ~is_first & (size.min(axis=1) >= min_part_size)

    boxes = obj + rng.uniform(-JITTER, JITTER, size=(n, 4)) * np.tile(size, 2)
    # a part: a half or so of the object, well inside it
    inner = obj + np.tile(size, 2) * np.array([JITTER, JITTER, -JITTER, -JITTER])
    isz = np.stack([inner[:, 2] - inner[:, 0], inner[:, 3] - inner[:, 1]], axis=1)
    frac = rng.choice([0.5, 0.6, 0.7], size=(n, 2))
    off = rng.random((n, 2)) * (1 - frac)
    part = np.concatenate([inner[:, :2] + off * isz, inner[:, :2] + (off + frac) * isz], axis=1)
    boxes[is_part] = part[is_part]

    scores = rng.uniform(0.1, 0.9, size=n)
    class_ids = object_classes[object_of].copy()
    wrong = np.flatnonzero(rng.random(n) < relabel)
    if confusions is None:
        class_ids[wrong] = rng.integers(0, n_classes, size=len(wrong))
    else:
        for k in wrong:
            options = confusions.get(int(class_ids[k]))
            if options:
                class_ids[k] = options[rng.integers(len(options))]
    perm = rng.permutation(n)
    return Scene(
        width=width,
        height=height,
        objects=objects,
        object_classes=object_classes,
        boxes=boxes[perm],
        scores=scores[perm],
        class_ids=class_ids[perm],
        object_of=object_of[perm],
    )


def _place_objects(k: int, width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """``k`` boxes on a jittered grid: sizes 25-55 % of a cell, so neighbours never come close."""
    cols = max(1, int(np.ceil(np.sqrt(k * width / height))))
    rows = max(1, int(np.ceil(k / cols)))
    cw, ch = width / cols, height / rows
    cells = rng.permutation(rows * cols)[:k]
    cx, cy = cells % cols, cells // cols
    w = cw * rng.uniform(0.25, 0.55, size=k)
    h = ch * rng.uniform(0.25, 0.55, size=k)
    x1 = cx * cw + cw * 0.1 + rng.random(k) * (cw * 0.9 - w - cw * 0.1)
    y1 = cy * ch + ch * 0.1 + rng.random(k) * (ch * 0.9 - h - ch * 0.1)
    return np.stack([x1, y1, x1 + w, y1 + h], axis=1)


# --- pictures ---------------------------------------------------------------------------------------


def water_image(width: int, height: int, *, seed: int = 0) -> Image.Image:
    """Open water seen from above: a colour gradient, wave crests and sun glint."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    base = np.array([22, 70, 105], np.float32) + (yy / max(height, 1))[..., None] * np.array([10, 25, 25], np.float32)
    waves = np.zeros((height, width), np.float32)
    for _ in range(6):
        kx, ky = rng.uniform(0.02, 0.12, size=2)
        phase = rng.uniform(0, 2 * np.pi)
        waves += np.sin(kx * xx + ky * yy + phase) * rng.uniform(2, 6)
    noise = rng.normal(0, 3, size=(height, width)).astype(np.float32)
    img = base + (waves + noise)[..., None]
    glint = rng.random((height, width)) > 0.9985
    img[glint] = 235
    pil = Image.fromarray(np.clip(img, 0, 255).astype(np.uint8), "RGB")
    return pil.filter(ImageFilter.GaussianBlur(0.6))


OBJECT_PAINT = {
    "boat": (235, 235, 230),
    "ship": (120, 40, 40),
    "buoy": (250, 120, 20),
    "swimmer": (230, 180, 140),
    "drowning_person": (230, 170, 130),
    "garbage": (140, 130, 60),
}


def paint_objects(image: Image.Image, objects: np.ndarray, names: list[str]) -> Image.Image:
    """Draw each object in its box: hulls with a wake, round buoys, heads with arms, debris."""
    img = image.copy()
    draw = ImageDraw.Draw(img)
    for (x1, y1, x2, y2), name in zip(objects.tolist(), names, strict=True):
        colour = OBJECT_PAINT.get(name, (200, 200, 200))
        w, h = x2 - x1, y2 - y1
        if name in ("boat", "ship"):
            draw.polygon([(x1, y1 + h * 0.2), (x2 - w * 0.25, y1), (x2, (y1 + y2) / 2),
                          (x2 - w * 0.25, y2), (x1, y2 - h * 0.2)], fill=colour)
            draw.line([(x1, (y1 + y2) / 2), (x1 - w * 0.6, (y1 + y2) / 2)], fill=(210, 225, 235), width=max(1, int(h / 5)))
        elif name == "buoy":
            draw.ellipse([x1, y1, x2, y2], fill=colour, outline=(255, 255, 255))
        elif name in ("swimmer", "drowning_person"):
            r = min(w, h) * 0.3
            cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
            draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=colour)
            draw.line([(x1, cy), (x2, cy)], fill=colour, width=max(1, int(r / 2)))
        else:
            draw.rectangle([x1, y1 + h * 0.3, x2, y2 - h * 0.2], fill=colour)
    return img
