"""Pictures people would rather look at than read: frames with raw (red) and merged (green) boxes.

The colours follow the method's figures: every raw prediction of the detector in red, the boxes the
merge filter keeps in green, with the class and score of each merged box.

Review (the app's editor and the notebook) draws each box in its class colour, and says who stands
behind it by the line: a solid thick line for a human box, a solid line for a prediction a person
confirmed, a dashed line for a prediction nobody confirmed (which is not a label). ``BOX_STYLES``
and :func:`legend_html` are the one place both take that from.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from harvest.atomic import atomic_write_bytes
from harvest.types import Provenance

BOX_STYLES: dict[str, dict] = {
    Provenance.HUMAN: {"width": 3, "dash": [], "legend": "human box (drawn, or ground truth): a label"},
    Provenance.CONFIRMED: {"width": 2, "dash": [], "legend": "prediction a person confirmed: a label"},
    Provenance.PREDICTION: {"width": 2, "dash": [7, 5], "legend": "prediction nobody confirmed: not a label"},
}
"""Line width (px) and dash pattern per provenance, for the canvas editor, the notebook and the legend."""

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


def legend_html(taxonomy) -> str:
    """One legend strip: a swatch per class colour, and a sample line per provenance (inline SVG)."""
    classes = " ".join(
        f"<span style='white-space:nowrap;margin-right:10px'><span style='display:inline-block;width:11px;"
        f"height:11px;background:{c.colour};border-radius:2px;vertical-align:-1px'></span> {c.name}</span>"
        for c in taxonomy.classes
    )
    lines = " ".join(
        f"<span style='white-space:nowrap;margin-right:12px'><span style='display:inline-block;width:30px;"
        f"vertical-align:middle;border-top:{s['width']}px {'dashed' if s['dash'] else 'solid'} currentColor'>"
        f"</span> {s['legend']}</span>"
        for s in BOX_STYLES.values()
    )
    return f"<div class='hv-legend' style='font-size:0.8rem;line-height:1.6'>{classes}<br>{lines}</div>"


def dashed_rectangle(draw: ImageDraw.ImageDraw, box, colour, width: int, dash: tuple[int, int]) -> None:
    """A rectangle outline in dashes (PIL has none): ``dash`` = (on, off) in px."""
    x1, y1, x2, y2 = (float(v) for v in box)
    on, off = dash
    for (ax, ay), (bx, by) in (((x1, y1), (x2, y1)), ((x2, y1), (x2, y2)), ((x2, y2), (x1, y2)), ((x1, y2), (x1, y1))):
        length = max(abs(bx - ax), abs(by - ay))
        t = 0.0
        while t < length:
            e = min(t + on, length)
            draw.line([(ax + (bx - ax) * t / length, ay + (by - ay) * t / length),
                       (ax + (bx - ax) * e / length, ay + (by - ay) * e / length)], fill=colour, width=width)
            t += on + off
