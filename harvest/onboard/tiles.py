"""Tiled inference: a 4K drone frame seen as overlapping model-sized tiles, plus the whole frame.

At 640 px a 3840x2160 frame shrinks six-fold, and the median SeaDronesSee swimmer (36 px) becomes
6 px: below what a YOLO can see. Slicing the frame into tiles at the model's own size keeps small
objects at full resolution (the SAHI method, Akyon et al. 2022); a pass over the whole frame at
``imgsz`` still finds objects larger than a tile.

Three rules keep the known failure modes of slicing away:

* **Seams.** Tiles overlap (0.2 by default, so an object up to ``0.2 * tile`` px is whole in at
  least one tile). A box cut by a seam lies inside the whole box that the neighbouring tile (or the
  full-frame pass) sees, so the IoS merge joins the two: no duplicates at slice borders.
* **Swallowing.** Tile and full-frame boxes go through the same merge filter with its protected
  classes, so a swimmer inside a boat's box is never absorbed by it.
* **Batching that pays.** On a GPU the tiles of a batch of frames go through the model 16 at a
  time; on a CPU one at a time, which measured faster there (see ``TILE_BATCH_CPU``). The shift into
  frame coordinates is one vectorised add per tile and the merge runs once per batch of frames, so
  post-processing never holds the model up (``make bench``: bench/tiles.py).

Each raw box remembers its pass: the window it was found in, or None for the full frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harvest.onboard.detect import Detector, RawDetections

DEFAULT_OVERLAP = 0.2
TILE_BATCH_GPU = 16
"""Tiles per model call on a GPU: enough to fill it, few enough to bound memory."""
TILE_BATCH_CPU = 1
"""Tiles per model call on a CPU. Measured on 2 cores (YOLOv8n, 640-px tiles of a 4K frame): 83 ms a
tile one by one, 93-108 ms a tile in batches of 2 to 32. A CPU gains nothing from a batch, and the
per-call overhead of Ultralytics is already in the single-call time."""


def default_tile_batch(device: str | None) -> int:
    return TILE_BATCH_CPU if str(device or "cpu").lower() == "cpu" else TILE_BATCH_GPU

Window = tuple[int, int, int, int]  # x1, y1, x2, y2 in frame pixels


class TileError(ValueError):
    """Tile settings that cannot work (a tile smaller than 32 px, an overlap outside [0, 0.9])."""


def check_tile_settings(tile: int, overlap: float) -> None:
    if tile < 32:
        raise TileError(f"--tile {tile}: a tile must be at least 32 px")
    if not 0.0 <= overlap <= 0.9:
        raise TileError(f"--tile-overlap {overlap}: choose an overlap from 0 to 0.9")


def _starts(length: int, size: int, overlap: float) -> list[int]:
    """Window starts along one side: the fewest windows whose overlap is at least ``overlap``,
    spread evenly, the first at 0 and the last flush with the border."""
    if length <= size:
        return [0]
    stride = max(1.0, size * (1.0 - overlap))
    n = math.ceil((length - size) / stride) + 1
    return [round(k * (length - size) / (n - 1)) for k in range(n)]


def tile_windows(width: int, height: int, tile: int, overlap: float = DEFAULT_OVERLAP) -> list[Window]:
    """The tiles of a frame, row by row; none when the frame is no larger than one tile."""
    check_tile_settings(tile, overlap)
    if width <= tile and height <= tile:
        return []
    tw, th = min(tile, width), min(tile, height)
    return [(x, y, x + tw, y + th) for y in _starts(height, th, overlap) for x in _starts(width, tw, overlap)]


@dataclass(frozen=True)
class TiledDetections(RawDetections):
    """Raw detections in frame coordinates, each with the window it came from (NaN row: full frame)."""

    windows: np.ndarray | None = None  # (n, 4) float: the tile of each box, NaN for the full frame

    def select(self, keep) -> TiledDetections:
        return TiledDetections(self.boxes[keep], self.scores[keep], self.class_ids[keep], self.windows[keep])

    def window_of(self, i: int) -> Window | None:
        w = self.windows[i]
        return None if np.isnan(w[0]) else tuple(int(v) for v in w)


def _concat(parts: list[tuple[RawDetections, np.ndarray]]) -> TiledDetections:
    if not parts:
        return TiledDetections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 4)))
    return TiledDetections(
        np.concatenate([p.boxes for p, _ in parts]).reshape(-1, 4),
        np.concatenate([p.scores for p, _ in parts]),
        np.concatenate([p.class_ids for p, _ in parts]).astype(np.int64),
        np.concatenate([np.broadcast_to(w, (len(p), 4)) for p, w in parts]).reshape(-1, 4).astype(np.float64),
    )


class TiledDetector:
    """A detector that sees each frame as tiles (``tiles``, a detector at the tile's size) and,
    unless ``full`` is None, as a whole (``full``, a detector at ``imgsz``).

    A frame no larger than a tile is not sliced: it goes through ``full`` (or ``tiles`` when there is
    no full-frame pass) once.
    """

    def __init__(self, tiles: Detector, tile: int, overlap: float = DEFAULT_OVERLAP, full: Detector | None = None,
                 tile_batch: int | None = None):
        check_tile_settings(tile, overlap)
        self.tiles, self.full = tiles, full
        batch = tile_batch or default_tile_batch(getattr(tiles, "device", "cpu"))
        self.tile, self.overlap, self.tile_batch = int(tile), float(overlap), max(1, int(batch))
        self.names = list(tiles.names)
        if full is not None and list(full.names) != self.names:
            raise ValueError("the tile and full-frame detectors must be one model")
        # what the recorder notes about the model
        self.path = getattr(tiles, "path", None)
        self.sha256 = getattr(tiles, "sha256", None)
        self.calls = 0  # model calls made (for the benchmark)

    def settings(self) -> dict:
        return {"tile": self.tile, "tile_overlap": self.overlap, "full_frame": self.full is not None,
                "tile_imgsz": getattr(self.tiles, "imgsz", None), "tile_batch": self.tile_batch}

    def predict(self, images: list[np.ndarray]) -> list[TiledDetections]:
        parts: list[list[tuple[RawDetections, np.ndarray]]] = [[] for _ in images]
        nan = np.full(4, np.nan)
        windows = [tile_windows(im.shape[1], im.shape[0], self.tile, self.overlap) for im in images]
        whole = [k for k, wins in enumerate(windows) if self.full is not None or not wins]
        model = self.full if self.full is not None else self.tiles
        for start in range(0, len(whole), self.tile_batch):
            chunk = whole[start : start + self.tile_batch]
            for k, raw in zip(chunk, self._call(model, [images[k] for k in chunk]), strict=True):
                parts[k].append((raw, nan))
        jobs = [(k, w) for k, wins in enumerate(windows) for w in wins]
        for start in range(0, len(jobs), self.tile_batch):
            chunk = jobs[start : start + self.tile_batch]
            crops = [images[k][y1:y2, x1:x2] for k, (x1, y1, x2, y2) in chunk]
            for (k, win), raw in zip(chunk, self._call(self.tiles, crops), strict=True):
                if len(raw):
                    shift = np.array([win[0], win[1], win[0], win[1]], dtype=np.float64)
                    raw = RawDetections(raw.boxes + shift, raw.scores, raw.class_ids)
                    parts[k].append((raw, np.array(win, dtype=np.float64)))
        return [_concat(p) for p in parts]

    def _call(self, model: Detector, images: list[np.ndarray]) -> list[RawDetections]:
        self.calls += 1
        return model.predict(images)


def tiled_mask(raw: RawDetections) -> np.ndarray:
    """Per box of ``raw``: True when a tile pass found it (the ``tiles`` merge box reads this)."""
    if isinstance(raw, TiledDetections):
        return ~np.isnan(raw.windows[:, 0])
    return np.zeros(len(raw), dtype=bool)


def tile_of(raw: RawDetections, i: int) -> Window | None:
    """The window box ``i`` of ``raw`` was found in; None for a full-frame (or untiled) pass."""
    return raw.window_of(i) if isinstance(raw, TiledDetections) else None


def make_detector(base, *, tile: int | None, overlap: float = DEFAULT_OVERLAP, full_frame: bool = True,
                  tile_imgsz: int | None = None, tile_batch: int | None = None):
    """``base`` as it is without ``tile``; otherwise a TiledDetector whose tile pass runs ``base`` at
    ``tile_imgsz`` (default: the tile size) and whose full-frame pass runs ``base`` at its imgsz."""
    if not tile:
        return base
    tiles = base.with_imgsz(tile_imgsz or tile) if hasattr(base, "with_imgsz") else base
    return TiledDetector(tiles, tile, overlap, full=base if full_frame else None, tile_batch=tile_batch)
