"""Near-identical frames: the export's grouping rule, and the group a frame gets when it is recorded.

Thirty consecutive video frames are one scene seen thirty times. The export keeps such a run in one
split (harvest.dataset.export), and the learned review order (harvest.review.order) keeps it from
crowding the queue. Both judge alike: consecutive frames whose small grey thumbnails correlate at
least ``SIMILAR``, or neighbours in one numbered sequence (a video's frame index, a numbered file).

The export reads the originals at export time; the review order must not (a queue over 100,000
frames reads no picture), so the recorder and the labelled-image ingest give each frame its group as
they store it (``Frame.group``), with a :class:`GroupTracker` over the frames in the order they come.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

SIMILAR = 0.9
"""Consecutive frames whose 32x18 grey thumbnails correlate at least this much are one group. Measured
on SeaDronesSee: consecutive video frames 0.98-0.99; unrelated frames: median 0.18, 99th pct 0.8."""
VIDEO_GAP = 30
"""Frames of one video within this many frame numbers of each other are one sequence (--every k)."""
FILE_GAP = 2
"""Files numbered 1 or 2 apart in one folder (frames dumped from a video) are one sequence; stills
numbered further apart are judged by their look alone."""
LOOK_SIZE = (32, 18)


def normalised(small: np.ndarray) -> np.ndarray:
    """A thumbnail at zero mean and unit length, so that a dot product is a correlation."""
    small = np.asarray(small, dtype=np.float64)
    small = small - small.mean()
    norm = np.linalg.norm(small)
    return small / norm if norm > 0 else small


def look(rgb: np.ndarray) -> np.ndarray:
    """A decoded frame's look (RGB or BGR pixels, either: the grey is the channels' mean): its 32x18
    grey thumbnail, area-averaged, normalised. The export's ``signature`` is the same from the file.

    The colour frame is area-averaged first and made grey after (averaging commutes with the channel
    mean): a full-frame grey in floats cost 61 ms a frame on the recorder's main thread, more than a
    third of what the model took on 4K and full-HD frames (bench/record_cost.py)."""
    pixels = rgb[..., ::-1] if rgb.ndim == 3 and rgb.strides[-1] < 0 else rgb  # the decoder's BGR: no copy
    small = cv2.resize(np.ascontiguousarray(pixels), LOOK_SIZE, interpolation=cv2.INTER_AREA).astype(np.float64)
    return normalised(small if small.ndim == 2 else small.mean(axis=2))


def sequence_position(source_name: str) -> tuple[str, int, int] | None:
    """(sequence, number, allowed gap) of a frame from its source name: a video's frame index, or the
    number at the end of a file name (``DJI_0108_000123.jpg`` -> ("…/DJI_0108_", 123, 2))."""
    m = re.search(r"^(.*)#frame=(\d+)$", source_name)
    if m:
        return m.group(1), int(m.group(2)), VIDEO_GAP
    path = Path(source_name)
    m = re.search(r"^(.*?)(\d+)$", path.stem)
    if m:
        return str(path.parent / m.group(1)), int(m.group(2)), FILE_GAP
    return None


def same_group(prev_name: str | None, prev_look, name: str, this_look) -> bool:
    """Consecutive frames that look alike, or that are neighbours in one numbered sequence."""
    if prev_name is None:
        return False
    if prev_look is not None and this_look is not None and float((this_look * prev_look).sum()) >= SIMILAR:
        return True
    a, b = sequence_position(prev_name or ""), sequence_position(name or "")
    return a is not None and b is not None and a[0] == b[0] and abs(a[1] - b[1]) <= a[2]


class GroupTracker:
    """Gives frames, in the order they are stored, their group: the id of the group's first frame
    (its frame id, shortened). A new run starts a new group at its first frame."""

    def __init__(self):
        self._prev: tuple[str, np.ndarray, str] | None = None

    def group_of(self, frame_id: str, source_name: str, rgb: np.ndarray) -> str:
        this = look(rgb)
        if self._prev is not None and same_group(self._prev[0], self._prev[1], source_name, this):
            group = self._prev[2]
        else:
            group = frame_id[:16]
        self._prev = (source_name, this, group)
        return group
