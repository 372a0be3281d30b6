"""The COCO layout of ``harvest export --format coco``: the layout RF-DETR and Roboflow read (and
MMDetection and Detectron2 take with a path per split).

``train/``, ``valid/`` (and ``test/`` when the export has a test split: ``--test`` above 0), each with
its images and ``_annotations.coco.json``; ``manifest.json`` beside them, as in the YOLO export. The
images, their split, their labels (the label rule) and the tiles are the YOLO export's:
harvest.dataset.export chooses them and writes the images; this layout only names the files and
writes the labels. One difference in the images: COCO readers open files with Pillow alone, so a
frame stored sideways (EXIF Orientation) or as 16-bit grey is written as its upright 8-bit pixels
(harvest.dataset.export_tiles.FrameImages).

* ``images``: ``id``, ``file_name`` (the name inside the split's folder), ``width`` and ``height`` of
  the written image (a tile's own size for ``--tile``).
* ``categories``: ids 1..N in taxonomy order (the YOLO class id + 1), named as the taxonomy, in every
  split's file, so that the files agree whatever classes a split happens to hold.
* ``annotations``: ``bbox`` ``[x, y, w, h]`` in pixels of the written image (to a thousandth of a
  pixel), ``area`` ``w * h`` (of the bbox as written), ``iscrowd`` 0.
* Image and annotation ids are unique across the whole export (counted from 1 in the order the images
  are written), so that splits can be merged without renumbering.
* A background is an image with no annotations; a split with no image is still a valid file.
* The manifest's file entries name their split's file (``annotations``), the image's ``image_id`` and
  its ``annotation_ids`` (in the order of its ``detections``) where YOLO's name a label file; the
  body carries each split file's sha256 (``annotations_sha256``) where YOLO's has data.yaml's.
* ``info`` and ``licenses`` are there (empty of anything that changes): some pycocotools versions
  fail in ``loadRes`` without ``info``, and the same input still gives the same bytes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from harvest.atomic import atomic_write_text
from harvest.media import sha256_bytes

FOLDERS = {"train": "train", "val": "valid", "test": "test"}
"""harvest's split -> its folder (Roboflow's names: ``valid``, not ``val``)."""
ANNOTATIONS = "_annotations.coco.json"
DECIMALS = 3


class CocoLayout:
    def __init__(self, names: list[str], splits: tuple[str, ...] = ("train", "val")):
        self.categories = [{"id": k + 1, "name": name, "supercategory": "none"} for k, name in enumerate(names)]
        self.splits = splits
        self._images: dict[str, list[dict]] = {s: [] for s in splits}
        self._annotations: dict[str, list[dict]] = {s: [] for s in splits}
        self._image_id = 0
        self._annotation_id = 0

    def image_path(self, split: str, name: str) -> str:
        return f"{FOLDERS[split]}/{name}"

    def add(self, tmp: Path, split: str, stem: str, image_rel: str, size: tuple[int, int], boxes: np.ndarray,
            class_ids: list[int]) -> dict:
        """Record one written image and its boxes (pixel xyxy in that image); returns the manifest
        entry's label fields: the split's file, the image's id and its annotations' ids."""
        self._image_id += 1
        width, height = size
        self._images[split].append({"id": self._image_id, "file_name": Path(image_rel).name,
                                    "width": int(width), "height": int(height)})
        ids = []
        for (x1, y1, x2, y2), class_id in zip(np.asarray(boxes, dtype=np.float64).reshape(-1, 4).tolist(),
                                              class_ids, strict=True):
            self._annotation_id += 1
            ids.append(self._annotation_id)
            bbox = [round(v, DECIMALS) for v in (x1, y1, x2 - x1, y2 - y1)]
            self._annotations[split].append({
                "id": self._annotation_id, "image_id": self._image_id, "category_id": int(class_id) + 1,
                "bbox": bbox, "area": round(bbox[2] * bbox[3], DECIMALS), "iscrowd": 0,
            })
        return {"annotations": self.file_of(split), "image_id": self._image_id, "annotation_ids": ids}

    def file_of(self, split: str) -> str:
        return f"{FOLDERS[split]}/{ANNOTATIONS}"

    def finish(self, tmp: Path, out: Path, present: list[str]) -> dict:
        """Write each split's file (an empty split too); returns their sha256 for the manifest."""
        written = {}
        for split in self.splits:
            coco = {"info": {"description": f"harvest export, {FOLDERS[split]} split"}, "licenses": [],
                    "categories": self.categories, "images": self._images[split],
                    "annotations": self._annotations[split]}
            text = json.dumps(coco, indent=1) + "\n"
            atomic_write_text(tmp / self.file_of(split), text)
            written[self.file_of(split)] = sha256_bytes(text.encode())
        return {"annotations_sha256": written}


def coco_next_step(path: Path) -> str:
    """What to do with a COCO export (harvest trains YOLO only)."""
    return (f"train a COCO detector on {path}, e.g. RF-DETR: "
            f"python -c \"from rfdetr import RFDETRBase; RFDETRBase().train(dataset_dir='{path}', epochs=30)\"")
