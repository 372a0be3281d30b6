"""The only image and video reader: decode, verify, hash, crop, and keep paths inside their folder.

Everything a camera, a disk or a stranger hands us is checked here before it reaches the model or
the log: empty files, text files named .jpg, truncated JPEGs, decompression bombs, videos OpenCV
cannot open. Each problem is a :class:`MediaError` whose message names the file and the problem.
Originals are kept as the bytes received (never re-encoded); their sha256 is the frame id.

Importing this module silences Pillow's DecompressionBombWarning process-wide: ``MAX_PIXELS`` is the
policy here, and a per-call ``warnings.catch_warnings`` is not thread-safe with two decode threads.
"""

from __future__ import annotations

import hashlib
import io
import os
import sys
import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
from PIL import ExifTags, Image, ImageFile, ImageOps, UnidentifiedImageError

IMAGE_EXTENSIONS = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
VIDEO_EXTENSIONS = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv", ".ts"}
MAX_PIXELS = 120_000_000
"""Larger images are refused as likely decompression bombs (a 48 MP drone camera is well below)."""
FORMAT_EXT = {"JPEG": ".jpg", "PNG": ".png", "BMP": ".bmp", "TIFF": ".tif", "WEBP": ".webp", "MPO": ".jpg"}
VIDEO_FRAME_QUALITY = 95


class MediaError(ValueError):
    """An input cannot be used; the message names it and says what is wrong."""


@dataclass(frozen=True)
class DecodedImage:
    data: bytes  # the original bytes, as received
    sha256: str
    ext: str  # the extension its format calls for: .jpg, .png, ...
    rgb: np.ndarray  # (h, w, 3) uint8, EXIF orientation applied; may be a view of BGR pixels (not contiguous)
    taken_at: str | None = None  # EXIF DateTimeOriginal, ISO 8601, when present
    gps: dict | None = None  # EXIF GPS position, when present
    size: tuple[int, int] | None = None  # the frame's (width, height) when ``rgb`` was decoded reduced
    reduced_by: int = 1  # the decode's scale: 1 (whole), 2, 4 or 8 (a side of ceil(side / factor) px)

    @property
    def width(self) -> int:
        """The frame's width: the original's, also when ``rgb`` is a reduced decode."""
        return int(self.size[0]) if self.size else int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.size[1]) if self.size else int(self.rgb.shape[0])

    @property
    def reduced(self) -> bool:
        return self.reduced_by > 1

    def to_frame(self, boxes: np.ndarray) -> np.ndarray:
        """Boxes (xyxy) in ``rgb``'s pixels as the frame's pixels: a reduced decode's pixel i covers the
        frame's i*f to (i+1)*f (libjpeg's scaled IDCT), so a box scales by f, clipped to the frame."""
        if not self.reduced:
            return boxes
        out = np.asarray(boxes, dtype=float) * self.reduced_by
        return np.minimum(out, np.array([self.width, self.height, self.width, self.height], dtype=float))


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_PILLOW_LOCK = threading.Lock()
warnings.filterwarnings("ignore", category=Image.DecompressionBombWarning)  # MAX_PIXELS is the policy here


@contextmanager
def _strict_pillow():
    """Refuse truncated images even if a library (Ultralytics does) switched Pillow to tolerate them.

    The switch is one global of Pillow's, and the recorder decodes two frames at once: the lock keeps
    one thread from restoring it while another is still loading pixels under it."""
    with _PILLOW_LOCK:
        saved = ImageFile.LOAD_TRUNCATED_IMAGES
        ImageFile.LOAD_TRUNCATED_IMAGES = False
        try:
            yield
        finally:
            ImageFile.LOAD_TRUNCATED_IMAGES = saved


@cache
def _cv2():
    """OpenCV, or None: it comes with the detector (the ``yolo`` extra); without it Pillow does all."""
    try:
        import cv2
    except ImportError:
        return None
    return cv2


def _pil_open(fp):
    """Pillow's own ``Image.open``: Ultralytics replaces it with one that tries to install a HEIF
    plugin from the network when a file is not an image, which offline turns into an ImportError."""
    opener = Image.open
    if getattr(opener, "__module__", Image.__name__) != Image.__name__:
        opener = getattr(sys.modules.get("ultralytics.utils.patches"), "_image_open", opener)
    return opener(fp)


REDUCTIONS = (8, 4, 2)
"""The scales libjpeg decodes a JPEG at directly (its DCT scaling; OpenCV's IMREAD_REDUCED_COLOR_*)."""


def reduction(width: int, height: int, at_least: int | None) -> int:
    """The largest of REDUCTIONS that keeps the frame's long side at least ``at_least`` px; 1: none."""
    if not at_least:
        return 1
    side = max(width, height)
    return next((f for f in REDUCTIONS if -(-side // f) >= at_least), 1)


def decode_image(data: bytes, name: str, sha256: str | None = None, at_least: int | None = None) -> DecodedImage:
    """Decode and verify image bytes; MediaError naming ``name`` when they are not a usable image.
    ``sha256``: the bytes' hash when the caller has it already (the recorder hashes before decoding).

    ``at_least``: the pixels may come reduced (by 2, 4 or 8) as long as the long side keeps this
    many; only a complete upright 8-bit JPEG is (libjpeg scales it while decoding, which costs a
    fraction of a whole decode); anything else comes whole. ``width``/``height`` stay the frame's
    and ``to_frame`` scales boxes found on the reduced pixels back to them."""
    if not data:
        raise MediaError(f"{name}: empty file (0 bytes)")
    try:
        with _pil_open(io.BytesIO(data)) as im:  # the header only: size, format, EXIF
            fmt = im.format or ""
            w, h = im.size
            if w * h > MAX_PIXELS:
                raise MediaError(
                    f"{name}: {w}x{h} is {w * h / 1e6:.0f} megapixels, over the {MAX_PIXELS / 1e6:.0f} MP "
                    "limit (a decompression bomb?)"
                )
            exif = im.getexif()
            taken_at = _exif_time(exif) if exif else None
            gps = _exif_gps(im, taken_at) if exif else None
            upright = exif.get(ExifTags.Base.Orientation, 1) in (0, 1)
            factor = reduction(w, h, at_least) if upright else 1
            rgb = _fast_jpeg(data, im, factor) if upright else None
            if rgb is None:
                with _strict_pillow():
                    im.load()
                    if not upright:
                        im = ImageOps.exif_transpose(im)
                    rgb = np.asarray(as_rgb(im, name))
    except MediaError:
        raise
    except UnidentifiedImageError:
        raise MediaError(f"{name}: not an image (unrecognised format, {len(data)} bytes)") from None
    except Image.DecompressionBombError as exc:
        raise MediaError(f"{name}: refused as a decompression bomb ({exc})") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise MediaError(f"{name}: truncated or corrupt image data ({exc})") from None
    if rgb.size == 0:
        raise MediaError(f"{name}: image has no pixels")
    ext = FORMAT_EXT.get(fmt, Path(name).suffix.lower() or ".img")
    reduced = factor > 1 and rgb.shape[:2] != (h, w)  # else Pillow decoded it whole
    return DecodedImage(data=data, sha256=sha256 or sha256_bytes(data), ext=ext, rgb=rgb, taken_at=taken_at, gps=gps,
                        size=(w, h) if reduced else None, reduced_by=factor if reduced else 1)


_REDUCED_FLAGS = {2: "IMREAD_REDUCED_COLOR_2", 4: "IMREAD_REDUCED_COLOR_4", 8: "IMREAD_REDUCED_COLOR_8"}


def _fast_jpeg(data: bytes, im: Image.Image, factor: int = 1) -> np.ndarray | None:
    """A complete, upright RGB or grey JPEG decoded by OpenCV, as an RGB view of its BGR pixels; None
    for anything else, which Pillow decodes (strictly) instead.

    Why: OpenCV's decoder is faster (on 60 SeaDronesSee frames, 6.6 ms a frame with the header and
    hash against Pillow's 10.6 ms, measured when it was added) with bit-identical pixels, and the model wants BGR: the view costs nothing, and the
    detector's flip back to BGR (``img[..., ::-1]``) is then the decoder's own contiguous array, not a
    6 MB copy per frame. Only data that ends in the JPEG end-of-image marker comes here: a file cut
    short (the usual truncation: a copy or a write that stopped) lacks it, and Pillow refuses it
    where OpenCV would fill the rest with grey. Data cut and then closed with the marker is taken by
    both decoders alike (tests/test_media.py).
    """
    cv2 = _cv2()
    if cv2 is None or im.format != "JPEG" or im.mode not in ("RGB", "L"):
        return None
    if not data.rstrip(b"\0\r\n ").endswith(b"\xff\xd9"):
        return None
    mode = getattr(cv2, _REDUCED_FLAGS[factor]) if factor > 1 else cv2.IMREAD_COLOR
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), mode | cv2.IMREAD_IGNORE_ORIENTATION)
    w, h = im.size
    if bgr is None or bgr.shape[:2] != (-(-h // factor), -(-w // factor)):
        return None
    return bgr[..., ::-1]


def _exif_gps(im: Image.Image, taken_at: str | None) -> dict | None:
    from harvest.telemetry import TelemetryError, exif_position, parse_time

    try:
        pos = exif_position(im)
    except (ValueError, TypeError, ZeroDivisionError):
        return None  # malformed GPS tags: no position rather than no frame
    if pos is not None and taken_at:
        with suppress(TelemetryError):
            pos["time"] = parse_time(taken_at)
    return pos


def read_image(path: Path) -> DecodedImage:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MediaError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return decode_image(data, str(path))


def open_upright(path: Path | str, reduced_by: int = 1) -> Image.Image:
    """A stored original as an RGB image in the pixels its boxes are in: EXIF orientation applied;
    ``reduced_by`` (2, 4 or 8): a JPEG decoded at that scale by libjpeg (a quick small picture), any
    other format whole.

    Why: originals keep the bytes the camera wrote, EXIF included, while the recorder, ingest and
    the model all work in upright pixels (a phone's portrait frame, Orientation 6, is stored
    landscape). Whatever shows an original with its boxes (the review editor, the notebook, the
    demo drawing, tiled export) opens it here, or a rotated frame's boxes land sideways."""
    with _pil_open(path) as im:
        if reduced_by > 1:
            im.draft("RGB", (max(1, im.width // reduced_by), max(1, im.height // reduced_by)))
        return as_rgb(ImageOps.exif_transpose(im), str(path))  # a new image: exif_transpose copies


GREY16_MODES = frozenset({"I;16", "I;16L", "I;16B", "I;16N", "I"})
"""Pillow's modes for 16-bit grey (thermal and other radiometric cameras write these as PNG or TIFF);
``I`` is 32-bit, which older Pillows use for 16-bit PNGs: taken only while its values fit 16 bits."""


def as_rgb(im: Image.Image, name: str) -> Image.Image:
    """8-bit RGB of any image, 16-bit grey as OpenCV reads it: the high byte (value / 256).

    Why: Pillow's own conversion clips 16-bit grey at 255, so a thermal frame turned white for the
    model, the crops and the review, while Ultralytics' trainer (which reads through OpenCV) sees
    value / 256 in the very file that `harvest export` copies. One rule for both keeps what the
    model recorded on and what it trains on the same pixels. 32-bit images (float, or integers past
    16 bits) are refused: OpenCV, and so the trainer, cannot read them."""
    if im.mode in GREY16_MODES:
        values = np.asarray(im).astype(np.int64)
        if values.size and (values.min() < 0 or values.max() > 0xFFFF):
            raise MediaError(f"{name}: 32-bit integer pixels (up to {values.max()}); save the frame as 8- or 16-bit "
                             "(the trainer reads images through OpenCV, which cannot read these)")
        return Image.fromarray((values >> 8).astype(np.uint8), "L").convert("RGB")
    if im.mode == "F":
        raise MediaError(f"{name}: 32-bit floating-point pixels; save the frame as 8- or 16-bit (the trainer "
                         "reads images through OpenCV, which cannot read these)")
    return im if im.mode == "RGB" else im.convert("RGB")


def _exif_time(exif: Image.Exif) -> str | None:
    try:
        value = exif.get_ifd(ExifTags.IFD.Exif).get(ExifTags.Base.DateTimeOriginal) or exif.get(
            ExifTags.Base.DateTime
        )
    except Exception:  # EXIF in the wild is often malformed; a frame time is optional
        return None
    if not value or not isinstance(value, str):
        return None
    try:
        date, time = value.strip().split(" ")
        return f"{date.replace(':', '-')}T{time}"
    except ValueError:
        return None


def encode_jpeg(rgb: np.ndarray, quality: int = VIDEO_FRAME_QUALITY) -> bytes:
    """JPEG bytes of an RGB array (video and camera frames have no original file of their own; crops).

    OpenCV encodes: the same bytes as Pillow at the same quality (both are libjpeg-turbo with its
    default tables and 4:2:0; tests/test_media.py checks it on real frames, so a video recorded
    before resumes without new frame ids), in less than half the time on a full-HD frame, from
    the camera's or the decoder's own BGR pixels when ``rgb`` is a view of them.
    """
    cv2 = _cv2()
    if cv2 is not None and rgb.ndim == 3 and rgb.shape[2] == 3:
        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if ok:
            return buf.tobytes()
    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(out, format="JPEG", quality=quality)
    return out.getvalue()


CROP_JPEG_QUALITY = 90


def crop_jpeg(rgb: np.ndarray, box, quality: int = CROP_JPEG_QUALITY, min_side: int = 1) -> bytes:
    """JPEG of ``box`` (pixel xyxy) cut from ``rgb``, clipped to the frame."""
    h, w = rgb.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box)
    x1, y1 = int(np.clip(np.floor(x1), 0, w - 1)), int(np.clip(np.floor(y1), 0, h - 1))
    x2, y2 = int(np.clip(np.ceil(x2), x1 + min_side, w)), int(np.clip(np.ceil(y2), y1 + min_side, h))
    return encode_jpeg(rgb[y1:y2, x1:x2], quality)


def inside(root: Path, relative: str | Path) -> Path:
    """``root / relative``, refusing absolute paths and any that lead out of ``root``."""
    rel = Path(relative)
    if rel.is_absolute() or ".." in rel.parts:
        raise MediaError(f"{relative}: path leaves its folder {root}")
    target = (root / rel).resolve()
    if not target.is_relative_to(root.resolve()):
        raise MediaError(f"{relative}: path leaves its folder {root}")
    return target


def link_out_of(root: Path, path: Path) -> Path | None:
    """Where ``path`` really is, when a symbolic link (its own, or a folder's on the way) takes it out
    of ``root``; None when it stays inside, a link within the folder included. An import reads only
    what lies in the folder it was given: a link named frame.jpg to /etc/passwd, or to someone's
    photo elsewhere, is not read."""
    real = Path(os.path.realpath(path))
    return None if real.is_relative_to(os.path.realpath(root)) else real


@dataclass(frozen=True)
class VideoFrame:
    index: int
    seconds: float
    rgb: np.ndarray


def iter_video(source: str | int, every: int = 1, max_frames: int | None = None) -> Iterator[VideoFrame]:
    """Every ``every``-th frame of a video file or camera index; MediaError if it cannot be opened."""
    import cv2

    name = f"camera {source}" if isinstance(source, int) else str(source)
    cap = cv2.VideoCapture(source)
    try:
        if not cap.isOpened():
            raise MediaError(f"{name}: cannot open video (not a video, or no decoder for it)")
        fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
        index, produced = -1, 0
        while max_frames is None or produced < max_frames:
            ok = cap.grab()
            if not ok:
                break
            index += 1
            if index % max(1, every):
                continue
            ok, bgr = cap.retrieve()
            if not ok or bgr is None:
                break
            msec = cap.get(cv2.CAP_PROP_POS_MSEC)
            seconds = msec / 1000.0 if msec and msec > 0 else (index / fps if fps > 0 else float(index))
            produced += 1
            yield VideoFrame(index=index, seconds=seconds, rgb=bgr[..., ::-1])  # a view of the BGR (no copy)
        if produced == 0 and index < 0:
            raise MediaError(f"{name}: no frame could be decoded")
    finally:
        cap.release()
