"""The image checks, with Ultralytics imported (it patches Pillow's Image.open)."""

from __future__ import annotations

import pytest

from harvest.detect import import_ultralytics
from harvest.media import MediaError, crop_jpeg, decode_image, inside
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
