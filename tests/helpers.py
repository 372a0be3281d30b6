"""Test doubles and small builders shared by the tests (real files, real store; only the model is faked)."""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np
from PIL import Image

from harvest.onboard.detect import RawDetections
from harvest.synth import labelled_scene


class ClusterDetector:
    """A stand-in for YOLO that fires what a low-confidence model fires: per image, a cluster of three
    overlapping boxes of mixed classes in the middle, and one lone box in a corner. Real tests cover
    the same path with a real YOLO; this one isolates the pipeline's logic and is fast."""

    names = ["boat", "ship", "buoy", "swimmer", "drowning_person", "garbage"]

    def __init__(self, delay: float = 0.0):
        self.delay = delay
        self.calls = 0

    def predict(self, images):
        self.calls += 1
        if self.delay:
            time.sleep(self.delay * len(images))
        out = []
        for img in images:
            h, w = img.shape[:2]
            cx, cy, s = w / 2, h / 2, min(w, h) / 4
            boxes = np.array([
                [cx - s, cy - s / 2, cx + s, cy + s / 2],
                [cx - s + 1, cy - s / 2, cx + s, cy + s / 2 + 1],
                [cx - s / 2, cy - s / 4, cx + s / 2, cy + s / 4],
                [0, 0, w / 10, h / 10],
            ])
            out.append(RawDetections(boxes, np.array([0.6, 0.4, 0.3, 0.2]), np.array([0, 1, 0, 2])))
        return out


def jpeg_bytes(seed: int, size=(160, 120)) -> bytes:
    scene = labelled_scene(ClusterDetector.names, size[0], size[1], seed=seed, max_objects=3)
    buf = io.BytesIO()
    scene.image.save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def write_frames(folder: Path, n: int, start: int = 0, size=(160, 120)) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(start, start + n):
        p = folder / f"frame_{k:04d}.jpg"
        p.write_bytes(jpeg_bytes(k, size))
        paths.append(p)
    return paths


def decompression_bomb(path: Path, side: int = 12_000) -> Path:
    """A small PNG that claims side x side pixels (144 MP for the default)."""
    Image.new("1", (side, side)).save(path, format="PNG", optimize=True)
    return path


class ServerClock:
    """The clock of a server a test starts with ``env``: the test moves it on (:meth:`advance`) instead of
    sleeping through a session's time or a login wait (harvest.clock reads the file on each call)."""

    def __init__(self, path: Path):
        self.path, self.seconds = Path(path), 0.0
        self.path.write_text("0")

    @property
    def env(self) -> dict[str, str]:
        from harvest.clock import SKEW_FILE_ENV

        return {SKEW_FILE_ENV: str(self.path)}

    def advance(self, seconds: float) -> None:
        import os

        self.seconds += seconds
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(repr(self.seconds))
        os.replace(tmp, self.path)  # a reader sees the old number or the new one, never half a file


def answers(base: str) -> bool:
    """Whether the Streamlit server at ``base`` (``http://127.0.0.1:PORT``) answers its health check."""
    import urllib.request

    try:
        with urllib.request.urlopen(f"{base}/_stcore/health", timeout=2) as r:
            return r.status == 200
    except OSError:
        return False


def stop_process_group(proc, timeout: float = 10.0) -> None:
    """Stop a server started with ``start_new_session=True`` and everything it started: SIGTERM to
    its process group, then SIGKILL if anything is still there after ``timeout``."""
    from harvest.children import stop_group

    stop_group(proc, timeout)


SDS_TO_HARVEST = {0: 3, 1: 0, 2: 0, 3: 2, 4: 2}
"""SeaDronesSee's YOLO ids (swimmer, boat, jetski, life_saving_appliances, buoy) as ClusterDetector's."""


class LabelDetector:
    """A stand-in for YOLO on real SeaDronesSee frames: it "detects" each frame's ground-truth boxes
    (its YOLO label file), with scores from 0.9 down, in the order the recorder reads the folder
    (sorted names). Real pixels and real object sizes (a 25-px swimmer in a 4K frame), known boxes."""

    names = ClusterDetector.names

    def __init__(self, label_files: list[Path]):
        self.labels = list(label_files)

    def predict(self, images):
        out = []
        for img in images:
            h, w = img.shape[:2]
            rows = [line.split() for line in self.labels.pop(0).read_text().splitlines() if line.strip()]
            boxes = np.array([[(float(cx) - float(bw) / 2) * w, (float(cy) - float(bh) / 2) * h,
                               (float(cx) + float(bw) / 2) * w, (float(cy) + float(bh) / 2) * h]
                              for _, cx, cy, bw, bh in rows]).reshape(-1, 4)
            scores = np.array([max(0.12, 0.9 - 0.13 * k) for k in range(len(rows))])
            out.append(RawDetections(boxes, scores, np.array([SDS_TO_HARVEST[int(c)] for c, *_ in rows])))
        return out


def record_real(realdata: Path, root: Path, stems, mission: str = "sea", ws: Path | None = None):
    """Shared SeaDronesSee frames (by stem) copied into ``root/frames`` and recorded into the mission
    ``<ws>/missions/<mission>`` (``ws`` default ``root/ws``) by a LabelDetector (their ground truth as the
    model's boxes)."""
    import shutil

    from harvest.classes import load_taxonomy
    from harvest.onboard.recorder import Recorder, iter_source
    from harvest.store import MissionStore

    sds = realdata / "seadronessee" / "val"
    frames = root / "frames"
    frames.mkdir(parents=True)
    for stem in stems:
        shutil.copy(sds / "images" / f"{stem}.jpg", frames / f"{stem}.jpg")
    store = MissionStore.create((ws or root / "ws") / "missions" / mission)
    labels = [sds / "labels" / f"{s}.txt" for s in sorted(stems)]
    Recorder(store, LabelDetector(labels), load_taxonomy()).run(iter_source(str(frames)))
    return store


def write_video(path: Path, frames: int, fps: float, step: int = 20, size=(160, 120)) -> Path:
    """A real MJPG video of ``frames`` flat grey frames, the k-th at grey level ``step * k``."""
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    for k in range(frames):
        writer.write(np.full((size[1], size[0], 3), step * k % 256, np.uint8))
    writer.release()
    return path
