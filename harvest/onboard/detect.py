"""The only module that imports Ultralytics, and it never lets it reach the network.

Ultralytics reads its settings at import time and will try to download fonts, weights and
packages on demand. On the drone and in CI there is no internet, so before the first import we set
``YOLO_OFFLINE=true`` and ``YOLO_AUTOINSTALL=false``, point ``YOLO_CONFIG_DIR`` at a project-local
folder, and turn settings sync off. Weights are only ever passed as local paths.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from harvest.resources import SOURCE_ROOT, in_source_tree, user_cache

DEFAULT_CONFIG_DIR = SOURCE_ROOT / ".yolo" if in_source_tree() else user_cache("yolo")
"""Project-local in a clone (git-ignored); a per-user cache folder for an installed harvest."""


def configure_offline(config_dir: str | Path | None = None) -> Path:
    """Set the environment Ultralytics reads at import; returns the config folder it will use."""
    folder = Path(config_dir or os.environ.get("YOLO_CONFIG_DIR") or DEFAULT_CONFIG_DIR)
    folder.mkdir(parents=True, exist_ok=True)
    os.environ["YOLO_CONFIG_DIR"] = str(folder)
    os.environ["YOLO_OFFLINE"] = "true"
    os.environ["YOLO_AUTOINSTALL"] = "false"
    os.environ.setdefault("YOLO_VERBOSE", "false")
    os.environ["OPENVINO_TELEMETRY_OPTOUT"] = "1"  # OpenVINO's converter would otherwise try to report usage
    return folder


def import_ultralytics():
    """Import and return the ``ultralytics`` module with offline settings and sync off."""
    configure_offline()
    import ultralytics
    from ultralytics.utils import SETTINGS

    if SETTINGS.get("sync", False):
        SETTINGS.update({"sync": False})
    return ultralytics


# --- detectors ----------------------------------------------------------------------------------


class DetectorError(ValueError):
    """A model cannot be loaded or run; the message names the weights file."""


@dataclass(frozen=True)
class RawDetections:
    """What the detector fired on one image: pixel xyxy boxes, scores, the model's class ids."""

    boxes: np.ndarray
    scores: np.ndarray
    class_ids: np.ndarray

    def __len__(self) -> int:
        return len(self.boxes)

    def select(self, keep) -> RawDetections:
        """The boxes at indices ``keep`` (a subclass keeps its own extra columns)."""
        return RawDetections(self.boxes[keep], self.scores[keep], self.class_ids[keep])


class Detector(Protocol):
    """Anything that turns a batch of RGB frames into raw detections (a YOLO, or a test double)."""

    names: list[str]

    def predict(self, images: list[np.ndarray]) -> list[RawDetections]: ...


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


EXPORT_SUFFIXES = {".onnx": "onnx"}
EXPORT_FOLDERS = {"_openvino_model": "openvino", "_ncnn_model": "ncnn"}


def model_format(path: str | Path) -> str:
    """"pt", "onnx", "openvino" or "ncnn", from the path Ultralytics' exporter gives each format
    (X.pt, X.onnx, X_openvino_model/, X_ncnn_model/); "pt" for anything else."""
    p = Path(path)
    if p.suffix.lower() in EXPORT_SUFFIXES:
        return EXPORT_SUFFIXES[p.suffix.lower()]
    for ending, fmt in EXPORT_FOLDERS.items():
        if p.name.endswith(ending):
            return fmt
    return "pt"


def card_path(model: str | Path) -> Path:
    """The model card of a model: ``X.json`` beside ``X.pt``, ``X.onnx.json`` beside an ONNX file
    (``X.json`` is the .pt's), ``card.json`` inside an OpenVINO or NCNN folder."""
    p = Path(model)
    fmt = model_format(p)
    if fmt == "pt":
        return p.with_suffix(".json")
    if p.is_dir() or fmt in ("openvino", "ncnn"):
        return p / "card.json"
    return p.with_name(p.name + ".json")


def source_card(weights: Path) -> dict:
    """The card beside a model (a .pt, or an export: :func:`card_path`); {} when there is none or it
    cannot be read, since a model without a card still records and exports."""
    card = card_path(weights)
    if not card.is_file():
        return {}
    try:
        data = json.loads(card.read_text())
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def model_sha256(path: Path) -> str:
    """The sha256 of a weights file; for an exported folder, of its files' names and hashes in order,
    so a mission names the exact model whichever format recorded it."""
    if path.is_file():
        return file_sha256(path)
    h = hashlib.sha256()
    for f in sorted(q for q in path.rglob("*") if q.is_file()):
        h.update(f"{f.relative_to(path).as_posix()}\0{file_sha256(f)}\n".encode())
    return h.hexdigest()


class YoloDetector:
    """An Ultralytics YOLO from a local weights file, run at a low confidence on purpose.

    ``conf`` 0.1 is the method's setting: nothing is missed, and the merge filter removes the
    duplicates that costs. Frames come in as RGB arrays and are handed to Ultralytics as BGR (its
    convention for arrays); boxes come back in the frame's own pixel coordinates.
    """

    def __init__(self, weights: str | Path, *, conf: float = 0.1, imgsz: int = 640, device: str = "cpu"):
        self.path = Path(weights)
        self.format = model_format(self.path)
        if not (self.path.is_file() or (self.format != "pt" and self.path.is_dir())):
            raise DetectorError(f"{self.path}: no such weights file (weights are only loaded from local paths)")
        self.conf = float(conf)
        self.imgsz = int(imgsz)
        self.device = device
        self.fixed_imgsz: int | None = None  # an export that takes one input size only (NCNN)
        self.precision = "fp32"  # an export's weights: "fp32", "fp16" (--half) or "int8" (--int8)
        import_ultralytics()
        from ultralytics import YOLO

        try:
            self.model = YOLO(str(self.path), task="detect")
            if self.format != "pt":
                self._load_export()
            names = self.model.names
        except Exception as exc:  # Ultralytics raises many kinds for a file that is not a model
            raise DetectorError(f"{self.path}: not a YOLO model ({type(exc).__name__}: {exc})") from None
        self.names = [str(names[i]) for i in sorted(names)]
        self.sha256 = model_sha256(self.path)

    def _load_export(self) -> None:
        """Load an exported model now (Ultralytics would on the first frame) and pin what the .pt does.

        A first call on a blank frame builds the backend. An export without dynamic shapes takes its
        export size only (Ultralytics would silently use it whatever ``imgsz`` says, so predict checks
        it). OpenVINO on a CPU with bf16 (AMX) computes in bf16 unless told otherwise; an FP32 export
        is recompiled at f32, so it records the boxes the .pt records; an FP16 (``--half``) export
        keeps OpenVINO's own choice, which is the point of asking for it, and so does an INT8 one
        (``--int8``: Ultralytics compiles it static per input shape on AMX CPUs, where the CPU plugin
        crashes on dynamic INT8 graphs).
        """
        self.model.predict(np.zeros((64, 64, 3), np.uint8), conf=self.conf, imgsz=self.imgsz, device=self.device,
                           verbose=False)
        backend = self.model.predictor.model
        meta = backend.metadata or {}
        if not meta.get("dynamic"):
            self.fixed_imgsz = int(max(backend.imgsz))
        quantize = str((meta.get("args") or {}).get("quantize"))
        self.precision = {"16": "fp16", "fp16": "fp16", "8": "int8", "int8": "int8"}.get(quantize, "fp32")
        if self.format == "openvino" and self.precision == "fp32":
            inner = backend.backend
            xml = self.path if self.path.is_file() else next(self.path.glob("*.xml"))
            ov_model = inner.ov.Core().read_model(model=str(xml), weights=xml.with_suffix(".bin"))
            inner.ov_compiled_model = inner.compile_model(
                ov_model, config={"PERFORMANCE_HINT": "LATENCY", "INFERENCE_PRECISION_HINT": inner.ov.Type.f32})
        if self.format == "openvino" and getattr(backend.backend, "read_model", None) is not None:
            _compile_once_per_shape(backend.backend)

    def with_imgsz(self, imgsz: int) -> YoloDetector:
        """The same loaded model, run at another input size (tiles at their own size, say)."""
        import copy

        twin = copy.copy(self)
        twin.imgsz = int(imgsz)
        return twin

    def predict(self, images: list[np.ndarray]) -> list[RawDetections]:
        if not images:
            return []
        if self.fixed_imgsz is not None and self.imgsz != self.fixed_imgsz:
            raise DetectorError(f"{self.path}: exported for imgsz {self.fixed_imgsz} only, asked for {self.imgsz}; "
                                f"export it again with --imgsz {self.imgsz}")
        bgr = [np.ascontiguousarray(img[..., ::-1]) for img in images]
        results = self.model.predict(bgr, conf=self.conf, imgsz=self.imgsz, device=self.device, verbose=False)
        out = []
        for r in results:
            b = r.boxes
            out.append(
                RawDetections(
                    boxes=b.xyxy.cpu().numpy().astype(np.float64).reshape(-1, 4),
                    scores=b.conf.cpu().numpy().astype(np.float64).reshape(-1),
                    class_ids=b.cls.cpu().numpy().astype(np.int64).reshape(-1),
                )
            )
        return out


STATIC_SHAPES_KEPT = 8
"""Compiled input shapes an INT8 OpenVINO model keeps (tiles, full frames, a short last batch)."""


def _compile_once_per_shape(inner) -> None:
    """Ultralytics runs an INT8 OpenVINO model on an AMX CPU as a static graph and compiles it again
    whenever the input shape changes (OpenVINO issue 37577), with no memory of earlier shapes. A tiled
    recording alternates two shapes (the tiles, the full frame), so it would compile twice a frame:
    measured when this was added, on 60 real frames at 320: 57 frames/s against 129 for FP32 (there is no
    switch to see it again). Here each shape is compiled
    once and kept (the last ``STATIC_SHAPES_KEPT``), then handed to Ultralytics' own forward."""
    from collections import OrderedDict

    compiled: OrderedDict[tuple, object] = OrderedDict()
    forward = inner.forward

    def cached_forward(im, **kwargs):
        shape = tuple(im.shape)
        if shape not in compiled:
            ov_model = inner.read_model()
            ov_model.reshape(list(shape))
            compiled[shape] = inner.compile_model(ov_model)
            while len(compiled) > STATIC_SHAPES_KEPT:
                compiled.popitem(last=False)
        compiled.move_to_end(shape)
        inner.ov_compiled_model = compiled[shape]
        return forward(im, **kwargs)

    inner.forward = cached_forward
