"""The crops of boxes, cut from the originals on the ground on first use and kept beside them.

Why: on board, cutting and encoding a JPEG per merged box costs the Pi time the model wants (and a
reduced decode has no full-resolution pixels to cut from), while the ground station has the originals
and the time. So by default the recorder writes no crops (``harvest record --crops ground``) and
whatever shows a box's crop (the gallery, the notebook) asks here. A crop written on board
(``--crops onboard``, or a mission recorded before) is used as it is.

A cut crop is cached as ``crops/<det_id>-<box>.jpg`` (``box``: a digest of its extent, so a box an
operator moved gets a new crop), written atomically: two viewers cutting the same crop at once both
end with a whole file. Caching is not a review action and changes no record: a viewer may cause it,
and a read-only mission folder only means the crop is cut again next time.
"""

from __future__ import annotations

import hashlib
import logging
import re
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from harvest.atomic import atomic_write_bytes
from harvest.media import MediaError, crop_jpeg, inside, open_upright
from harvest.store import MissionStore
from harvest.types import Detection

log = logging.getLogger(__name__)
_PLAIN = re.compile(r"[0-9A-Za-z_-]{1,64}")


def cached_name(det: Detection) -> str:
    """Where a crop cut on the ground is kept, relative to the mission folder. The det_id is a uuid
    the recorder made; one that is not a plain name (a record from a foreign mission folder) is
    hashed, so no record can name a file out of ``crops/``."""
    extent = ",".join(f"{float(v):.2f}" for v in det.box)
    plain = _PLAIN.fullmatch(det.det_id) is not None
    stem = det.det_id if plain else hashlib.sha256(det.det_id.encode()).hexdigest()[:32]
    return f"crops/{stem}-{hashlib.sha256(extent.encode()).hexdigest()[:10]}.jpg"


def _ready(store: MissionStore, det: Detection) -> Path | None:
    """The crop already on disk: the recorder's (unless the box was moved since), else one cut before;
    an empty file (a power cut before the cache reached the disk) is none."""
    for name in (None if det.moved else det.crop, cached_name(det)):
        if name:
            try:
                path = inside(store.root, name)
            except MediaError:
                continue  # a record naming a path out of the folder: never read it
            if path.is_file() and path.stat().st_size > 0:
                return path
    return None


def crop_jpegs(store: MissionStore, dets: Iterable[Detection], *,
               decoded: Callable[[Path], object] = open_upright) -> dict[str, bytes | None]:
    """det_id -> its crop's JPEG bytes, cutting (and caching) the missing ones, each original decoded
    once; None where the original is missing or unreadable (logged; the other crops still come).

    The one crop pipeline: the review page, the gallery, the notebook and the track strip all ask here.
    ``decoded``: how an original is opened upright (the review page passes its cache of the frame it
    is showing, so a crop costs no second decode)."""
    out: dict[str, bytes | None] = {}
    missing: dict[str, list[Detection]] = {}
    for det in dets:
        path = _ready(store, det)
        try:
            out[det.det_id] = path.read_bytes() if path is not None else None
        except OSError:
            out[det.det_id] = None
        if out[det.det_id] is None:
            missing.setdefault(det.frame_id, []).append(det)
    if not missing:
        return out
    view = store.view()
    for frame_id, todo in missing.items():
        frame = view.frame(frame_id)
        if frame is None:
            continue
        try:
            rgb = np.asarray(decoded(inside(store.root, frame.original)))
        except (OSError, MediaError, ValueError) as exc:
            log.warning("%s: cannot cut crops from %s (%s)", store.root, frame.original, exc)
            continue
        for det in todo:
            name = cached_name(det)
            out[det.det_id] = data = crop_jpeg(rgb, det.box)  # the recorder's quality: both kinds alike
            try:
                atomic_write_bytes(inside(store.root, name), data, fsync=False)  # crops/ a link out: refused
            except (OSError, MediaError) as exc:  # a read-only mission: shown all the same, cut again next time
                log.warning("%s: cannot cache %s (%s)", store.root, name, exc)
    return out


def crop_jpeg_of(store: MissionStore, det: Detection) -> bytes | None:
    """One box's crop (see crop_jpegs)."""
    return crop_jpegs(store, [det])[det.det_id]
