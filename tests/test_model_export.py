"""harvest model export: real exports of the bundled real-footage model to ONNX, OpenVINO and NCNN,
each recorded on the same real SeaDronesSee frames as the .pt through harvest.onboard.run.record.

The exports are made once (module fixture, ~15 s on 2 cores) at imgsz 320, the size the model was
trained at. ONNX and OpenVINO have dynamic shapes, so they see the very input the .pt sees and
must record the same frames, the same number of merged boxes, each within 1 px. NCNN has a fixed
square input: tiles (square) match the .pt within 1 px, full frames are padded to a square instead
of the .pt's minimal rectangle, so there only the frame count is equal (asserted as such).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from harvest.classes import load_taxonomy
from harvest.model.export import (
    ExportError,
    calibration_data,
    card_path,
    export_model,
    missing_requirements,
    preflight,
)
from harvest.onboard.detect import DetectorError, YoloDetector
from harvest.onboard.recorder import RecordOptions
from harvest.onboard.run import REAL_WEIGHTS, RecordRun, record
from harvest.types import Detection
from harvest.yolo_format import data_yaml_text

ROOT = Path(__file__).resolve().parent.parent
IMGSZ = 320
FRAMES = slice(8, 32, 8)  # three 1920x1080 video frames with swimmers and a boat


@pytest.fixture(scope="module")
def exports(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("export")
    weights = root / REAL_WEIGHTS.name
    shutil.copy(REAL_WEIGHTS, weights)
    shutil.copy(REAL_WEIGHTS.with_suffix(".json"), weights.with_suffix(".json"))
    out = {"pt": weights}
    for fmt in ("onnx", "openvino", "ncnn"):
        if missing_requirements(fmt):  # `make test` installs the edge extra; a bare venv may lack it
            pytest.skip(f"{fmt}: {', '.join(missing_requirements(fmt))} not installed (pip install -e '.[edge]')")
        # NCNN at its default size: the tile size the source card records at (IMGSZ for this model)
        out[fmt] = export_model(weights, fmt, imgsz=None if fmt == "ncnn" else IMGSZ).model
    return out


def test_a_fixed_size_export_defaults_to_the_size_its_model_records_tiles_at(exports):
    source = json.loads(REAL_WEIGHTS.with_suffix(".json").read_text())["recording"]
    card = json.loads(card_path(exports["ncnn"]).read_text())
    assert card["imgsz"] == source["tile_imgsz"] == IMGSZ and card["recording"] == source


@pytest.fixture(scope="module")
def frames(realdata, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("frames")
    images = realdata / "seadronessee" / "val" / "images"
    for p in sorted(images.glob("*.jpg"))[FRAMES]:
        shutil.copy(p, folder / p.name)
    return folder


def recorded(model: Path, frames: Path, root: Path, **options) -> dict[str, list[Detection]]:
    """Record ``frames`` with ``model``; the merged boxes of each frame by source name."""
    run = RecordRun(source=str(frames), mission_root=root / model.name, model=model)
    store, summary = record(run, RecordOptions(imgsz=IMGSZ, **options), load_taxonomy())
    assert summary.frames == len(list(frames.iterdir())), summary.line()
    view = store.view()
    return {f.source_names[0]: sorted(view.detections(f.frame_id, kind="merged"), key=lambda d: d.box)
            for f in view.frames()}


def assert_same_boxes(got: dict, want: dict, tol: float = 1.0) -> None:
    assert got.keys() == want.keys()
    for name in want:
        assert len(got[name]) == len(want[name]), name
        for a, b in zip(got[name], want[name], strict=True):
            assert np.abs(np.subtract(a.box, b.box)).max() <= tol, (name, a.box, b.box)
            assert a.class_name == b.class_name, name


def test_exports_carry_their_card(exports):
    source = json.loads(REAL_WEIGHTS.with_suffix(".json").read_text())
    for fmt in ("onnx", "openvino", "ncnn"):
        card = json.loads(card_path(exports[fmt]).read_text())
        assert card["format"] == fmt and card["imgsz"] == IMGSZ and card["half"] is False
        assert card["source_sha256"] == source["sha256"]
        assert card["classes"] == source["classes"]
        assert card["recording"]["tile"] == source["recording"]["tile"]
        assert card["dynamic"] is (fmt != "ncnn")
    assert not (exports["ncnn"] / "model.pt").exists()  # PNNX's trace is not left beside the export


def test_exports_record_whole_frames_as_the_pt(exports, frames, tmp_path):
    want = recorded(exports["pt"], frames, tmp_path, tile=0)
    assert sum(map(len, want.values())) > 5  # the frames have swimmers and a boat the model finds
    for fmt in ("onnx", "openvino"):
        assert_same_boxes(recorded(exports[fmt], frames, tmp_path / fmt, tile=0), want)
    ncnn = recorded(exports["ncnn"], frames, tmp_path / "ncnn", tile=0)
    # padded to a square, so its boxes may differ (see the module docstring); it still sees what the .pt sees
    from harvest.geometry import iou_matrix

    for name, boxes in want.items():
        got = np.array([d.box for d in ncnn[name]]).reshape(-1, 4)
        ref = np.array([d.box for d in boxes]).reshape(-1, 4)
        assert abs(len(got) - len(ref)) <= max(2, len(ref) // 4), name
        if len(ref) and len(got):
            assert (iou_matrix(ref, got).max(axis=1) >= 0.5).mean() >= 0.75, name


def test_exports_record_tiles_as_the_pt(exports, frames, tmp_path):
    """The card's tile settings (640-px tiles at 320), tiles only: square inputs for every format."""
    want = recorded(exports["pt"], frames, tmp_path, full_frame=False)
    assert sum(map(len, want.values())) > 5
    for fmt in ("onnx", "openvino", "ncnn"):
        assert_same_boxes(recorded(exports[fmt], frames, tmp_path / fmt, full_frame=False), want)


def test_ncnn_takes_its_export_size_only(exports, frames, tmp_path):
    run = RecordRun(source=str(frames), mission_root=tmp_path / "m", model=exports["ncnn"], imgsz_given=True)
    with pytest.raises(DetectorError, match="exported for imgsz 320 only"):
        record(run, RecordOptions(imgsz=640, tile=0), load_taxonomy())
    assert not (tmp_path / "m").exists()
    detector = YoloDetector(exports["ncnn"], imgsz=640)
    assert detector.fixed_imgsz == IMGSZ and detector.format == "ncnn"
    with pytest.raises(DetectorError, match="export it again with --imgsz 640"):
        detector.predict([np.zeros((64, 64, 3), np.uint8)])


def test_a_missing_converter_is_refused_before_ultralytics_is_asked(monkeypatch, tmp_path):
    import harvest.model.export as me

    monkeypatch.setattr(me, "missing_requirements", lambda fmt, int8=False: ["openvino>=2024.0.0"])
    with pytest.raises(ExportError, match=r"--format openvino cannot export offline: missing openvino.*\[edge\]"):
        export_model(tmp_path / "never-read.pt", "openvino")
    monkeypatch.undo()
    monkeypatch.setattr(me, "pnnx_executable", lambda: None)
    with pytest.raises(ExportError, match="the pnnx executable"):
        preflight("ncnn")
    with pytest.raises(ExportError, match="no FP16 kernels"):
        preflight("onnx", half=True)
    if not missing_requirements("onnx"):
        preflight("onnx")  # installed: the edge extra is part of `make test`


def test_model_export_cli_refuses_bad_input(tmp_path, capsys):
    from harvest.cli.main import main

    assert main(["model", "export", str(tmp_path / "missing.pt"), "--format", "onnx"]) == 2
    assert "not a local .pt" in capsys.readouterr().err
    assert main(["model", "export", str(REAL_WEIGHTS), "--format", "onnx", "--imgsz", "100"]) == 2
    assert "multiple of 32" in capsys.readouterr().err


def calibration_set(realdata: Path, root: Path, n: int = 8) -> Path:
    """A small YOLO dataset of real frames (images and labels of the shared SeaDronesSee), as
    ``harvest export`` lays one out: what an INT8 export calibrates on."""
    src = realdata / "seadronessee" / "val"
    for split in ("train", "val"):
        (root / "images" / split).mkdir(parents=True)
        (root / "labels" / split).mkdir(parents=True)
    for k, p in enumerate(sorted((src / "images").glob("*.jpg"))[40 : 40 + n]):
        split = "val" if k == 0 else "train"
        shutil.copy(p, root / "images" / split / p.name)
        shutil.copy(src / "labels" / f"{p.stem}.txt", root / "labels" / split / f"{p.stem}.txt")
    (root / "data.yaml").write_text(data_yaml_text(root, load_taxonomy().names, ["train", "val"]))
    return root


def test_an_int8_openvino_export_is_calibrated_on_real_frames_and_records_what_the_pt_sees(
        exports, frames, realdata, tmp_path):
    if missing_requirements("openvino", int8=True):
        pytest.skip(f"INT8: {', '.join(missing_requirements('openvino', int8=True))} not installed")
    data = calibration_set(realdata, tmp_path / "calibration")
    def files():  # Ultralytics adds its label cache (labels/train.cache), as it does when training
        return sorted((p.relative_to(data), p.stat().st_mtime_ns) for p in data.rglob("*")
                      if p.is_file() and p.suffix != ".cache")

    before = files()
    result = export_model(exports["pt"], "openvino", imgsz=IMGSZ, int8=True, data=data)
    assert result.model.name.endswith("_int8_openvino_model") and result.precision == "INT8"
    card = json.loads(card_path(result.model).read_text())
    from harvest.onboard.detect import file_sha256

    # a calibration set outside the clone is named by its hash only: a card never names this machine's paths
    assert card["precision"] == "int8" and card["calibration"] == {
        "data": None, "data_sha256": file_sha256(data / "data.yaml"), "images": 7}
    assert "metrics" not in card and card["source_metrics"]  # the .pt's scores are not the export's
    assert files() == before  # the calibration set is read, not changed
    detector = YoloDetector(result.model, imgsz=IMGSZ)
    assert detector.precision == "int8" and detector.format == "openvino"
    # INT8 moves boxes (it is not the .pt within 1 px, see the module docstring), but it sees what the .pt sees
    from harvest.geometry import iou_matrix

    want = recorded(exports["pt"], frames, tmp_path, full_frame=False)
    got = recorded(result.model, frames, tmp_path / "int8", full_frame=False)
    assert got.keys() == want.keys()
    ref = np.array([d.box for name in want for d in want[name]]).reshape(-1, 4)
    assert len(ref) > 5
    for name, boxes in want.items():
        a = np.array([d.box for d in boxes]).reshape(-1, 4)
        b = np.array([d.box for d in got[name]]).reshape(-1, 4)
        assert abs(len(a) - len(b)) <= max(2, len(a) // 4), name
        if len(a) and len(b):
            assert (iou_matrix(a, b).max(axis=1) >= 0.5).mean() >= 0.7, name


def test_int8_is_refused_where_it_cannot_work(tmp_path):
    with pytest.raises(ExportError, match="OpenVINO only"):
        preflight("ncnn", int8=True)
    with pytest.raises(ExportError, match="choose one precision"):
        preflight("openvino", half=True, int8=True)
    with pytest.raises(ExportError, match="--int8 needs --data"):
        calibration_data(None)
    with pytest.raises(ExportError, match="no data.yaml"):
        calibration_data(tmp_path)
    (tmp_path / "data.yaml").write_text("train: images/train\nnames: {0: boat}\n")
    with pytest.raises(ExportError, match="it needs train:, val: and names:"):  # Ultralytics would fetch a val
        calibration_data(tmp_path)
    (tmp_path / "data.yaml").write_text("train: images/train\nval: images/val\nnames: {0: boat}\n")
    with pytest.raises(ExportError, match="has no images to calibrate on"):
        calibration_data(tmp_path)
    (tmp_path / "data.yaml").write_text("just: [a, list\n")
    with pytest.raises(ExportError, match="not a readable data.yaml"):
        calibration_data(tmp_path / "data.yaml")
    with pytest.raises(ExportError, match="add --int8"):
        export_model(REAL_WEIGHTS, "openvino", data=tmp_path)


def test_an_int8_graph_is_compiled_once_per_input_shape_not_on_every_change():
    """Ultralytics recompiles a static INT8 graph whenever the shape changes; a tiled recording
    alternates two shapes. The cache compiles each once (the real INT8 export above runs through it on
    an AMX CPU; this isolates the bookkeeping)."""
    from harvest.onboard.detect import STATIC_SHAPES_KEPT, _compile_once_per_shape

    class Graph:
        def __init__(self):
            self.shape = None

        def reshape(self, shape):
            self.shape = tuple(shape)

    class Backend:  # what Ultralytics' OpenVINOBackend.forward relies on
        def __init__(self):
            self.compiles, self.ov_compiled_model = [], None

        def read_model(self):
            return Graph()

        def compile_model(self, graph):
            self.compiles.append(graph.shape)
            return ("compiled", graph.shape)

        def forward(self, im):
            assert self.ov_compiled_model == ("compiled", tuple(im.shape))  # else it would compile again
            return [im.shape]

    inner = Backend()
    _compile_once_per_shape(inner)
    tile, frame = np.zeros((1, 3, 320, 320)), np.zeros((1, 3, 192, 320))
    for _ in range(5):
        assert inner.forward(tile) == [tile.shape] and inner.forward(frame) == [frame.shape]
    assert inner.compiles == [tile.shape, frame.shape]
    for k in range(STATIC_SHAPES_KEPT + 1):  # the oldest shape is dropped past the limit, then compiled again
        inner.forward(np.zeros((1, 3, 32 * (k + 1), 64)))
    inner.forward(tile)
    assert inner.compiles.count(tile.shape) == 2 and inner.compiles.count(frame.shape) == 1
