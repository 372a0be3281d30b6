"""The image checks, with Ultralytics imported (it patches Pillow's Image.open)."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.media import MediaError, crop_jpeg, decode_image, inside
from harvest.onboard.detect import import_ultralytics
from tests.helpers import decompression_bomb, jpeg_bytes


@pytest.fixture(autouse=True, scope="module")
def _ultralytics_loaded():
    import_ultralytics()


@pytest.mark.parametrize(
    ("data", "words"),
    [(b"", "empty file"), (b"hello, not an image\n", "not an image"), (b"\xff\xd8\xff\xe0" + b"\x00" * 20, "")],
)
def test_bad_bytes_are_media_errors_naming_the_file(data, words):
    with pytest.raises(MediaError, match=f"frame.jpg: .*{words}"):
        decode_image(data, "frame.jpg")


def test_truncated_jpeg_is_refused_even_though_ultralytics_allows_truncated_images():
    from PIL import ImageFile

    data = jpeg_bytes(1)
    ImageFile.LOAD_TRUNCATED_IMAGES = True  # what a library may switch on globally
    try:
        with pytest.raises(MediaError, match="truncated"):
            decode_image(data[: len(data) * 2 // 3], "cut.jpg")
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES = False
    ok = decode_image(data, "fine.jpg")
    assert (ok.width, ok.height, ok.ext) == (160, 120, ".jpg")


def test_decompression_bomb_is_refused_before_decoding(tmp_path):
    bomb = decompression_bomb(tmp_path / "bomb.png").read_bytes()
    assert len(bomb) < 200_000
    with pytest.raises(MediaError, match="megapixels, over the 120 MP limit"):
        decode_image(bomb, "bomb.png")


def test_crops_are_clipped_to_the_frame_and_paths_stay_inside(tmp_path):
    img = decode_image(jpeg_bytes(2), "x.jpg").rgb
    crop = decode_image(crop_jpeg(img, (-10, -10, 50, 40)), "crop.jpg")
    assert (crop.width, crop.height) == (50, 40)
    edge = decode_image(crop_jpeg(img, (159.5, 119.5, 170, 130)), "edge.jpg")  # a box on the last pixel
    assert (edge.width, edge.height) == (1, 1)
    assert inside(tmp_path, "originals/a.jpg") == (tmp_path / "originals" / "a.jpg").resolve()
    for bad in ("../x.jpg", "/etc/passwd", "originals/../../x"):
        with pytest.raises(MediaError, match="leaves its folder"):
            inside(tmp_path, bad)


def test_jpeg_frames_decode_exactly_as_pillow_does_and_hand_the_model_bgr_without_a_copy(realdata):
    """The fast path (OpenCV) gives Pillow's pixels bit for bit, on real drone and fixed-wing frames,
    and the detector's flip to BGR is the decoder's own array, not a per-frame copy."""
    import io

    from PIL import Image

    images = sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))
    for path in [images[0], images[60], images[-1]]:
        data = path.read_bytes()
        decoded = decode_image(data, path.name)
        expected = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
        assert decoded.rgb.shape == expected.shape and (decoded.width, decoded.height) == Image.open(path).size
        assert np.array_equal(decoded.rgb, expected), path.name
        bgr = np.ascontiguousarray(decoded.rgb[..., ::-1])  # what YoloDetector.predict hands Ultralytics
        assert np.shares_memory(bgr, decoded.rgb), "the flip to BGR copied the frame"


def test_rotated_grey_and_trailing_bytes_jpegs_decode_upright_in_rgb():
    """What the fast path leaves to Pillow (an EXIF-rotated frame) and what it takes with care (a grey
    JPEG, bytes after the end marker) all come out upright, three-channel and equal to Pillow's."""
    import io

    from PIL import Image

    pixels = np.zeros((20, 40, 3), np.uint8)
    pixels[:, :10] = 255  # a white left edge, to see the rotation
    buf = io.BytesIO()
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to view
    Image.fromarray(pixels).save(buf, format="JPEG", quality=95, exif=exif)
    rotated = decode_image(buf.getvalue(), "rotated.jpg").rgb
    assert rotated.shape == (40, 20, 3)
    assert rotated[:8].mean() > 200 and rotated[-8:].mean() < 50  # the white edge is now on top
    grey = io.BytesIO()
    Image.fromarray(pixels[..., 0]).save(grey, format="JPEG", quality=95)
    g = decode_image(grey.getvalue(), "grey.jpg").rgb
    assert g.shape == (20, 40, 3) and np.array_equal(g[..., 0], g[..., 2])
    assert np.array_equal(g, np.asarray(Image.open(io.BytesIO(grey.getvalue())).convert("RGB")))
    padded = decode_image(grey.getvalue() + b"trailer", "padded.jpg").rgb  # left to Pillow, which reads it
    assert np.array_equal(padded, g)


def test_frames_are_encoded_to_the_bytes_pillow_gives_so_a_video_recorded_before_resumes(realdata):
    """A video frame's id is the sha256 of its JPEG; the encoder must give Pillow's bytes exactly."""
    import io

    from PIL import Image

    from harvest.media import VIDEO_FRAME_QUALITY, encode_jpeg

    for path in sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))[::40]:
        rgb = decode_image(path.read_bytes(), path.name).rgb
        pillow = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(rgb)).save(pillow, format="JPEG", quality=VIDEO_FRAME_QUALITY)
        assert encode_jpeg(rgb) == pillow.getvalue(), path.name
        crop = rgb[100:180, 300:420]
        small = io.BytesIO()
        Image.fromarray(np.ascontiguousarray(crop)).save(small, format="JPEG", quality=90)
        assert encode_jpeg(crop, 90) == small.getvalue()


def test_a_jpeg_cut_and_closed_with_its_end_marker_decodes_as_pillow_decodes_it():
    """The fast path takes only data ending in the end-of-image marker; a file cut short and closed
    with it is what both decoders take alike (Pillow too, strictly), grey where the data stopped."""
    import io

    from PIL import Image

    data = jpeg_bytes(1)
    cut = data[: len(data) * 2 // 3] + b"\xff\xd9"
    pillow = Image.open(io.BytesIO(cut))
    pillow.load()
    assert np.array_equal(decode_image(cut, "cut.jpg").rgb, np.asarray(pillow.convert("RGB")))


def test_two_threads_decoding_keep_pillow_strict_and_leave_its_switch_as_found():
    """The recorder decodes two frames at once; one thread must not switch Pillow back to tolerant
    while the other loads a truncated frame, and the caller's setting comes back afterwards."""
    from concurrent.futures import ThreadPoolExecutor

    from PIL import ImageFile

    good, bad = jpeg_bytes(2), jpeg_bytes(3)[:-200]
    ImageFile.LOAD_TRUNCATED_IMAGES = True  # what Ultralytics does

    def decode(k: int) -> str:
        try:
            decode_image(bad if k % 2 else good + b"pad", f"f{k}.jpg")  # "pad": both take the Pillow path
            return "ok"
        except MediaError:
            return "refused"

    try:
        with ThreadPoolExecutor(2) as pool:
            results = list(pool.map(decode, range(200)))
        assert results == ["ok", "refused"] * 100
        assert ImageFile.LOAD_TRUNCATED_IMAGES is True
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES = False


def test_encoding_gives_pillows_bytes_for_colour_and_grey_arrays():
    """The same check as on the real frames, on a generated scene (runs without the shared data), and
    a grey or four-channel array goes to Pillow, which handles it."""
    import io

    from PIL import Image

    from harvest.media import encode_jpeg

    rgb = decode_image(jpeg_bytes(4, size=(320, 240)), "scene.jpg").rgb
    pillow = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb)).save(pillow, format="JPEG", quality=95)
    assert encode_jpeg(rgb) == pillow.getvalue()
    grey = np.ascontiguousarray(rgb[..., 0])
    assert decode_image(encode_jpeg(grey), "grey.jpg").rgb.shape == (240, 320, 3)
