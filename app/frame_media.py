"""The pixels the review page sends: each frame scaled for the editor, and each box's crop (from
harvest.review.crops, the one crop pipeline: cut once, cached beside the original), as data URLs
(never through Streamlit's media route, which serves a file to anyone).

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
from harvest.review.crops import crop_jpegs
from harvest.store import MissionStore
from harvest.types import Detection

EDITOR_MAX_SIDE = 2048
PREVIEW_SIDE = 640
"""The first picture of a frame the browser has not got yet: a JPEG decoded at 1/4 or 1/8 of its size
(libjpeg's DCT scaling, a few ms for a 4K frame) while the whole one is made on the background thread,
so the page's first frame is painted without waiting for a 4K decode and encode."""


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
_decoded = _LRU(2)  # path -> upright PIL image (to cut the crops a frame lacks without decoding it again)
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


def cached_crops(dets: Iterable[Detection]) -> tuple[dict[str, str | None], bool]:
    """The crops of these boxes made already, and whether every one is."""
    out, complete = {}, True
    for d in dets:
        key = crop_key(d.det_id, d.box)
        got = _crops.get(key)
        if got is None:
            complete = False
        else:
            out[key] = got
    return out, complete


def _decoded_upright(path) -> Image.Image:
    im, message = _open(str(path))
    if im is None:
        raise MediaError(message)
    return im


def crops(store: MissionStore, dets: Iterable[Detection]) -> dict[str, str | None]:
    """crop key -> data URL of each box's crop at its current extent (harvest.review.crops: the disk
    cache, or cut from the original this page has decoded); None where the original cannot be read.
    The browser scales it (a 10-px swimmer magnified, a big boat shrunk)."""
    out, missing = {}, []
    for d in dets:
        key = crop_key(d.det_id, d.box)
        got = _crops.get(key)
        if got is None:
            missing.append(d)
        else:
            out[key] = got
    if missing:
        jpegs = crop_jpegs(store, missing, decoded=_decoded_upright)
        for d in missing:
            data = jpegs.get(d.det_id)
            key = crop_key(d.det_id, d.box)
            out[key] = None if data is None else "data:image/jpeg;base64," + base64.b64encode(data).decode("ascii")
            if data is not None:
                _crops.put(key, out[key])
    return out


def _once_in_background(key: str, work) -> None:
    """Run ``work`` on the background thread unless a job of the same key is queued or running."""
    with _pending_lock:
        if key in _pending:
            return
        _pending.add(key)

    def job():
        try:
            work()
        finally:
            with _pending_lock:
                _pending.discard(key)

    _pool.submit(job)


def warm_crops(store: MissionStore, boxes: list[Detection]) -> None:
    """Cut boxes' crops on the background thread (a track's strip: one crop from each of its frames)."""
    _once_in_background("crops:" + ",".join(sorted(crop_key(d.det_id, d.box) for d in boxes)),
                        lambda: crops(store, boxes))


def ready(path: str) -> bool:
    return _frames.get(path) is not None


def warm(store: MissionStore, path: str, boxes: list[Detection]) -> None:
    """Encode a frame and its crops on the background thread, so that showing it later costs nothing."""
    if not ready(path):
        _once_in_background(path, lambda: (frame_image(path), crops(store, boxes)))
