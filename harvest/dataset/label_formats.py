"""Reading other tools' labels: COCO json, Pascal VOC xml, and where YOLO keeps its txt files.

Pure parsing with errors that name the file and the record; no images are opened here. Real files
are messy: COCO ``file_name`` entries that end in ``.xml`` (the Shore Livecams export), categories
that no box uses, VOC files with float coordinates. What can be matched is matched, and the
caller is told what was not.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from defusedxml import ElementTree
from defusedxml.common import DefusedXmlException

from harvest.media import link_out_of


class LabelFileError(ValueError):
    """A label file cannot be used; the message names it and says why."""


@dataclass(frozen=True)
class ImageLabels:
    """Boxes of one image in pixel xyxy, with the source's own class names."""

    boxes: np.ndarray
    names: list[str]
    width: int | None = None
    height: int | None = None
    meta: dict = field(default_factory=dict)


# --- YOLO -------------------------------------------------------------------------------------------


def yolo_label_path(image: Path) -> Path:
    """Where Ultralytics looks for an image's labels: the last /images/ becomes /labels/, suffix .txt."""
    parts = list(image.parts)
    for i in range(len(parts) - 2, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            return Path(*parts).with_suffix(".txt")
    return image.with_suffix(".txt")


def read_class_names(path: Path) -> list[str]:
    """Class names from a data.yaml (``names`` as a list or an id -> name dict) or a classes.txt."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise LabelFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if path.suffix.lower() == ".txt":
        return [line.strip() for line in text.splitlines() if line.strip()]
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise LabelFileError(f"{path}: not valid YAML ({exc})") from None
    names = data.get("names") if isinstance(data, dict) else None
    if isinstance(names, dict):
        try:
            return [str(names[k]) for k in sorted(names, key=int)]
        except (TypeError, ValueError):
            raise LabelFileError(f"{path}: 'names' keys must be class ids") from None
    if isinstance(names, list):
        return [str(n) for n in names]
    raise LabelFileError(f"{path}: no 'names' list")


def find_class_names_file(folder: Path, images: list[Path]) -> Path | None:
    """data.yaml / dataset.yaml / classes.txt (or any yaml with ``names``) in the folder, its labels/
    subfolders, or between an image and the folder."""
    candidates: list[Path] = []
    dirs = [folder, *sorted({p.parent for p in images}), *sorted({yolo_label_path(p).parent for p in images})]
    for image in images[:1]:
        dirs.extend(p for p in image.parents if p.is_relative_to(folder))
    seen = set()
    for d in dirs:
        for sub in (d, d / "labels"):
            if sub in seen or not sub.is_dir():
                continue
            seen.add(sub)
            for name in ("data.yaml", "dataset.yaml", "classes.txt", "obj.names"):
                if (sub / name).is_file() and not dataset_link_out(folder, sub / name):
                    return sub / name
            candidates.extend(p for p in sorted(sub.glob("*.yaml")) + sorted(sub.glob("*.yml"))
                              if not dataset_link_out(folder, p))
    for c in candidates:
        try:
            read_class_names(c)
            return c
        except LabelFileError:
            continue
    return None


# --- COCO -------------------------------------------------------------------------------------------


@dataclass
class CocoFile:
    path: Path
    by_name: dict[str, dict]
    by_stem: dict[str, list[dict]]
    boxes_of: dict[int, list[dict]]
    categories: dict[int, str]

    def lookup(self, image: Path) -> tuple[dict | None, bool]:
        """The COCO image record of a file, and whether it matched only by stem."""
        rec = self.by_name.get(image.name)
        if rec is not None:
            return rec, False
        stem_matches = self.by_stem.get(image.stem, [])
        if len(stem_matches) == 1:
            return stem_matches[0], True
        return None, False

    def labels(self, record: dict) -> ImageLabels:
        boxes, names = [], []
        for ann in self.boxes_of.get(record["id"], []):
            bbox = ann.get("bbox")
            if not (isinstance(bbox, list) and len(bbox) == 4):
                raise LabelFileError(f"{self.path}: annotation {ann.get('id')} has no [x, y, w, h] bbox")
            x, y, w, h = _finite_numbers(dict(zip(("x", "y", "width", "height"), bbox, strict=True)),
                                         f"{self.path}: annotation {ann.get('id')} bbox")
            if w <= 0 or h <= 0:
                raise LabelFileError(f"{self.path}: annotation {ann.get('id')} has a bbox of no area {bbox} "
                                     "(width and height must be positive)")
            cat = ann.get("category_id")
            if cat not in self.categories:
                raise LabelFileError(f"{self.path}: annotation {ann.get('id')} has unknown category {cat}")
            boxes.append([x, y, x + w, y + h])
            names.append(self.categories[cat])
        meta = {k: record[k] for k in ("date_time", "meta", "source") if k in record}
        return ImageLabels(np.array(boxes, dtype=np.float64).reshape(-1, 4), names,
                           record.get("width"), record.get("height"), meta)

    def used_names(self) -> set[str]:
        return {self.categories[a["category_id"]] for anns in self.boxes_of.values() for a in anns
                if a.get("category_id") in self.categories}


@dataclass(frozen=True)
class CocoSet:
    """The COCO files of one import, each image looked up in the file nearest to it.

    Why: Roboflow and CVAT write one file per split (``train/_annotations.coco.json`` beside the
    train images, and so on); taking one file for the whole folder skipped every other split's
    images as unlabelled. The rule: a file whose folder holds the image comes first (the nearest
    first), then the others (``annotations/instances_val.json`` beside ``images/val/`` is no
    ancestor); among them, a file that names the image comes before one that only has its stem. Two
    equally near files that both have it are an error for that image, never a silent pick."""

    files: tuple[CocoFile, ...]

    def lookup(self, image: Path) -> tuple[CocoFile | None, dict | None, bool]:
        """The file, the image record and whether it matched only by stem; Nones when no file has it.
        LabelFileError when two equally near files both have it."""
        def nearness(coco: CocoFile) -> int:
            parent = coco.path.parent
            return -len(parent.parts) if image.is_relative_to(parent) else 0

        for by_stem_only in (False, True):
            found = [(nearness(coco), coco, record) for coco in self.files
                     for record, by_stem in [coco.lookup(image)] if record is not None and by_stem == by_stem_only]
            if not found:
                continue
            best = min(rank for rank, _, _ in found)
            nearest = [(coco, record) for rank, coco, record in found if rank == best]
            if len(nearest) > 1:
                raise LabelFileError(f"{image.name}: has labels in both {nearest[0][0].path} and {nearest[1][0].path}; "
                                     "import each split's folder on its own")
            return nearest[0][0], nearest[0][1], by_stem_only
        return None, None, False

    def used_names(self) -> set[str]:
        return set().union(*(coco.used_names() for coco in self.files))

    def describe(self) -> str:
        return str(self.files[0].path) if len(self.files) == 1 else f"{len(self.files)} COCO files"


def find_coco_files(folder: Path) -> list[Path]:
    """The JSON files under ``folder`` that are COCO files (images, annotations, categories)."""
    found = []
    for path in sorted(folder.rglob("*.json")):
        if path.name == "log.json" or dataset_link_out(folder, path) or path.stat().st_size > 1 << 30:
            continue
        try:
            read_coco(path)
        except LabelFileError:
            continue
        found.append(path)
    return found


def read_coco(path: Path) -> CocoFile:
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except OSError as exc:
        raise LabelFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LabelFileError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not all(k in data for k in ("images", "annotations", "categories")):
        raise LabelFileError(f"{path}: not a COCO file (needs images, annotations and categories)")
    categories = {c["id"]: str(c["name"]) for c in data["categories"] if "id" in c and "name" in c}
    by_name, by_stem = {}, {}
    for rec in data["images"]:
        if "id" not in rec or "file_name" not in rec:
            raise LabelFileError(f"{path}: an image record has no id or file_name: {rec}")
        name = Path(str(rec["file_name"]).replace("\\", "/")).name
        by_name[name] = rec
        by_stem.setdefault(Path(name).stem, []).append(rec)
    boxes_of: dict[int, list[dict]] = {}
    for ann in data["annotations"]:
        boxes_of.setdefault(ann.get("image_id"), []).append(ann)
    return CocoFile(path, by_name, by_stem, boxes_of, categories)


# --- Pascal VOC -------------------------------------------------------------------------------------


def voc_label_path(image: Path, root: Path) -> Path | None:
    """An image's VOC xml: beside it, in a sibling Annotations/ or *_voc/ folder, or a labels/ twin."""
    candidates = [image.with_suffix(".xml")]
    for d in [image.parent, *image.parents]:
        if not d.is_relative_to(root):
            break
        for sub in ("Annotations", "annotations", "xml"):
            candidates.append(d / sub / f"{image.stem}.xml")
    label_dir = yolo_label_path(image).parent
    candidates.append(label_dir / f"{image.stem}.xml")
    if label_dir.parent.is_dir():
        candidates.extend(sorted(label_dir.parent.glob(f"*voc*/{image.stem}.xml")))
    for c in candidates:
        if c.is_file():
            return c
    return None


def read_voc(path: Path) -> ImageLabels:
    try:
        root = ElementTree.parse(str(path)).getroot()
    except (ElementTree.ParseError, DefusedXmlException) as exc:
        raise LabelFileError(f"{path}: not valid VOC XML ({exc})") from None
    except OSError as exc:
        raise LabelFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    size = root.find("size")
    width = _int(size.findtext("width")) if size is not None else None
    height = _int(size.findtext("height")) if size is not None else None
    boxes, names = [], []
    for k, obj in enumerate(root.iter("object")):
        name = (obj.findtext("name") or "").strip()
        bb = obj.find("bndbox")
        if not name or bb is None:
            raise LabelFileError(f"{path}: object {k} has no name or bndbox")
        coords = _finite_numbers({t: bb.findtext(t) for t in ("xmin", "ymin", "xmax", "ymax")},
                                 f"{path}: object {k} ({name}) bndbox")
        if coords[2] <= coords[0] or coords[3] <= coords[1]:
            raise LabelFileError(f"{path}: object {k} ({name}) has an empty or inverted box {coords}")
        boxes.append(coords)
        names.append(name)
    return ImageLabels(np.array(boxes, dtype=np.float64).reshape(-1, 4), names, width, height)


def dataset_link_out(folder: Path, path: Path) -> tuple[Path, Path] | None:
    """(the dataset's folder, where ``path`` really is) when a link takes a label file out of the
    dataset: the folder given, or the one holding it and ``path`` both (a labels/ folder beside the
    images/ folder given, as Ultralytics lays them out). Such a file is not read."""
    root = Path(os.path.commonpath([folder.absolute(), path.absolute()]))
    real = link_out_of(root, path)
    return None if real is None else (root, real)


def _finite_numbers(fields: dict, where: str) -> list[float]:
    """The fields as floats; LabelFileError naming each one that is missing, not a number, or NaN or
    infinite (JSON as Python reads it takes ``NaN`` and ``Infinity``), so the message says which is wrong."""
    values, wrong = [], []
    for name, raw in fields.items():
        try:
            value = float(raw)
        except (TypeError, ValueError):
            wrong.append(f"{name} {raw!r} is not a number" if raw is not None else f"{name} is missing")
            continue
        if not np.isfinite(value):
            wrong.append(f"{name} {raw!r} is not a finite number")
        values.append(value)
    if wrong:
        raise LabelFileError(f"{where}: {'; '.join(wrong)}")
    return values


def _int(text) -> int | None:
    try:
        return int(float(text))
    except (TypeError, ValueError):
        return None
