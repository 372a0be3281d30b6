"""Crops cut on the ground (harvest.review.crops, `record --crops ground`) and the reduced decode on board."""

from __future__ import annotations

import io
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harvest.classes import load_taxonomy
from harvest.media import decode_image, reduction
from harvest.onboard.detect import YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.review.crops import cached_name, crop_jpeg_of, crop_jpegs
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, write_frames

ROOT = Path(__file__).resolve().parent.parent


def _record(frames: Path, root: Path, detector=None, **opts) -> MissionStore:
    store = MissionStore.create(root)
    Recorder(store, detector or ClusterDetector(), load_taxonomy(), RecordOptions(**opts)).run(iter_source(str(frames)))
    return store


def _merged(store: MissionStore):
    return sorted(store.view().detections(kind="merged"), key=lambda d: (d.frame_id, d.box))


def test_crops_on_the_ground_are_the_bytes_the_drone_would_have_cut(tmp_path):
    write_frames(tmp_path / "in", 4)
    aboard = _record(tmp_path / "in", tmp_path / "aboard", crops="onboard")
    ground = _record(tmp_path / "in", tmp_path / "ground")  # the default
    assert RecordOptions().crops == "ground"
    assert not any((ground.root / "crops").iterdir())  # the drone wrote none
    assert all(d.crop is None for d in _merged(ground))
    pairs = list(zip(_merged(aboard), _merged(ground), strict=True))
    assert pairs and all(a.box == g.box for a, g in pairs)
    cut = crop_jpegs(ground, [g for _, g in pairs])
    for a, g in pairs:
        assert cut[g.det_id] == (aboard.root / a.crop).read_bytes()  # the same pixels, the same encoder
        assert (ground.root / cached_name(g)).read_bytes() == cut[g.det_id]  # cached on first use
    assert ground.view().events() == aboard.view().events() == []  # a cut crop is no review action


def test_a_cached_crop_is_read_back_and_a_moved_box_gets_its_own(tmp_path):
    write_frames(tmp_path / "in", 1)
    store = _record(tmp_path / "in", tmp_path / "m")
    det = _merged(store)[0]
    first = crop_jpeg_of(store, det)
    original = store.root / store.view().frame(det.frame_id).original
    saved = original.read_bytes()
    original.unlink()
    assert crop_jpeg_of(store, det) == first  # from the cache: the original is not read again
    original.write_bytes(saved)
    moved = replace(det, box=(det.box[0], det.box[1], det.box[2] - 10, det.box[3]))
    assert cached_name(moved) != cached_name(det)
    smaller = Image.open(io.BytesIO(crop_jpeg_of(store, moved)))
    assert smaller.width == Image.open(io.BytesIO(first)).width - 10


def test_a_missing_original_costs_its_own_crops_only_and_a_read_only_mission_still_shows_them(tmp_path):
    write_frames(tmp_path / "in", 2)
    store = _record(tmp_path / "in", tmp_path / "m")
    dets = _merged(store)
    gone = dets[0].frame_id
    (store.root / store.view().frame(gone).original).unlink()
    cut = crop_jpegs(store, dets)
    assert all(cut[d.det_id] is None for d in dets if d.frame_id == gone)
    assert all(cut[d.det_id] for d in dets if d.frame_id != gone)
    fresh = _record(tmp_path / "in", tmp_path / "ro")
    (fresh.root / "crops").rmdir()
    (fresh.root / "crops").write_text("")  # no cache can be written here, even by root
    got = crop_jpegs(fresh, _merged(fresh))
    assert all(got.values())  # shown all the same


def test_a_large_jpeg_decodes_reduced_with_the_frame_size_kept(realdata, tmp_path):
    data = (realdata / "seadronessee" / "val" / "images" / "12046.jpg").read_bytes()  # 3840 x 2160
    whole = decode_image(data, "12046.jpg")
    assert not whole.reduced and whole.rgb.shape == (2160, 3840, 3)
    quarter = decode_image(data, "12046.jpg", at_least=640)  # 960 px is the smallest side >= 640
    assert quarter.rgb.shape == (540, 960, 3) and (quarter.width, quarter.height) == (3840, 2160)
    assert quarter.sha256 == whole.sha256 and quarter.data == data
    small = Image.fromarray(np.ascontiguousarray(whole.rgb)).resize((960, 540), Image.BOX)
    assert np.abs(np.asarray(small, float) - quarter.rgb).mean() < 4  # the same picture, smaller
    np.testing.assert_allclose(quarter.to_frame(np.array([[0, 0, 960, 540]])), [[0, 0, 3840, 2160]])
    assert reduction(3840, 2160, 3841) == 1 and reduction(1231, 933, 616) == 2 and reduction(100, 80, None) == 1


def test_only_an_upright_jpeg_decodes_reduced(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 255, (400, 600, 3), np.uint8)
    png = io.BytesIO()
    Image.fromarray(rgb).save(png, format="PNG")
    assert decode_image(png.getvalue(), "a.png", at_least=100).rgb.shape == (400, 600, 3)
    turned = io.BytesIO()
    exif = Image.Exif()
    exif[0x0112] = 6  # Orientation: rotate 90
    Image.fromarray(rgb).save(turned, format="JPEG", exif=exif)
    got = decode_image(turned.getvalue(), "turned.jpg", at_least=100)
    assert got.rgb.shape == (600, 400, 3) and not got.reduced  # upright, whole, as open_upright reads it


def test_crops_on_board_and_tiles_keep_the_whole_decode():
    assert RecordOptions(imgsz=320).decode_at_least == 640
    assert RecordOptions(imgsz=320, crops="onboard").decode_at_least is None
    assert RecordOptions(imgsz=320, tile=640).decode_at_least is None
    with pytest.raises(ValueError, match="crops must be one of ground, onboard"):
        RecordOptions(crops="boat")


def _iou(a, b) -> float:
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def test_the_real_model_on_a_reduced_4k_frame_finds_what_it_found_whole(realdata, tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for name in ("12046.jpg", "12047.jpg"):
        shutil.copy(realdata / "seadronessee" / "val" / "images" / name, frames / name)
    model = ROOT / "models" / "harvest-sds.pt"
    detector = YoloDetector(model, conf=0.1, imgsz=640)
    whole = _record(frames, tmp_path / "whole", detector, imgsz=640, crops="onboard")
    reduced = _record(frames, tmp_path / "reduced", detector, imgsz=640)
    a, b = _merged(whole), _merged(reduced)
    assert a and abs(len(a) - len(b)) <= max(1, 0.1 * len(a))
    for d in b:  # boxes in the frame's own pixels, not the decode's
        assert 0 <= d.box[0] < d.box[2] <= 3840 and 0 <= d.box[1] < d.box[3] <= 2160
    matched = sum(any(_iou(d.box, e.box) >= 0.5 for e in a if e.frame_id == d.frame_id) for d in b)
    assert matched >= 0.8 * len(b)
    assert {f.width for f in reduced.view().frames()} == {3840}


def test_no_record_can_make_a_viewer_write_out_of_the_mission(tmp_path):
    write_frames(tmp_path / "in", 1)
    store = _record(tmp_path / "in", tmp_path / "m")
    det = replace(_merged(store)[0], det_id="../../../escaped")  # a record from a foreign mission folder
    assert crop_jpeg_of(store, det)
    assert not list(tmp_path.rglob("escaped*")) and cached_name(det).count("/") == 1
    shutil.rmtree(store.root / "crops")  # the hashed crop went here
    (store.root / "crops").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    (tmp_path / "elsewhere").mkdir()
    assert crop_jpeg_of(store, _merged(store)[0])  # shown, but nothing written through the link
    assert not any((tmp_path / "elsewhere").iterdir())


def test_a_moved_box_is_cut_again_and_an_empty_cache_file_is_none(tmp_path):
    write_frames(tmp_path / "in", 1)
    store = _record(tmp_path / "in", tmp_path / "m", crops="onboard")
    det = _merged(store)[0]
    aboard = (store.root / det.crop).read_bytes()
    assert crop_jpeg_of(store, det) == aboard
    moved = replace(det, box=(det.box[0] + 5, det.box[1], det.box[2], det.box[3]), moved=True)
    assert crop_jpeg_of(store, moved) != aboard  # its current extent, not the drone's crop
    (store.root / cached_name(moved)).write_bytes(b"")  # a power cut before the cache reached the disk
    assert crop_jpeg_of(store, moved) and (store.root / cached_name(moved)).stat().st_size > 0


def test_reduced_boxes_scale_by_the_decoders_factor_clipped_to_the_frame():
    rgb = np.random.default_rng(1).integers(0, 255, (750, 1001, 3), np.uint8)
    data = io.BytesIO()
    Image.fromarray(rgb).save(data, format="JPEG")
    got = decode_image(data.getvalue(), "odd.jpg", at_least=200)  # 1001 px at a quarter: 251
    assert got.rgb.shape[1] == 251 and got.reduced_by == 4
    np.testing.assert_allclose(got.to_frame(np.array([[10, 10, 251, 188]])), [[40, 40, 1001, 750]])


def test_a_tiled_detector_gets_whole_frames_whatever_the_options(realdata, tmp_path):
    from harvest.onboard.tiles import make_detector

    frames = tmp_path / "frames"
    frames.mkdir()
    shutil.copy(realdata / "seadronessee" / "val" / "images" / "12046.jpg", frames)
    seen = []

    class Watch(ClusterDetector):
        def predict(self, images):
            seen.extend(im.shape for im in images)
            return super().predict(images)

    tiled = make_detector(Watch(), tile=640, overlap=0.2, full_frame=True, tile_imgsz=None, tile_batch=None)
    store = MissionStore.create(tmp_path / "m")
    Recorder(store, tiled, load_taxonomy(), RecordOptions(imgsz=320)).run(iter_source(str(frames)))
    assert (2160, 3840, 3) in seen  # the full-frame pass saw the whole decode
    assert all(d.box[2] <= 3840 for d in store.view().detections())
