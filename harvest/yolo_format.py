"""YOLO label text: ``class cx cy w h [conf]`` per line, normalised to [0, 1].

The format the Ultralytics trainer reads and ``predict(save_txt=True, save_conf=True)`` writes.
A line of a segmentation dataset, ``class x1 y1 x2 y2 x3 y3 ... [conf]`` (a polygon of three points or
more, as Roboflow and Ultralytics' segment tasks write), is read as its bounding box: what
Ultralytics' detection trainer makes of a segmentation label file (``segments2boxes``).
Pure functions over text, so ingest, export and ``harvest merge`` share one parser with one set of
error messages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class LabelError(ValueError):
    """A label line is malformed; the message names the line and what is wrong."""


@dataclass(frozen=True)
class YoloLabels:
    class_ids: np.ndarray  # (n,) int
    xywhn: np.ndarray  # (n, 4) normalised centre x, centre y, width, height
    conf: np.ndarray | None  # (n,) when every line had a sixth column


def parse_yolo_txt(text: str, *, tolerance: float = 1e-6) -> YoloLabels:
    """Parse label text; LabelError on a malformed line or a coordinate outside [0, 1].

    The rule is the trainer's own (Ultralytics rejects values above 1): each of cx, cy, w, h must lie
    in [0, 1]. A box whose corner pokes past the border is kept; converting it clips it.
    """
    classes, coords, confs = [], [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        polygon = len(parts) >= 7
        if len(parts) < 5:
            raise LabelError(f"line {lineno}: expected 'class cx cy w h [conf]' or a polygon 'class x1 y1 x2 y2 "
                             f"x3 y3 ... [conf]', got {len(parts)} fields")
        try:
            cls = float(parts[0])
            values = [float(v) for v in parts[1:]]
        except ValueError:
            raise LabelError(f"line {lineno}: not a number in {line.strip()!r}") from None
        not_finite = [f"{name} {raw!r}" for name, raw, value in zip(_field_names(len(parts)), parts, [cls, *values],
                                                                     strict=True) if not np.isfinite(value)]
        if not_finite:
            raise LabelError(f"line {lineno}: not a finite number: {', '.join(not_finite)}")
        if cls != int(cls) or cls < 0:
            raise LabelError(f"line {lineno}: class must be a non-negative integer, got {parts[0]!r}")
        if polygon:  # an odd count of values: the last is a confidence
            values = _polygon_box(values[: len(values) // 2 * 2], lineno, tolerance) + values[len(values) // 2 * 2:]
        cx, cy, w, h = values[:4]
        if w <= 0 or h <= 0:
            raise LabelError(f"line {lineno}: width and height must be positive, got {w} x {h}")
        if min(cx, cy, w, h) < -tolerance or max(cx, cy, w, h) > 1 + tolerance:
            raise LabelError(f"line {lineno}: coordinates {cx} {cy} {w} {h} are outside [0, 1] (not normalised?)")
        classes.append(int(cls))
        coords.append((cx, cy, w, h))
        confs.append(values[4] if len(values) == 5 else None)
    conf = None
    if confs and all(c is not None for c in confs):
        conf = np.asarray(confs, dtype=np.float64)
    return YoloLabels(
        class_ids=np.asarray(classes, dtype=np.int64),
        xywhn=np.asarray(coords, dtype=np.float64).reshape(-1, 4),
        conf=conf,
    )


def _field_names(count: int) -> list[str]:
    """The names of a row's fields, for an error naming the one that is wrong: ``class cx cy w h
    [conf]`` for a box, ``class x1 y1 x2 y2 ... [conf]`` for a polygon (seven fields or more)."""
    if count < 7:
        return ["class", "cx", "cy", "w", "h", "conf"][:count]
    points = (count - 1) // 2
    names = ["class"] + [f"{axis}{k}" for k in range(1, points + 1) for axis in ("x", "y")]
    return names + ["conf"] * (count - len(names))


def _polygon_box(values: list[float], lineno: int, tolerance: float) -> list[float]:
    """A polygon's points (x, y pairs) as the ``cx cy w h`` of their bounding box."""
    points = np.asarray(values).reshape(-1, 2)
    if points.min() < -tolerance or points.max() > 1 + tolerance:
        raise LabelError(f"line {lineno}: polygon points outside [0, 1] (not normalised?)")
    (x1, y1), (x2, y2) = points.min(axis=0), points.max(axis=0)
    return [(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1]


def format_yolo_txt(class_ids, xywhn, conf=None) -> str:
    """Label text with six decimals, one line per box (and a confidence column when given)."""
    lines = []
    xywhn = np.asarray(xywhn, dtype=np.float64).reshape(-1, 4)
    for k, (cls, row) in enumerate(zip(np.asarray(class_ids).tolist(), xywhn.tolist(), strict=True)):
        fields = [str(int(cls))] + [f"{v:.6f}" for v in row]
        if conf is not None:
            fields.append(f"{float(conf[k]):.6f}")
        lines.append(" ".join(fields))
    return "\n".join(lines) + ("\n" if lines else "")


def data_yaml_text(root, names, splits) -> str:
    """The data.yaml Ultralytics reads for a dataset laid out as ``images/<split>/`` and
    ``labels/<split>/`` under ``root``: the absolute ``path``, train, val (train when there is no
    val split), test when there is one, and ``names`` 0..n-1."""
    import yaml

    spec = {"path": str(root), "train": "images/train", "val": "images/val" if "val" in splits else "images/train"}
    if "test" in splits:
        spec["test"] = "images/test"
    spec["names"] = dict(enumerate(names))
    return yaml.safe_dump(spec, sort_keys=False)
