"""Live capture that never falls behind: only the newest frame is kept when the model is slower than
the camera.

A grabber thread reads the capture (a camera index, a stream URL, or a video file played at its own
frame rate times ``speed``, which is how the tests stand in for a camera) as fast as it delivers,
and keeps one frame in a single slot. The recorder takes the newest frame when it is ready for one;
every frame that was overwritten before it was taken is counted as dropped. Memory holds one frame
however slow the model is, and ``max_fps`` caps the work done.

A file ends the recording at its end. A camera or a stream never ends it: a link that goes quiet
(the sender stopped, the radio dropped) may come back, so after ``stall_s`` seconds without a frame
``on_notice`` is told (the CLI prints it) and the grabber opens the capture again, and again, until
frames come or the recording is stopped (Ctrl-C, SIGTERM, ``max_frames``). A stream's reads give up
after half of ``stall_s`` (OpenCV's FFmpeg timeout; 30 s by default), so a stop never waits long on one.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harvest.clock import utc_iso
from harvest.media import DecodedImage, encode_jpeg, sha256_bytes
from harvest.onboard.sources import RecordError, SourceItem, open_capture, quiet_opencv_warnings

STALL_S = 5.0
"""Seconds without a frame from a camera or a stream before the recorder says so (``--stall-warning``)."""
REPEAT_S = 60.0
"""While the link stays quiet, it is said again this often."""


@dataclass
class LiveStats:
    seen: int = 0  # frames the capture delivered
    taken: int = 0  # frames handed to the recorder
    dropped: int = 0  # frames replaced by a newer one before anyone took them
    started: float = 0.0
    ended: float = 0.0
    stalls: int = 0  # times the camera or stream went quiet for stall_s or longer
    longest_stall_s: float = 0.0

    @property
    def effective_fps(self) -> float:
        span = (self.ended or time.monotonic()) - self.started
        return self.taken / span if span > 0 else 0.0

    def line(self) -> str:
        stalls = (f", {self.stalls} stall{'s' if self.stalls > 1 else ''} without frames (longest "
                  f"{self.longest_stall_s:.0f} s)") if self.stalls else ""
        return (f"live: {self.seen} frames seen, {self.taken} taken, {self.dropped} dropped, "
                f"{self.effective_fps:.1f} frames/s recorded{stalls}")


class LiveSource:
    """The newest frame of a capture, one at a time (see the module docstring)."""

    def __init__(self, source: str, *, max_fps: float | None = None, speed: float = 1.0,
                 max_frames: int | None = None, stall_s: float = STALL_S,
                 on_notice: Callable[[str], None] | None = None):
        self.source = source
        is_camera = source.isdigit()
        self.name = f"camera{source}" if is_camera else Path(source.split("?")[0]).name or "stream"
        self.ends = not is_camera and Path(source).is_file()  # a file ends; a camera or stream may come back
        self.stall_s = stall_s
        self.on_notice = on_notice or (lambda message: None)
        # a stream's reads (and reopenings) give up soon, so the grabber sees a stop soon
        self._timeouts = "://" in source
        self.cap = self._open(first=True)  # RecordError before anything is created
        import cv2

        if self._timeouts:  # OpenCV warns of each read that gives up: the notices say it once, plainly
            quiet_opencv_warnings(cv2)

        file_fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0) if self.ends else 0.0
        self.period = 1.0 / (file_fps * speed) if file_fps > 0 and speed > 0 else 0.0  # pace a file like a camera
        self.min_interval = 1.0 / max_fps if max_fps else 0.0
        self.max_frames = max_frames
        self.stats = LiveStats()
        self._slot: tuple[int, float, np.ndarray] | None = None
        self._last_frame = 0.0  # monotonic time the capture last delivered a frame
        self._back_after = 0.0  # the silence the latest frame ended, when it was stall_s or longer
        self._done = False
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._grab, name="harvest-live", daemon=True)

    def _open(self, first: bool = False):
        source = int(self.source) if self.source.isdigit() else self.source
        if not self._timeouts:
            return open_capture(source)
        import cv2

        # a read gives up at half the silence that is said: FFmpeg then hands over the frames its decoder
        # still held, which belong before the silence, not to a link that came back
        ms = int(max(self.stall_s / 2, 0.5) * 1000)
        return open_capture(source, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 30_000 if first else ms,  # first: OpenCV's own
                                     cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms])

    def _reopen(self) -> None:
        """Open the camera or stream again until it answers or the recording stops."""
        self.cap.release()
        while not self._stop.is_set():
            try:
                self.cap = self._open()
                return
            except RecordError:
                self._stop.wait(min(1.0, self.stall_s))

    def _grab(self) -> None:
        index, t0 = -1, time.monotonic()
        try:
            while not self._stop.is_set():
                ok, bgr = self.cap.read()
                if not ok or bgr is None:
                    if self.ends:
                        break
                    self._reopen()  # a read that failed stays failed: the link is opened afresh
                    continue
                index += 1
                with self._cond:
                    if self._slot is not None:
                        self.stats.dropped += 1
                    self._slot = (index, time.time(), bgr)
                    self.stats.seen += 1
                    now = time.monotonic()
                    if now - self._last_frame >= self.stall_s:  # frames again after a silence
                        self._back_after = now - self._last_frame
                        self.stats.longest_stall_s = max(self.stats.longest_stall_s, self._back_after)
                    self._last_frame = now
                    self._cond.notify_all()
                if self.period:
                    time.sleep(max(0.0, t0 + (index + 1) * self.period - time.monotonic()))
        finally:
            self.cap.release()  # the grabber owns the capture: never released under a read in progress
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def frames(self) -> Iterator[SourceItem]:
        """Newest frames until a file ends, ``max_frames`` were taken, or :meth:`close`."""
        self.stats.started = self._last_frame = time.monotonic()
        self._thread.start()
        last = 0.0
        try:
            while self.max_frames is None or self.stats.taken < self.max_frames:
                if self.min_interval:
                    time.sleep(max(0.0, last + self.min_interval - time.monotonic()))
                with self._cond:
                    said = 0.0  # how long the silence was when it was last said
                    while self._slot is None and not self._done and not self._stop.is_set():
                        self._cond.wait(timeout=0.5)
                        quiet = time.monotonic() - self._last_frame
                        if self._slot is None and quiet >= max(self.stall_s, said + REPEAT_S if said else 0.0):
                            self.stats.stalls += not said
                            said = quiet
                            self.on_notice(f"live: no frame from {self.source} for {quiet:.0f} s; still waiting, "
                                           "the link may come back (Ctrl-C stops the recording)")
                    if self._slot is None:
                        return
                    index, when, bgr = self._slot
                    self._slot = None
                    self.stats.taken += 1
                    back, self._back_after = self._back_after, 0.0
                if back:
                    self.on_notice(f"live: frames from {self.source} again, after {back:.0f} s without")
                last = time.monotonic()
                rgb = bgr[..., ::-1]  # a view: the detector gets the camera's BGR back without a copy
                data = encode_jpeg(rgb)
                yield SourceItem(name=f"{self.name}#live={index:06d}", taken_at=utc_iso(when),
                                 image=DecodedImage(data=data, sha256=sha256_bytes(data), ext=".jpg", rgb=rgb))
        finally:
            self.close()

    def stop(self) -> None:
        """From another thread: :meth:`frames` stops waiting and returns (the recording was stopped)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    def close(self) -> None:
        self.stop()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)  # a read gives up within stall_s; the grabber then releases
        with self._cond:
            if self._slot is not None:  # a frame nobody will take
                self.stats.dropped += 1
                self._slot = None
        self.stats.ended = self.stats.ended or time.monotonic()
        with self._cond:  # stopped during a silence: it counts as long as it lasted
            quiet = self.stats.ended - self._last_frame
            if self.stats.stalls and self._last_frame and quiet >= self.stall_s:
                self.stats.longest_stall_s = max(self.stats.longest_stall_s, quiet)
        if self._thread.ident is None:  # never started: the capture is not the grabber's yet
            self.cap.release()
