"""What a frame becomes in an export: the whole frame, or (``--tile``) the tiles a tiled recorder sees.

A model that flies with ``--tile 640`` sees 640-px tiles at full resolution; training it on whole
4K frames shrunk to 640 px teaches it objects six times smaller than it will meet. So a tiled export
cuts every frame into the windows of :func:`harvest.onboard.tiles.tile_windows` (the same grid the recorder
uses), with these rules:

* **A box cut by a tile border** is clipped to the tile and kept when at least ``MIN_VISIBLE`` (half)
  of its area lies inside, and when what is left is at least 2 px each way. A half object still
  looks like the object; a sliver does not, and teaching the model to fire on slivers would only
  add seam duplicates. With the default overlap, an object up to 0.2 of a tile is whole in at least
  one tile, so nothing small is lost.
* **Backgrounds.** Tiles with no label are most tiles of a drone frame (open water). They are kept
  at ``background_ratio`` per tile with a label, chosen by a hash of the seed, the frame and the
  window: deterministic, and spread over the frames. A tile that a labelled box touches at all
  (a sliver that was dropped) is never a background: it would teach the model that part of an
  object is water.
* Frames no larger than a tile are exported whole, as one piece.
* The split is decided per frame group before slicing, so a frame's tiles never sit in two splits.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass

import numpy as np
from PIL import ExifTags, Image

from harvest.media import GREY16_MODES, open_upright
from harvest.onboard.tiles import Window, tile_windows

MIN_VISIBLE = 0.5
MIN_SIDE_PX = 2.0
TILE_JPEG_QUALITY = 95


@dataclass(frozen=True)
class Piece:
    """One image of the export: a frame, or one tile of it (``window``), with its labels in the
    piece's own pixel coordinates."""

    item: object  # export._Item
    window: Window | None  # None: the whole frame
    boxes: np.ndarray  # (n, 4) xyxy in the piece's pixels
    det_index: tuple[int, ...]  # which of item.dets each box is

    @property
    def size(self) -> tuple[int, int]:
        if self.window is None:
            return int(self.item.frame.width), int(self.item.frame.height)
        x1, y1, x2, y2 = self.window
        return x2 - x1, y2 - y1


def clip_to_window(boxes: np.ndarray, window: Window, min_visible: float = MIN_VISIBLE) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (frame xyxy) clipped to ``window`` and shifted into it; returns them and the indices of
    the boxes kept (by the rule in the module docstring)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    x1, y1, x2, y2 = window
    clipped = np.column_stack([
        np.clip(boxes[:, 0], x1, x2), np.clip(boxes[:, 1], y1, y2),
        np.clip(boxes[:, 2], x1, x2), np.clip(boxes[:, 3], y1, y2),
    ])
    w, h = clipped[:, 2] - clipped[:, 0], clipped[:, 3] - clipped[:, 1]
    area = np.maximum((boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]), 1e-9)
    keep = np.flatnonzero((w * h / area >= min_visible) & (w >= MIN_SIDE_PX) & (h >= MIN_SIDE_PX))
    return clipped[keep] - np.array([x1, y1, x1, y1], dtype=np.float64), keep


def _touches(boxes: np.ndarray, window: Window) -> bool:
    """Some box overlaps the window at all."""
    x1, y1, x2, y2 = window
    return bool(((boxes[:, 0] < x2) & (boxes[:, 2] > x1) & (boxes[:, 1] < y2) & (boxes[:, 3] > y1)).any())


def _rank(seed: int, frame_id: str, window: Window) -> int:
    return int.from_bytes(hashlib.sha256(f"{seed}:{frame_id}:{window}".encode()).digest()[:8], "big")


def plan_pieces(items, tile: int | None, overlap: float, background_ratio: float, seed: int) -> list[Piece]:
    """Every piece the export writes, in a deterministic order (mission, frame, window)."""
    pieces: list[Piece] = []
    backgrounds: list[Piece] = []
    for it in items:
        f = it.frame
        boxes = np.array([d.box for d in it.dets], dtype=np.float64).reshape(-1, 4)
        boxes = np.clip(boxes, 0, [f.width, f.height, f.width, f.height])
        windows = tile_windows(int(f.width), int(f.height), tile, overlap) if tile else []
        if not windows:
            pieces.append(Piece(it, None, boxes, tuple(range(len(boxes)))))
            continue
        for win in windows:
            inside, keep = clip_to_window(boxes, win)
            piece = Piece(it, win, inside, tuple(int(k) for k in keep))
            if len(keep):
                pieces.append(piece)
            elif not _touches(boxes, win):  # a tile with a cut-off part of an object is no background
                backgrounds.append(piece)
    if tile:
        wanted = round(background_ratio * sum(1 for p in pieces if p.det_index))
        backgrounds.sort(key=lambda p: _rank(seed, p.item.frame.frame_id, p.window))
        pieces += backgrounds[:wanted]
    pieces.sort(key=lambda p: (p.item.mission, p.item.frame.frame_id, p.window or (0, 0, 0, 0)))
    return pieces


class FrameImages:
    """The bytes of each piece: a whole frame's original file as it is, a tile cut from the decoded
    frame and encoded once (the last frame decoded is kept, since a frame's pieces come together).

    ``plain_readers``: the export's readers decode files with Pillow and nothing else (COCO's: RF-DETR
    opens images with ``Image.open(...).convert("RGB")``), which applies no EXIF rotation and clips
    16-bit grey to white. A whole frame stored sideways (EXIF Orientation) or as 16-bit grey is then
    written as its upright 8-bit pixels, encoded as a tile is, so that the picture read is the one its
    boxes are in. YOLO's reader (OpenCV, in the Ultralytics trainer) does both itself and gets the
    original as it is."""

    def __init__(self, roots: dict, *, plain_readers: bool = False):
        self.roots = roots
        self.plain_readers = plain_readers
        self._last: tuple[str, Image.Image] | None = None

    def piece_bytes(self, piece: Piece) -> tuple[bytes, str]:
        it = piece.item
        path = self.roots[it.mission] / it.frame.original
        window = piece.window
        if window is None:
            if not (self.plain_readers and not read_as_stored(path)):
                return path.read_bytes(), path.suffix.lower() or ".jpg"
            window = (0, 0, int(it.frame.width), int(it.frame.height))
        if self._last is None or self._last[0] != it.frame.frame_id:
            self._last = (it.frame.frame_id, open_upright(path))  # boxes are in upright pixels
        buf = io.BytesIO()
        self._last[1].crop(window).save(buf, format="JPEG", quality=TILE_JPEG_QUALITY)
        return buf.getvalue(), ".jpg"


def read_as_stored(path) -> bool:
    """A plain decoder reads the file as the boxes see it: no EXIF rotation, 8 bits (the header only)."""
    with Image.open(path) as im:
        return im.getexif().get(ExifTags.Base.Orientation, 1) in (0, 1) and im.mode not in GREY16_MODES
