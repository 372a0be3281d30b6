"""What ``harvest record`` reads: an image folder, a glob, a video file or a camera, as frames.

Each frame is a :class:`SourceItem` (a file's bytes, or a decoded video / camera frame with its
time); an input that cannot be used is a :class:`SourceProblem` with its reason, and iteration goes on.
"""

from __future__ import annotations

import glob
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from harvest.clock import utc_iso
from harvest.media import (
    IMAGE_EXTENSIONS,
    VIDEO_EXTENSIONS,
    DecodedImage,
    MediaError,
    encode_jpeg,
    iter_video,
    sha256_bytes,
)

STREAM = re.compile(r"^(rtsp|rtsps|rtmp|udp|tcp|http|https)://", re.IGNORECASE)
"""A stream URL OpenCV opens (an RTSP camera, a UDP or HTTP video feed)."""


class RecordError(RuntimeError):
    """The run cannot go on (no usable source, another recorder on the mission, --strict)."""


@dataclass(frozen=True)
class SourceItem:
    """One frame to record: a file's bytes, or a video/camera frame already decoded."""

    name: str
    data: bytes | None = None
    image: DecodedImage | None = None
    taken_at: str | None = None
    file_time: float | None = None  # the file's modification time: the last resort for a frame time
    video_s: float | None = None  # a video file's frame: seconds into it (what a DJI .SRT beside it is timed by)


@dataclass(frozen=True)
class SourceProblem:
    name: str
    reason: str


def describe_source(source: str) -> tuple[str, int | None]:
    """What kind of source this is ('camera', 'stream', 'folder', 'glob', 'video', 'image') and, if
    known, its size."""
    if source.isdigit():
        return "camera", None
    if STREAM.match(source):
        return "stream", None
    path = Path(source)
    if path.is_dir():
        return "folder", len(_folder_images(path))
    if any(ch in source for ch in "*?["):
        return "glob", len(sorted(glob.glob(source, recursive=True)))
    if path.suffix.lower() in VIDEO_EXTENSIONS:
        return "video", None
    if path.is_file():
        return "image", 1
    raise RecordError(f"{source}: no such file, folder, glob match or camera")


def _folder_images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)


def iter_source(source: str, every: int = 1, max_frames: int | None = None,
                start: float | None = None) -> Iterator[SourceItem | SourceProblem]:
    """Frames of an image folder, a glob, a video file (every ``every``-th frame) or a camera index.

    ``start``: UTC seconds of a video's first frame, so its frames get times (to join telemetry)."""
    kind, _ = describe_source(source)
    if kind in ("camera", "video", "stream"):
        video = int(source) if kind == "camera" else source
        stem = f"camera{source}" if kind == "camera" else Path(source).name
        try:
            for vf in iter_video(video, every=every, max_frames=max_frames):
                data = encode_jpeg(vf.rgb)
                taken = utc_iso() if kind == "camera" else (utc_iso(start + vf.seconds) if start is not None else None)
                yield SourceItem(
                    name=f"{stem}#frame={vf.index:06d}",
                    image=DecodedImage(data=data, sha256=sha256_bytes(data), ext=".jpg", rgb=vf.rgb),
                    taken_at=taken, video_s=vf.seconds if kind == "video" else None,
                )
        except MediaError as exc:
            yield SourceProblem(str(source), str(exc).removeprefix(f"{source}: "))
        return
    if kind == "folder":
        paths = _folder_images(Path(source))
    elif kind == "glob":
        paths = [Path(p) for p in sorted(glob.glob(source, recursive=True)) if Path(p).is_file()]
    else:
        paths = [Path(source)]
    for n, path in enumerate(paths):
        if max_frames is not None and n >= max_frames:
            break
        try:
            data = path.read_bytes()
            mtime = path.stat().st_mtime
        except OSError as exc:
            yield SourceProblem(str(path), f"cannot read ({exc.strerror or exc})")
            continue
        yield SourceItem(name=str(path), data=data, file_time=mtime)


def open_capture(source: str | int, params: list[int] | None = None):
    """An opened cv2.VideoCapture of a camera index, a stream URL or a video file; RecordError naming
    the source when it cannot be opened. OpenCV's own warnings about it are kept quiet. ``params``:
    FFmpeg capture properties (``CAP_PROP_OPEN_TIMEOUT_MSEC``, ``CAP_PROP_READ_TIMEOUT_MSEC``...)."""
    import os

    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    # FFmpeg's own log too (read once, at its first use): joining a stream between two key frames logs
    # "Invalid frame dimensions 0x0" a few times. OPENCV_FFMPEG_LOGLEVEL=16 shows its errors again.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    import cv2

    with _quiet_opencv(cv2):
        cap = cv2.VideoCapture(source, cv2.CAP_FFMPEG, params) if params else cv2.VideoCapture(source)
        if not cap.isOpened():
            cap.release()
            what = f"camera {source}" if isinstance(source, int) else str(source)
            raise RecordError(f"{what}: cannot be opened (no such device or stream, or no access to it)")
    return cap


def check_camera(source: str) -> None:
    """A camera index that cannot be opened is an error naming it, before anything is created."""
    if describe_source(source)[0] == "camera":
        open_capture(int(source)).release()


def quiet_opencv_warnings(cv2) -> None:
    """OpenCV's log at errors only, from now on (what OPENCV_LOG_LEVEL=ERROR, set before its import,
    does): its FFmpeg warnings name no file and say nothing a recording does not say better."""
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is not None and logging.getLogLevel() > logging.LOG_LEVEL_ERROR:
        logging.setLogLevel(logging.LOG_LEVEL_ERROR)


class _quiet_opencv:
    def __init__(self, cv2):
        self.logging = getattr(getattr(cv2, "utils", None), "logging", None)

    def __enter__(self):
        if self.logging is not None:
            self.level = self.logging.getLogLevel()
            self.logging.setLogLevel(self.logging.LOG_LEVEL_SILENT)

    def __exit__(self, *exc):
        if self.logging is not None:
            self.logging.setLogLevel(self.level)
