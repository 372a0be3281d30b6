"""The YOLO layout of ``harvest export``: what the Ultralytics trainer (and ``harvest train``) reads.

``images/<split>/`` with the images, ``labels/<split>/`` with a txt per image (``class cx cy w h``
normalised to the image, empty for a background) and ``data.yaml`` (absolute ``path``, the splits,
``names`` 0..n-1 in taxonomy order). harvest.dataset.export chooses the images and their labels and
writes the images; a layout only names the files and writes the labels (COCO's: export_coco).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest.atomic import atomic_write_text
from harvest.geometry import xyxy_to_xywhn
from harvest.media import sha256_bytes
from harvest.yolo_format import data_yaml_text, format_yolo_txt


class YoloLayout:
    def __init__(self, names: list[str]):
        self.names = names

    def image_path(self, split: str, name: str) -> str:
        return f"images/{split}/{name}"

    def add(self, tmp: Path, split: str, stem: str, image_rel: str, size: tuple[int, int], boxes: np.ndarray,
            class_ids: list[int]) -> dict:
        text = format_yolo_txt(class_ids, xyxy_to_xywhn(boxes, *size))
        label_rel = f"labels/{split}/{stem}.txt"
        atomic_write_text(tmp / label_rel, text)
        return {"label": label_rel, "label_sha256": sha256_bytes(text.encode())}

    def finish(self, tmp: Path, out: Path, present: list[str]) -> dict:
        atomic_write_text(tmp / "data.yaml", data_yaml_text(out, self.names, present))
        return {"data_yaml_sha256": sha256_bytes((tmp / "data.yaml").read_bytes())}
