"""The only module that imports Ultralytics, and it never lets it reach the network.

Ultralytics reads its settings at import time and will try to download fonts, weights and
packages on demand. On the drone and in CI there is no internet, so before the first import we set
``YOLO_OFFLINE=true`` and ``YOLO_AUTOINSTALL=false``, point ``YOLO_CONFIG_DIR`` at a project-local
folder, and turn settings sync off. Weights are only ever passed as local paths.
"""

from __future__ import annotations

import hashlib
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


class YoloDetector:
    """An Ultralytics YOLO from a local weights file, run at a low confidence on purpose.

    ``conf`` 0.1 is the method's setting: nothing is missed, and the merge filter removes the
    duplicates that costs. Frames come in as RGB arrays and are handed to Ultralytics as BGR (its
    convention for arrays); boxes come back in the frame's own pixel coordinates.
    """

    def __init__(self, weights: str | Path, *, conf: float = 0.1, imgsz: int = 640, device: str = "cpu"):
        self.path = Path(weights)
        if not self.path.is_file():
            raise DetectorError(f"{self.path}: no such weights file (weights are only loaded from local paths)")
        import_ultralytics()
        from ultralytics import YOLO

        try:
            self.model = YOLO(str(self.path), task="detect")
            names = self.model.names
        except Exception as exc:  # Ultralytics raises many kinds for a file that is not a model
            raise DetectorError(f"{self.path}: not a YOLO model ({type(exc).__name__}: {exc})") from None
        self.names = [str(names[i]) for i in sorted(names)]
        self.conf = float(conf)
        self.imgsz = int(imgsz)
        self.device = device
        self.sha256 = file_sha256(self.path)

    def with_imgsz(self, imgsz: int) -> YoloDetector:
        """The same loaded model, run at another input size (tiles at their own size, say)."""
        import copy

        twin = copy.copy(self)
        twin.imgsz = int(imgsz)
        return twin

    def predict(self, images: list[np.ndarray]) -> list[RawDetections]:
        if not images:
            return []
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
