"""Frames as cameras write them, on real SeaDronesSee pixels.

* Sideways (EXIF Orientation 6, as phones and some gimbals write): shown upright, with its boxes where
  the model saw them, everywhere an original is drawn (the review editor, the notebook, the demo
  drawing). The original on disk stays the bytes the camera wrote.
* 16-bit grey (thermal and radiometric cameras): the model, the crops and the trainer see the same
  8-bit pixels (OpenCV's reading, value / 256), never Pillow's clipped white."""

from __future__ import annotations

import base64
import io
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harvest.classes import load_taxonomy
from harvest.media import open_upright
from harvest.onboard.detect import YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.review.crops import crop_jpeg_of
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
    from frame_media import frame_image

    url, why = frame_image(str(store.root / frame.original))
    assert why == ""
    shown = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
    assert shown.size[0] / shown.size[1] == pytest.approx(frame.width / frame.height, rel=1e-2)
    assert _close(shown, upright)


def test_the_notebook_shows_it_upright_with_its_boxes_in_frame_pixels(rotated):
    from harvest.notebook import review

    upright, store, frame = rotated
    widget = review("m1", workspace=store.root.parent.parent)
    shown = Image.open(io.BytesIO(base64.b64decode(widget.bbox.image.split(",", 1)[1])))
    assert shown.size[0] / shown.size[1] == pytest.approx(frame.width / frame.height, rel=1e-2)
    assert widget.bbox.bboxes and all(b["x"] + b["width"] <= shown.size[0] + 1 and b["y"] + b["height"] <= shown.size[1] + 1
                                      for b in widget.bbox.bboxes)  # the boxes lie on the picture shown


def test_the_demo_drawing_is_upright(rotated, tmp_path):
    from harvest.demo import draw_recorded_frame

    upright, store, frame = rotated
    with Image.open(draw_recorded_frame(store, tmp_path / "drawn.png")) as drawn:
        assert drawn.size == (frame.width, frame.height)
        assert _close(drawn, upright)  # thin box outlines aside, the picture itself


def _record(folder: Path, store_root: Path, model: Path) -> MissionStore:
    store = MissionStore.create(store_root)
    Recorder(store, YoloDetector(model, conf=0.01, imgsz=640), load_taxonomy(),
             RecordOptions(conf=0.01)).run(iter_source(str(folder)))
    return store


def test_a_16_bit_grey_frame_records_as_its_8_bit_self(realdata, tmp_path):
    import cv2

    source = sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))[1]
    with Image.open(source) as im:
        grey = np.asarray(im.convert("L").resize((960, 540)))
    deep = grey.astype(np.uint16) * 257  # the same picture at 16 bits: 0..255 → 0..65535
    for name, pixels in (("eight", grey), ("sixteen", deep)):
        (tmp_path / name).mkdir()
        Image.fromarray(pixels).save(tmp_path / name / "thermal.png")
    assert Image.open(tmp_path / "sixteen" / "thermal.png").mode.startswith("I")
    # what Ultralytics' trainer reads from the exported file (through OpenCV) is the 8-bit picture
    trainer_sees = cv2.imread(str(tmp_path / "sixteen" / "thermal.png"), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(trainer_sees[..., 0], grey)

    model = ROOT / "models" / "harvest-sds.pt"  # the bundled real-footage model: it sees these swimmers
    eight = _record(tmp_path / "eight", tmp_path / "ws8", model).view()
    sixteen_store = _record(tmp_path / "sixteen", tmp_path / "ws16", model)
    sixteen = sixteen_store.view()
    boxes8 = sorted(d.box for d in eight.detections(kind="raw"))
    boxes16 = sorted(d.box for d in sixteen.detections(kind="raw"))
    assert boxes8 and boxes16 == boxes8  # the model saw the same pixels
    frame = sixteen.frames()[0]
    np.testing.assert_array_equal(np.asarray(open_upright(sixteen_store.root / frame.original))[..., 0], grey)
    from harvest.dataset.export import signature  # export's near-duplicate grouping looks at the same picture

    np.testing.assert_allclose(signature(tmp_path / "sixteen" / "thermal.png"),
                               signature(tmp_path / "eight" / "thermal.png"), atol=1e-9)
    crop = crop_jpeg_of(sixteen_store, sixteen.detections(kind="merged")[0])  # cut on the ground, from the original
    assert np.asarray(Image.open(io.BytesIO(crop))).mean() < 250  # not Pillow's clipped white


def test_32_bit_frames_are_refused_by_name_and_the_rest_recorded(tmp_path):
    from tests.helpers import ClusterDetector, write_frames

    folder = tmp_path / "frames"
    write_frames(folder, 1)
    Image.fromarray(np.full((48, 64), 21.5, np.float32)).save(folder / "radiometric.tif")
    Image.fromarray(np.full((48, 64), 70_000, np.int32)).save(folder / "counts.tif")  # past 16 bits
    store = MissionStore.create(tmp_path / "m")
    summary = Recorder(store, ClusterDetector(), load_taxonomy()).run(iter_source(str(folder)))
    assert summary.frames == 1
    reasons = {Path(p.name).name: p.reason for p in summary.skipped}
    assert reasons["radiometric.tif"].startswith("32-bit floating-point pixels")
    assert reasons["counts.tif"].startswith("32-bit integer pixels (up to 70000)")
