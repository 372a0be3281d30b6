"""A frame whose camera wrote it sideways (EXIF Orientation 6, as phones and some gimbals do) is shown
upright, with its boxes where the model saw them, everywhere an original is drawn: the review
editor, the notebook, the demo drawing. The original on disk stays the bytes the camera wrote."""

from __future__ import annotations

import base64
import io
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harvest.classes import load_taxonomy
from harvest.detect import YoloDetector
from harvest.media import open_upright
from harvest.record import Recorder, RecordOptions, iter_source
from harvest.store import MissionStore

ROOT = Path(__file__).resolve().parent.parent
ORIENTATION = 0x0112


@pytest.fixture(scope="module")
def rotated(realdata, demo_model, tmp_path_factory):
    """A real SeaDronesSee frame stored landscape-sideways with Orientation 6 (view: turn 90° clockwise),
    recorded with the real demo model; returns (upright pixels, store, the frame)."""
    root = tmp_path_factory.mktemp("upright")
    source = sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))[0]
    with Image.open(source) as im:
        upright = np.asarray(im.convert("RGB").resize((960, 540)))
    sideways = Image.fromarray(np.ascontiguousarray(np.rot90(upright, k=1)))  # 540 wide, 960 high
    exif = sideways.getexif()
    exif[ORIENTATION] = 6
    (root / "frames").mkdir()
    sideways.save(root / "frames" / "portrait.jpg", quality=95, exif=exif)
    store = MissionStore.create(root / "ws" / "missions" / "m1")
    Recorder(store, YoloDetector(demo_model, conf=0.01, imgsz=320), load_taxonomy(),
             RecordOptions(conf=0.01)).run(iter_source(str(root / "frames")))
    frame = store.view().frames()[0]
    return upright, store, frame


def _close(shown: Image.Image, upright: np.ndarray) -> bool:
    """The same picture (up to JPEG and scaling): mean absolute difference under 8 grey levels."""
    h, w = upright.shape[:2]
    got = np.asarray(shown.convert("RGB").resize((w, h)), dtype=np.int16)
    return float(np.abs(got - upright.astype(np.int16)).mean()) < 8


def test_the_frame_is_recorded_upright_and_its_original_kept_as_written(rotated):
    upright, store, frame = rotated
    assert (frame.width, frame.height) == (960, 540)
    with Image.open(store.root / frame.original) as raw:
        assert raw.size == (540, 960) and raw.getexif()[ORIENTATION] == 6  # the camera's bytes
    assert _close(open_upright(store.root / frame.original), upright)
    assert store.view().detections(frame.frame_id, kind="merged")  # boxes to draw on it


def test_the_review_editor_shows_it_upright(rotated):
    upright, store, frame = rotated
    sys.path.insert(0, str(ROOT / "app"))
    from editor import frame_data_url

    url = getattr(frame_data_url, "__wrapped__", frame_data_url)(str(store.root / frame.original))
    shown = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
    assert shown.size[0] / shown.size[1] == pytest.approx(frame.width / frame.height, rel=1e-2)
    assert _close(shown, upright)


def test_the_notebook_shows_it_upright_with_its_boxes_in_frame_pixels(rotated):
    from harvest.notebook import review

    upright, store, frame = rotated
    widget = review("m1", workspace=store.root.parent.parent)
    shown = Image.open(io.BytesIO(base64.b64decode(widget.bbox.image.split(",", 1)[1])))
    assert shown.size[0] / shown.size[1] == pytest.approx(frame.width / frame.height, rel=1e-2)
    s = widget._scale
    assert all(b["x"] + b["width"] <= frame.width * s + 1 and b["y"] + b["height"] <= frame.height * s + 1
               for b in widget.bbox.bboxes)


def test_the_demo_drawing_is_upright(rotated, tmp_path):
    from harvest.demo import draw_recorded_frame

    upright, store, frame = rotated
    with Image.open(draw_recorded_frame(store, tmp_path / "drawn.png")) as drawn:
        assert drawn.size == (frame.width, frame.height)
        assert _close(drawn, upright)  # thin box outlines aside, the picture itself
