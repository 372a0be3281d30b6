"""``harvest merge``: the merge filter over YOLO prediction files, for predictions made elsewhere.

Ultralytics writes one ``class cx cy w h conf`` file per image (``save_txt=True, save_conf=True``).
Every overlap ratio the filter uses (IoS, IoU, ...) is a ratio of areas, unchanged by scaling the x
and y axes, so the boxes merge in normalised coordinates without knowing the image size.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from harvest.atomic import atomic_write_text
from harvest.geometry import xywhn_to_xyxy, xyxy_to_xywhn
from harvest.merge.box_rules import DEFAULT_BOX_RULE
from harvest.merge.filter import merge_boxes
from harvest.yolo_format import LabelError, format_yolo_txt, parse_yolo_txt


@dataclass
class MergeFilesReport:
    files: int = 0
    raw: int = 0
    merged: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def skipped(self) -> int:
        return len(self.problems)


def expand_inputs(paths: Iterable[Path]) -> list[Path]:
    """Files as given, folders as their ``*.txt`` files (sorted), in order, without repeats."""
    out, seen = [], set()
    for p in paths:
        found = sorted(p.glob("*.txt")) if p.is_dir() else [p]
        for f in found:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                out.append(f)
    return out


def merge_prediction_files(
    paths: Iterable[Path], out_dir: Path, *, threshold=0.8, metric="ios", protected=(), progress=True,
    box: str = DEFAULT_BOX_RULE,
) -> MergeFilesReport:
    report = MergeFilesReport()
    files = expand_inputs(paths)
    written: dict[str, Path] = {}
    for path in tqdm(files, desc="merge", unit="file", disable=not progress or len(files) < 2):
        target = out_dir / path.name
        if path.name in written:
            report.problems.append(f"{path}: same file name as {written[path.name]}; skipped")
            continue
        try:
            labels = parse_yolo_txt(path.read_text(encoding="utf-8-sig"))
        except (OSError, UnicodeDecodeError) as exc:
            report.problems.append(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})")
            continue
        except LabelError as exc:
            report.problems.append(f"{path}: {exc}")
            continue
        if len(labels.class_ids) and labels.conf is None:
            report.problems.append(f"{path}: no confidence column; predict with save_conf=True")
            continue
        scores = labels.conf if labels.conf is not None else np.zeros(0)
        m = merge_boxes(
            xywhn_to_xyxy(labels.xywhn, 1, 1), scores, labels.class_ids,
            threshold=threshold, metric=metric, protected=protected, box=box,
        )
        atomic_write_text(target, format_yolo_txt(m.class_ids, xyxy_to_xywhn(m.boxes, 1, 1), m.scores))
        written[path.name] = path
        report.files += 1
        report.raw += len(labels.class_ids)
        report.merged += len(m)
    return report
