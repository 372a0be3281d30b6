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

import io
from dataclasses import dataclass
from pathlib import Path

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
    "drowning_person": (240, 200, 60),
    "garbage": (140, 130, 60),
}

# typical extent in pixels at 640 px frame width, (min, max) of the longer side
OBJECT_SIZE = {
    "boat": (40, 110),
    "ship": (110, 220),
    "buoy": (10, 20),
    "swimmer": (12, 24),
    "drowning_person": (12, 24),
    "garbage": (14, 36),
}


def paint_objects(image: Image.Image, objects: np.ndarray, names: list[str]) -> Image.Image:
    """Draw each object in its box: hulls with a wake, round buoys, swimmers, raised arms, debris."""
    img = image.copy()
    draw = ImageDraw.Draw(img)
    for (x1, y1, x2, y2), name in zip(np.asarray(objects).tolist(), names, strict=True):
        colour = OBJECT_PAINT.get(name, (200, 200, 200))
        w, h = x2 - x1, y2 - y1
        cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
        if name in ("boat", "ship"):
            draw.polygon([(x1, y1 + h * 0.2), (x2 - w * 0.25, y1), (x2, cy),
                          (x2 - w * 0.25, y2), (x1, y2 - h * 0.2)], fill=colour)
            if name == "ship":
                draw.rectangle([x1 + w * 0.15, y1 + h * 0.3, x1 + w * 0.45, y2 - h * 0.3], fill=(230, 230, 230))
            draw.line([(x1, cy), (x1 - w * 0.6, cy)], fill=(210, 225, 235), width=max(1, int(h / 5)))
        elif name == "buoy":
            draw.ellipse([x1, y1, x2, y2], fill=colour, outline=(255, 255, 255))
        elif name == "swimmer":
            r = min(w, h) * 0.3
            draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=colour)
            draw.line([(x1, cy), (x2, cy)], fill=colour, width=max(1, int(r / 2)))
        elif name == "drowning_person":
            r = min(w, h) * 0.25
            draw.ellipse([x1, y1, x2, y2], outline=(235, 245, 250), width=max(1, int(r / 2)))  # splash
            draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=colour)
            draw.line([(cx - r, cy), (x1 + w * 0.15, y1)], fill=colour, width=max(1, int(r / 2)))
            draw.line([(cx + r, cy), (x2 - w * 0.15, y1)], fill=colour, width=max(1, int(r / 2)))
        else:
            draw.polygon([(x1, y1 + h * 0.4), (x1 + w * 0.5, y1), (x2, y1 + h * 0.5),
                          (x1 + w * 0.6, y2)], fill=colour)
    return img


@dataclass(frozen=True)
class LabelledScene:
    image: Image.Image
    boxes: np.ndarray  # (k, 4) pixel xyxy
    names: list[str]


def labelled_scene(names: list[str], width: int = 640, height: int = 480, *, seed: int = 0,
                   max_objects: int = 8, object_scale: float | None = None) -> LabelledScene:
    """A water picture with 1..max_objects objects of random classes, and their exact boxes.

    Objects have their OBJECT_SIZE pixel sizes times ``object_scale`` (default: width / 640, so a
    smaller frame shows the same scene). A model trained on small frames with ``object_scale=1``
    sees objects at the pixel size they have in full 640 px frames.
    """
    rng = np.random.default_rng(seed)
    scale = width / 640 if object_scale is None else object_scale
    k = int(rng.integers(1, max_objects + 1))
    boxes, chosen = [], []
    for _ in range(k * 4):  # rejection sampling: objects do not overlap
        if len(boxes) == k:
            break
        name = names[int(rng.integers(len(names)))]
        lo, hi = OBJECT_SIZE.get(name, (12, 40))
        long_side = rng.uniform(lo, hi) * scale
        aspect = rng.uniform(0.3, 0.5) if name in ("boat", "ship") else rng.uniform(0.7, 1.0)
        w, h = (long_side, long_side * aspect) if name in ("boat", "ship", "garbage") else (long_side * aspect, long_side)
        if w >= width - 2 or h >= height - 2:
            continue
        x1 = rng.uniform(1, width - w - 1)
        y1 = rng.uniform(1, height - h - 1)
        box = np.array([x1, y1, x1 + w, y1 + h])
        grown = box + np.array([-w * 0.7, -4, 4, 4])  # keep the wake clear of other objects
        if any(_intersects(grown, b) for b in boxes):
            continue
        boxes.append(box)
        chosen.append(name)
    arr = np.array(boxes, dtype=np.float64).reshape(-1, 4)
    picture = paint_objects(water_image(width, height, seed=seed), arr, chosen)
    return LabelledScene(image=picture, boxes=arr, names=chosen)


def _intersects(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])


def write_yolo_dataset(root: Path, names: list[str], *, n_train: int = 48, n_val: int = 16,
                       width: int = 320, height: int = 240, seed: int = 0, max_objects: int = 6,
                       object_scale: float | None = None) -> Path:
    """Procedural scenes as an Ultralytics dataset (images/, labels/, data.yaml); returns data.yaml."""
    from harvest.atomic import atomic_write_bytes, atomic_write_text
    from harvest.geometry import xyxy_to_xywhn
    from harvest.yolo_format import data_yaml_text, format_yolo_txt

    root = Path(root)
    for split, count, offset in (("train", n_train, 0), ("val", n_val, 1_000_000)):
        for k in range(count):
            scene = labelled_scene(names, width, height, seed=seed + offset + k, max_objects=max_objects,
                                   object_scale=object_scale)
            buf = io.BytesIO()
            scene.image.save(buf, format="JPEG", quality=92)
            atomic_write_bytes(root / "images" / split / f"scene_{k:05d}.jpg", buf.getvalue())
            ids = [names.index(n) for n in scene.names]
            text = format_yolo_txt(ids, xyxy_to_xywhn(scene.boxes, width, height))
            atomic_write_text(root / "labels" / split / f"scene_{k:05d}.txt", text)
    return atomic_write_text(root / "data.yaml", data_yaml_text(root.resolve(), names, ("train", "val")))
