"""The pixels the review page sends: each frame scaled for the editor, and each box's crop cut from the
original, as data URLs (never through Streamlit's media route, which serves a file to anyone).

Why a module of its own: encoding a 4K frame costs a few hundred milliseconds on a small machine, so
the page asks for the next frames of the queue ahead of time (:func:`warm`, on a background thread)
and sends them to the browser before the operator gets there; the caches are plain thread-safe LRUs,
shared by the page's script runs and that thread. A missing or unreadable original is ``None`` with
a message, never an exception: the page shows a placeholder and goes on.
"""

from __future__ import annotations

import base64
import io
import threading
from collections import OrderedDict
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor

from PIL import Image

from harvest.media import MediaError, open_upright

EDITOR_MAX_SIDE = 2048
PREVIEW_SIDE = 640
"""The first picture of a frame the browser has not got yet: a JPEG decoded at 1/4 or 1/8 of its size
(libjpeg's DCT scaling, a few ms for a 4K frame) while the whole one is made on the background thread,
so the page's first frame is painted without waiting for a 4K decode and encode."""
CROP_SIDE = 112
"""A crop's longer side in the box list: a 10-px swimmer is magnified 11x, a big boat shrunk."""


class _LRU:
    def __init__(self, size: int):
        self.size, self.items, self.lock = size, OrderedDict(), threading.Lock()

    def get(self, key):
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        return None

    def put(self, key, value) -> None:
        with self.lock:
            self.items[key] = value
            self.items.move_to_end(key)
            while len(self.items) > self.size:
                self.items.popitem(last=False)


_frames = _LRU(24)  # path -> (data URL or None, message)
_crops = _LRU(4000)  # crop key -> data URL or None
_decoded = _LRU(2)  # path -> upright PIL image (to cut the crops of a box that moved)
_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="harvest-prefetch")
_pending: set[str] = set()
_pending_lock = threading.Lock()


def crop_key(det_id: str, box) -> str:
    """A crop's name: the box and its current extent (a moved box is a new crop)."""
    return f"{det_id}:" + ",".join(f"{float(v):.1f}" for v in box)


def _data_url(im: Image.Image, quality: int) -> str:
    buf = io.BytesIO()
    im.save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _open(path: str) -> tuple[Image.Image | None, str]:
    im = _decoded.get(path)
    if im is not None:
        return im, ""
    try:
        im = open_upright(path)  # boxes are in upright pixels: a rotated original must not lie sideways
    except (MediaError, OSError, ValueError) as exc:
        return None, f"the original {path} cannot be read ({exc})"
    _decoded.put(path, im)
    return im, ""


def _crop(im: Image.Image, box) -> str:
    x1, y1, x2, y2 = (float(v) for v in box)
    x1, x2 = sorted((min(max(x1, 0), im.width), min(max(x2, 0), im.width)))
    y1, y2 = sorted((min(max(y1, 0), im.height), min(max(y2, 0), im.height)))
    piece = im.crop((int(x1), int(y1), max(int(x1) + 1, round(x2)), max(int(y1) + 1, round(y2))))
    k = CROP_SIDE / max(piece.width, piece.height)
    piece = piece.resize((max(1, round(piece.width * k)), max(1, round(piece.height * k))),
                         Image.Resampling.LANCZOS if k < 1 else Image.Resampling.BICUBIC)
    return _data_url(piece, 85)


def frame_image(path: str) -> tuple[str | None, str]:
    """(data URL of the frame scaled to EDITOR_MAX_SIDE, "") or (None, why it cannot be shown)."""
    got = _frames.get(path)
    if got is not None:
        return got
    im, message = _open(path)
    if im is None:
        got = (None, message)
    else:
        small = im.copy()
        small.thumbnail((EDITOR_MAX_SIDE, EDITOR_MAX_SIDE))
        got = (_data_url(small, 85), "")
    _frames.put(path, got)
    return got


def preview(path: str) -> tuple[str | None, str]:
    """(data URL of the frame at most PREVIEW_SIDE px, "") or (None, why it cannot be shown)."""
    try:
        small = open_upright(path, reduced_by=8)
    except (MediaError, OSError, ValueError) as exc:
        return None, f"the original {path} cannot be read ({exc})"
    small.thumbnail((PREVIEW_SIDE, PREVIEW_SIDE))
    return _data_url(small, 70), ""


def cached_crops(boxes: Iterable[tuple[str, tuple]]) -> tuple[dict[str, str | None], bool]:
    """The crops of (det_id, box) made already, and whether every one is."""
    out, complete = {}, True
    for det_id, box in boxes:
        key = crop_key(det_id, box)
        got = _crops.get(key)
        if got is None:
            complete = False
        else:
            out[key] = got
    return out, complete


def crops(path: str, boxes: Iterable[tuple[str, tuple]]) -> dict[str, str | None]:
    """crop key -> data URL of each (det_id, box) cut from the original at its current extent, magnified
    to CROP_SIDE on its longer side; None for each when the original cannot be read."""
    out, missing = {}, []
    for det_id, box in boxes:
        key = crop_key(det_id, box)
        got = _crops.get(key)
        if got is None:
            missing.append((key, box))
        else:
            out[key] = got
    if missing:
        im, _ = _open(path)
        for key, box in missing:
            out[key] = _crop(im, box) if im is not None else None
            if im is not None:
                _crops.put(key, out[key])
    return out


def ready(path: str) -> bool:
    return _frames.get(path) is not None


def warm(path: str, boxes: list[tuple[str, tuple]]) -> None:
    """Encode a frame and its crops on the background thread, so that showing it later costs nothing."""
    with _pending_lock:
        if path in _pending or ready(path):
            return
        _pending.add(path)

    def job():
        try:
            frame_image(path)
            crops(path, boxes)
        finally:
            with _pending_lock:
                _pending.discard(path)

    _pool.submit(job)
