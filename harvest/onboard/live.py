"""Live capture that never falls behind: only the newest frame is kept when the model is slower than
the camera.

A grabber thread reads the capture (a camera index, a stream URL, or a video file played at its own
frame rate times ``speed``, which is how the tests stand in for a camera) as fast as it delivers,
and keeps one frame in a single slot. The recorder takes the newest frame when it is ready for one;
every frame that was overwritten before it was taken is counted as dropped. Memory holds one frame
however slow the model is, and ``max_fps`` caps the work done.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harvest.clock import utc_iso
from harvest.media import DecodedImage, encode_jpeg, sha256_bytes
from harvest.onboard.sources import SourceItem, open_capture


@dataclass
class LiveStats:
    seen: int = 0  # frames the capture delivered
    taken: int = 0  # frames handed to the recorder
    dropped: int = 0  # frames replaced by a newer one before anyone took them
    started: float = 0.0
    ended: float = 0.0

    @property
    def effective_fps(self) -> float:
        span = (self.ended or time.monotonic()) - self.started
        return self.taken / span if span > 0 else 0.0

    def line(self) -> str:
        return (f"live: {self.seen} frames seen, {self.taken} taken, {self.dropped} dropped, "
                f"{self.effective_fps:.1f} frames/s recorded")


class LiveSource:
    """The newest frame of a capture, one at a time (see the module docstring)."""

    def __init__(self, source: str, *, max_fps: float | None = None, speed: float = 1.0,
                 max_frames: int | None = None):
        self.source = source
        is_camera = source.isdigit()
        self.name = f"camera{source}" if is_camera else Path(source.split("?")[0]).name or "stream"
        self.cap = open_capture(int(source) if is_camera else source)  # RecordError before anything is created
        import cv2

        file_fps = 0.0 if is_camera or "://" in source else float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.period = 1.0 / (file_fps * speed) if file_fps > 0 and speed > 0 else 0.0  # pace a file like a camera
        self.min_interval = 1.0 / max_fps if max_fps else 0.0
        self.max_frames = max_frames
        self.stats = LiveStats()
        self._slot: tuple[int, float, np.ndarray] | None = None
        self._done = False
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._grab, name="harvest-live", daemon=True)

    def _grab(self) -> None:
        index, t0 = -1, time.monotonic()
        try:
            while not self._stop.is_set():
                ok, bgr = self.cap.read()
                if not ok or bgr is None:
                    break
                index += 1
                with self._cond:
                    if self._slot is not None:
                        self.stats.dropped += 1
                    self._slot = (index, time.time(), bgr)
                    self.stats.seen += 1
                    self._cond.notify_all()
                if self.period:
                    time.sleep(max(0.0, t0 + (index + 1) * self.period - time.monotonic()))
        finally:
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def frames(self) -> Iterator[SourceItem]:
        """Newest frames until the capture ends, ``max_frames`` were taken, or :meth:`close`."""
        self.stats.started = time.monotonic()
        self._thread.start()
        last = 0.0
        try:
            while self.max_frames is None or self.stats.taken < self.max_frames:
                if self.min_interval:
                    time.sleep(max(0.0, last + self.min_interval - time.monotonic()))
                with self._cond:
                    while self._slot is None and not self._done:
                        self._cond.wait(timeout=0.5)
                    if self._slot is None:
                        return
                    index, when, bgr = self._slot
                    self._slot = None
                    self.stats.taken += 1
                last = time.monotonic()
                rgb = bgr[..., ::-1]  # a view: the detector gets the camera's BGR back without a copy
                data = encode_jpeg(rgb)
                yield SourceItem(name=f"{self.name}#live={index:06d}", taken_at=utc_iso(when),
                                 image=DecodedImage(data=data, sha256=sha256_bytes(data), ext=".jpg", rgb=rgb))
        finally:
            self.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        with self._cond:
            if self._slot is not None:  # a frame nobody will take
                self.stats.dropped += 1
                self._slot = None
        self.stats.ended = self.stats.ended or time.monotonic()
        self.cap.release()
