"""The tools a user would pick instead of the merge filter, run with their own code on the same raw boxes.

Each peer takes one frame's raw boxes (pixel ``x1, y1, x2, y2``, scores, class ids) and returns the
boxes it keeps, so ``harvest evaluate``'s method study (harvest.evaluate.method_study) scores it beside
every ``--merge-box`` rule:

* SAHI's postprocess (``sahi.postprocess.combine``), each at IoS 0.5: ``GREEDYNMM`` per class (what
  ``get_sliced_prediction`` does by default: a kept box grows to the union of the boxes it merges),
  ``NMM`` (transitive) and ``NMS``, per class and class-agnostic;
* weighted box fusion from ensemble-boxes at IoU 0.55 (its default), per class and class-agnostic
  (then a fused box takes the class of the raw box it overlaps most);
* class-agnostic NMS with ``torchvision.ops.nms`` at IoU 0.5 and 0.7.

The peers are optional (``pip install '.[bench]'``; ``make test`` and ``make bench`` install SAHI
and ensemble-boxes with ``--no-deps``, since SAHI declares GUI OpenCV). ensemble-boxes' package ``__init__`` imports every
method, and some need numba; only ``ensemble_boxes_wbf`` (numpy alone) is loaded here, from its file,
so numba need not be installed. ``available_peers`` says which peers are missing and why; the report
names them.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harvest.geometry import iou_matrix

SAHI_THRESHOLD = 0.5
"""IoS threshold of SAHI's postprocess: ``get_sliced_prediction``'s default ``postprocess_match_threshold``."""
WBF_IOU = 0.55
"""ensemble-boxes' default ``iou_thr``."""
NMS_IOUS = (0.5, 0.7)

Boxes = tuple[np.ndarray, np.ndarray, np.ndarray]
PeerFn = Callable[[np.ndarray, np.ndarray, np.ndarray], Boxes]


@dataclass(frozen=True)
class Peer:
    """A peer method: its name in the tables, the package it comes from, and the call."""

    name: str
    package: str
    run: PeerFn


def _empty() -> Boxes:
    return np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=np.int64)


def _sahi(kind: str, class_agnostic: bool) -> PeerFn:
    from sahi.postprocess.combine import GreedyNMMPostprocess, NMMPostprocess, NMSPostprocess
    from sahi.prediction import ObjectPrediction

    cls = {"GREEDYNMM": GreedyNMMPostprocess, "NMM": NMMPostprocess, "NMS": NMSPostprocess}[kind]
    post = cls(match_threshold=SAHI_THRESHOLD, match_metric="IOS", class_agnostic=class_agnostic)

    def run(boxes, scores, classes) -> Boxes:
        if len(boxes) == 0:
            return _empty()
        preds = [ObjectPrediction(bbox=b.tolist(), category_id=int(c), category_name=str(int(c)), score=float(s))
                 for b, s, c in zip(boxes, scores, classes, strict=True)]
        kept = post(preds)
        return (np.array([p.bbox.to_xyxy() for p in kept], dtype=np.float64).reshape(-1, 4),
                np.array([p.score.value for p in kept], dtype=np.float64),
                np.array([p.category.id for p in kept], dtype=np.int64))

    return run


def _wbf_module():
    """ensemble-boxes' ``ensemble_boxes_wbf`` loaded from its file, without the package's ``__init__``."""
    spec = importlib.util.find_spec("ensemble_boxes")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("ensemble-boxes is not installed")
    from pathlib import Path

    path = Path(next(iter(spec.submodule_search_locations))) / "ensemble_boxes_wbf.py"
    mod_spec = importlib.util.spec_from_file_location("harvest_peer_ensemble_boxes_wbf", path)
    if mod_spec is None or mod_spec.loader is None or not path.is_file():
        raise ImportError(f"{path}: ensemble-boxes without its ensemble_boxes_wbf module")
    module = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(module)
    return module


def _wbf(class_agnostic: bool) -> PeerFn:
    fuse = _wbf_module().weighted_boxes_fusion

    def run(boxes, scores, classes) -> Boxes:
        if len(boxes) == 0:
            return _empty()
        # WBF works in [0, 1] coordinates: scale by the boxes' own extent (any box inside it)
        scale = max(float(boxes[:, 2:].max()), 1.0)
        labels = np.zeros(len(boxes)) if class_agnostic else classes.astype(np.float64)
        out_b, out_s, out_l = fuse([np.clip(boxes / scale, 0, 1).tolist()], [scores.tolist()], [labels.tolist()],
                                   iou_thr=WBF_IOU, skip_box_thr=0.0)
        out_b = np.asarray(out_b, dtype=np.float64).reshape(-1, 4) * scale
        if class_agnostic and len(out_b):  # the class of the raw box that overlaps it most (ties: better score)
            best = np.argmax(iou_matrix(out_b, boxes) + 1e-9 * scores[None, :], axis=1)
            out_c = classes[best].astype(np.int64)
        else:
            out_c = np.asarray(out_l, dtype=np.int64)
        return out_b, np.asarray(out_s, dtype=np.float64), out_c

    return run


def _torchvision_nms(iou: float) -> PeerFn:
    import torch
    from torchvision.ops import nms

    def run(boxes, scores, classes) -> Boxes:
        if len(boxes) == 0:
            return _empty()
        keep = nms(torch.as_tensor(boxes, dtype=torch.float32), torch.as_tensor(scores, dtype=torch.float32),
                   iou).numpy()
        return boxes[keep], scores[keep], classes[keep]

    return run


def _makers() -> list[tuple[str, str, Callable[[], PeerFn]]]:
    out: list[tuple[str, str, Callable[[], PeerFn]]] = []
    for kind in ("GREEDYNMM", "NMM", "NMS"):
        out.append((f"SAHI {kind} IoS {SAHI_THRESHOLD}, per class" + (" (SAHI's default)" if kind == "GREEDYNMM"
                                                                      else ""), "sahi",
                    lambda kind=kind: _sahi(kind, False)))
        out.append((f"SAHI {kind} IoS {SAHI_THRESHOLD}, class-agnostic", "sahi", lambda kind=kind: _sahi(kind, True)))
    out.append((f"WBF IoU {WBF_IOU}, per class", "ensemble-boxes", lambda: _wbf(False)))
    out.append((f"WBF IoU {WBF_IOU}, class-agnostic", "ensemble-boxes", lambda: _wbf(True)))
    for iou in NMS_IOUS:
        out.append((f"torchvision NMS IoU {iou}, class-agnostic", "torchvision", lambda iou=iou: _torchvision_nms(iou)))
    return out


def available_peers(only=None) -> tuple[list[Peer], dict[str, str]]:
    """The peers that can run here, and for each package missing, why (its import error).
    ``only``: package names to try (default all: sahi, ensemble-boxes, torchvision)."""
    peers, missing = [], {}
    for name, package, make in _makers():
        if only is not None and package not in only:
            continue
        if package in missing:
            continue
        try:
            peers.append(Peer(name, package, make()))
        except ImportError as exc:
            missing[package] = f"not installed ({exc}); pip install '.[bench]'"
    return peers, missing
