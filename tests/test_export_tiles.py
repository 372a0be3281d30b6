"""harvest export --tile: the tiles a tiled recorder sees, with clipped labels, taken by Ultralytics. A mission
recorded here is read on both backends of the store (the ``backend`` fixture); the shared SeaDronesSee's
tiled exports (16 s each on 2 cores) are the folder's."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.dataset.export import ExportError, ExportOptions, export_dataset
from harvest.dataset.export_tiles import clip_to_window
from harvest.onboard.tiles import tile_windows

TAX = load_taxonomy()
TILED = ExportOptions(tile=640, val=0.3, background_ratio=0.2)


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiled(sds_store, tmp_path_factory):
    # folder only: one tiled export of 160 frames (16 s) for the module; a tiled export reads the store as any
    # export does, which tests/test_export.py runs on the catalogue too
    out = tmp_path_factory.mktemp("tiled") / "export"
    summary = export_dataset([sds_store], out, TAX, TILED)
    return out, summary


def test_a_box_cut_by_a_tile_border_is_kept_clipped_when_half_of_it_is_inside():
    win = (100, 100, 740, 740)
    boxes = np.array([
        [200, 200, 220, 230],  # inside
        [90, 300, 110, 320],   # half inside: kept, clipped
        [60, 300, 110, 320],   # a fifth inside: dropped
        [735, 735, 760, 760],  # a sliver: dropped
        [0, 0, 50, 50],        # outside
    ], dtype=float)
    inside, keep = clip_to_window(boxes, win)
    assert keep.tolist() == [0, 1]
    assert inside.tolist() == [[100, 100, 120, 130], [0, 200, 10, 220]]  # in the tile's own pixels


def test_ultralytics_loads_the_tiled_export(tiled):
    # folder only: the module's tiled export of the shared SeaDronesSee (see `tiled`)
    from harvest.onboard.detect import import_ultralytics

    import_ultralytics()
    from ultralytics.cfg import get_cfg
    from ultralytics.data import build_yolo_dataset
    from ultralytics.data.utils import check_det_dataset

    out, summary = tiled
    data = check_det_dataset(str(out / "data.yaml"))
    cfg = get_cfg(overrides={"imgsz": 320, "cache": False, "rect": False})
    total = 0
    for split in ("train", "val"):
        ds = build_yolo_dataset(cfg, data[split], batch=4, data=data, mode="val", stride=32)
        labels = ds.get_labels()
        assert len(labels) == summary.images[split]
        total += sum(len(lb["cls"]) for lb in labels)
        assert ds[0]["img"].shape[0] == 3
    assert total == summary.boxes  # no label dropped as corrupt by Ultralytics


def test_tiles_map_to_their_frames_and_no_frame_sits_in_two_splits(tiled, sds_store):
    # folder only: the module's tiled export of the shared SeaDronesSee (see `tiled`)
    out, summary = tiled
    manifest = json.loads((out / "manifest.json").read_text())
    view = sds_store.view()
    splits: dict[str, set] = {}
    for f in manifest["files"]:
        splits.setdefault(f["frame_id"], set()).add(f["split"])
        frame = view.frame(f["frame_id"])
        if "tile" in f:
            x1, y1, x2, y2 = f["tile"]["window"]
            assert tuple(f["tile"]["window"]) in tile_windows(frame.width, frame.height, 640)
            assert f["tile"]["offset"] == [x1, y1]
        else:  # frames no larger than a tile are exported whole
            assert frame.width <= 640 and frame.height <= 640
    assert all(len(s) == 1 for s in splits.values())
    assert {"train", "val"} <= {s for v in splits.values() for s in v}
    with_labels = sum(1 for f in manifest["files"] if f["detections"])
    assert summary.backgrounds == round(0.2 * with_labels)
    assert manifest["parameters"]["tiles"]["tile"] == 640
    # every human box is in at least one tile
    seen = {d for f in manifest["files"] for d in f["detections"]}
    assert len(seen) == 956


def test_two_tiled_exports_are_byte_identical(sds_store, tmp_path):
    # folder only: the same folder twice (two tiled exports of 160 frames)
    export_dataset([sds_store], tmp_path / "a", TAX, TILED)
    first = tree(tmp_path / "a")
    export_dataset([sds_store], tmp_path / "a", TAX, ExportOptions(**{**TILED.__dict__, "force": True}))
    assert tree(tmp_path / "a") == first and len(first) > 200


def test_bad_tile_settings_are_clear_errors(sds_store, tmp_path):
    # folder only: the settings are refused before the store is read
    with pytest.raises(ExportError, match="at least 32"):
        export_dataset([sds_store], tmp_path / "x", TAX, ExportOptions(tile=8))
    with pytest.raises(ExportError, match="background-ratio"):
        export_dataset([sds_store], tmp_path / "x", TAX, ExportOptions(tile=640, background_ratio=-1))
    assert not (tmp_path / "x").exists()


def test_a_tile_that_a_dropped_sliver_touches_is_never_a_background():
    from types import SimpleNamespace

    from harvest.dataset.export_tiles import plan_pieces

    frame = SimpleNamespace(frame_id="f", width=1280, height=640)
    # a box whose sliver (a fifth) reaches into the second tile, and open water elsewhere
    item = SimpleNamespace(mission="m", frame=frame, dets=[SimpleNamespace(box=(500, 100, 650, 200))])
    pieces = plan_pieces([item], 640, 0.0, background_ratio=10.0, seed=0)
    windows = {p.window: len(p.det_index) for p in pieces}
    assert windows == {(0, 0, 640, 640): 1}  # the touched tile is neither a positive nor a background
    frame2 = SimpleNamespace(frame_id="g", width=1920, height=640)
    item2 = SimpleNamespace(mission="m", frame=frame2, dets=[SimpleNamespace(box=(10, 10, 50, 50))])
    pieces2 = plan_pieces([item2], 640, 0.0, background_ratio=10.0, seed=0)
    assert sum(1 for p in pieces2 if not p.det_index) == 2  # open water: backgrounds, up to the ratio


def test_unreviewed_frames_are_flagged_pseudo_even_without_predictions(tmp_path, backend):
    from harvest import review
    from harvest.onboard.recorder import Recorder, iter_source
    from harvest.store import MissionStore
    from tests.helpers import ClusterDetector, write_frames

    write_frames(tmp_path / "frames", 2)
    store = MissionStore.create(tmp_path / "ws" / "missions" / "m")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "frames")))
    store = backend(store)
    empty = store.view().frames()[0].frame_id
    review.apply(store, review.delete, [d.det_id for d in review.open_boxes(store.view(), empty)], user=LOCAL)
    export_dataset([store], tmp_path / "e", TAX, ExportOptions(include_unreviewed=True))
    manifest = json.loads((tmp_path / "e" / "manifest.json").read_text())
    flags = {f["frame_id"]: (f["pseudo_labels"], len(f["detections"])) for f in manifest["files"]}
    assert flags[empty] == (True, 0)  # nobody said this frame is empty water
