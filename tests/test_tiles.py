"""Tiled inference: the grid, seams, frame coordinates, protected classes, on real 4K frames."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harvest.classes import load_taxonomy
from harvest.geometry import iou_matrix, paired_overlap
from harvest.merge.box_rules import BOX_RULES
from harvest.onboard.detect import RawDetections, YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.onboard.tiles import TiledDetector, TileError, tile_windows
from harvest.store import MissionStore
from harvest.types import Kind

TAX = load_taxonomy()
PROTECTED = {TAX.names[i] for i in TAX.protected_ids}
K4 = ("12046", "15971", "15972", "15975")  # 3840x2160 SeaDronesSee frames (Mavic and M210)


@pytest.mark.parametrize("size", [(3840, 2160), (1920, 1080), (1231, 933), (641, 300), (5000, 700)])
@pytest.mark.parametrize("overlap", [0.0, 0.2, 0.5])
def test_windows_cover_the_frame_with_at_least_the_overlap_asked(size, overlap):
    w, h = size
    wins = tile_windows(w, h, 640, overlap)
    covered = np.zeros((h, w), bool)
    for x1, y1, x2, y2 in wins:
        assert 0 <= x1 < x2 <= w and 0 <= y1 < y2 <= h
        assert x2 - x1 == min(640, w) and y2 - y1 == min(640, h)  # one shape: tiles batch together
        covered[y1:y2, x1:x2] = True
    assert covered.all()
    xs = sorted({x for x, *_ in wins})
    for a, b in zip(xs, xs[1:], strict=False):
        assert (a + 640 - b) >= overlap * 640 - 1  # neighbours share at least the overlap


def test_frames_no_larger_than_a_tile_are_not_sliced_and_bad_settings_are_refused():
    assert tile_windows(640, 480, 640) == [] and tile_windows(320, 320, 640) == []
    assert len(tile_windows(3840, 2160, 640)) == 8 * 4  # 512-px strides: 8 across, 4 down
    with pytest.raises(TileError, match="at least 32"):
        tile_windows(100, 100, 16)
    with pytest.raises(TileError, match="overlap"):
        tile_windows(100, 100, 64, 0.95)


class ColourFinder:
    """A test double that *sees*: it boxes each colour it knows in the image it is given (a tile or a
    frame), so it knows nothing of where a tile sits, exactly like a model. Pure red is a boat, pure
    green a swimmer."""

    names = ["boat", "swimmer"]
    COLOURS = {0: (255, 0, 0), 1: (0, 255, 0)}

    def __init__(self):
        self.calls = []

    def predict(self, images):
        self.calls.append([im.shape for im in images])
        out = []
        for im in images:
            boxes, scores, classes = [], [], []
            for cls, rgb in self.COLOURS.items():
                ys, xs = np.nonzero(np.all(im == rgb, axis=-1))
                if len(xs):
                    boxes.append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])
                    scores.append(0.5 + 0.1 * cls)
                    classes.append(cls)
            out.append(RawDetections(np.array(boxes, float).reshape(-1, 4), np.array(scores), np.array(classes)))
        return out


def _paint(frame: Path, out: Path, rects: list) -> None:
    im = np.asarray(Image.open(frame).convert("RGB")).copy()
    for cls, (x1, y1, x2, y2) in rects:
        im[y1:y2, x1:x2] = ColourFinder.COLOURS[cls]
    Image.fromarray(im).save(out, format="PNG")


def test_a_seam_object_is_one_box_and_a_swimmer_inside_a_boat_survives(realdata, tmp_path):
    """A real 4K frame with a boat across a tile seam and a swimmer inside it."""
    src = realdata / "seadronessee" / "val" / "images" / "15971.jpg"
    wins = tile_windows(3840, 2160, 640)
    seam = wins[1][0] + 20  # inside the overlap of tiles 0 and 1
    boat = (seam - 60, 300, seam + 60, 400)
    swimmer = (seam - 10, 340, seam + 10, 362)
    frames = tmp_path / "frames"
    frames.mkdir()
    _paint(src, frames / "boat.png", [(0, boat), (1, swimmer)])
    finder = ColourFinder()
    for rule in BOX_RULES:
        store = MissionStore.create(tmp_path / rule)
        Recorder(store, TiledDetector(finder, 640, 0.2, full=finder, tile_batch=8), TAX,
                 RecordOptions(merge_box=rule)).run(iter_source(str(frames)))
        view = store.view()
        merged = view.detections(kind=Kind.MERGED)
        by_class = {d.class_name: d for d in merged}
        assert sorted(by_class) == ["boat", "swimmer"] and len(merged) == 2, rule  # one box each, every rule
        np.testing.assert_allclose(by_class["swimmer"].box, swimmer, atol=1e-6, err_msg=rule)
        if rule in ("best", "fuse", "enclose", "tiles", "medoid", "tiles-small"):  # the halves joined the whole box
            assert by_class["boat"].box == tuple(map(float, boat)), rule
        else:  # weighted averages the halves with the whole (docs/real-data.md): smaller, still the boat
            iou = iou_matrix(np.array([by_class["boat"].box]), np.array([boat], float))[0, 0]
            assert 0.5 <= iou < 1.0, (rule, by_class["boat"].box)
    raw = view.detections(kind=Kind.RAW)
    tiles = {tuple(d.tile) if d.tile else None for d in raw}
    assert None in tiles and len(tiles) >= 3  # the full frame and at least two tiles saw the boat
    for d in raw:  # frame coordinates: every raw box lies inside the pass that found it
        if d.tile:
            x1, y1, x2, y2 = d.tile
            assert x1 <= d.box[0] and d.box[2] <= x2 and y1 <= d.box[1] and d.box[3] <= y2
    shapes = {s for call in finder.calls for s in call}
    assert (640, 640, 3) in shapes and (2160, 3840, 3) in shapes
    assert max(len(c) for c in finder.calls) == 8  # tiles go through the model in batches
    assert TiledDetector(finder, 640).tile_batch == 1  # one by one on a CPU (measured faster there)


def test_without_the_full_frame_pass_an_untiled_frame_still_goes_through_once(tmp_path):
    finder = ColourFinder()
    small = np.zeros((300, 400, 3), np.uint8)
    small[10:20, 10:30] = (255, 0, 0)
    det = TiledDetector(finder, 640, full=None)
    (out,) = det.predict([small])
    assert out.boxes.tolist() == [[10, 10, 30, 20]] and out.window_of(0) is None
    assert finder.calls == [[(300, 400, 3)]]


@pytest.fixture(scope="module")
def tiled_4k(realdata, demo_model, tmp_path_factory):
    root = tmp_path_factory.mktemp("k4")
    frames = root / "frames"
    frames.mkdir()
    for stem in K4:
        shutil.copy(realdata / "seadronessee" / "val" / "images" / f"{stem}.jpg", frames)
    store = MissionStore.create(root / "m")
    base = YoloDetector(demo_model, conf=0.01, imgsz=640)
    options = RecordOptions(conf=0.01, tile=640)
    summary = Recorder(store, options.detector(base), TAX, options).run(iter_source(str(frames)))
    assert summary.frames == len(K4)
    return store


def test_real_4k_frames_tiled_boxes_are_in_frame_coordinates(tiled_4k):
    view = tiled_4k.view()
    raw = view.detections(kind=Kind.RAW)
    assert any(d.tile for d in raw) and any(not d.tile for d in raw)
    for f in view.frames():
        assert (f.width, f.height) == (3840, 2160)
        for d in view.detections(f.frame_id):
            x1, y1, x2, y2 = d.box
            assert 0 <= x1 < x2 <= 3840 and 0 <= y1 < y2 <= 2160
    assert any(d.box[0] > 640 or d.box[1] > 640 for d in raw)  # shifted out of the first tile


def test_real_4k_frames_no_two_merged_boxes_overlap_unless_a_swimmer_is_guarded(tiled_4k):
    view = tiled_4k.view()
    checked = 0
    for f in view.frames():
        merged = view.detections(f.frame_id, kind=Kind.MERGED)
        boxes = np.array([d.box for d in merged]).reshape(-1, 4)
        guarded = np.array([bool(set(d.class_scores) & PROTECTED) for d in merged])
        i, j = np.triu_indices(len(merged), 1)
        overlap = paired_overlap(boxes[i], boxes[j], "ios")
        for a, b in zip(i[overlap >= 0.8], j[overlap >= 0.8], strict=True):
            assert guarded[a] != guarded[b], (merged[a], merged[b])  # only a protected box kept apart
        checked += len(i)
    assert checked > 0
