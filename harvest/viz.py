"""Pictures people would rather look at than read: frames with raw (red) and merged (green) boxes.

The colours follow the method's figures: every raw prediction of the detector in red, the boxes the
merge filter keeps in green, with the class and score of each merged box.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from harvest.atomic import atomic_write_bytes

RAW_COLOUR = (230, 40, 40)
MERGED_COLOUR = (40, 220, 80)


def draw_detections(
    image: Image.Image,
    raw_boxes: np.ndarray | None = None,
    merged_boxes: np.ndarray | None = None,
    merged_labels: list[str] | None = None,
) -> Image.Image:
    """A copy of ``image`` with raw boxes in thin red and merged boxes in thick green, labelled."""
    img = image.convert("RGB").copy()
    draw = ImageDraw.Draw(img)
    scale = max(1, round(max(img.size) / 640))
    if raw_boxes is not None:
        for box in np.asarray(raw_boxes, dtype=float).reshape(-1, 4).tolist():
            draw.rectangle(box, outline=RAW_COLOUR, width=scale)
    if merged_boxes is not None:
        font = _font(12 * scale)
        labels = merged_labels or [""] * len(merged_boxes)
        for box, label in zip(np.asarray(merged_boxes, dtype=float).reshape(-1, 4).tolist(), labels, strict=True):
            draw.rectangle(box, outline=MERGED_COLOUR, width=2 * scale)
            if label:
                x1, y1 = box[0], box[1]
                tw = draw.textlength(label, font=font)
                top = max(0, y1 - 14 * scale)
                draw.rectangle([x1, top, x1 + tw + 4, top + 14 * scale], fill=MERGED_COLOUR)
                draw.text((x1 + 2, top), label, fill=(0, 0, 0), font=font)
    return img


def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has no sized default font
        return ImageFont.load_default()


def save_png(image: Image.Image, path: str | Path) -> Path:
    """Write a PNG atomically (temp file, fsync, rename), creating the folder."""
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return atomic_write_bytes(path, buf.getvalue())
