"""A label is what a person made or confirmed, never a prediction nobody looked at.

On the shared SeaDronesSee (160 frames, 956 human boxes), with the bundled model's real predictions
at a very low confidence, in both orders: record then ingest the labels, and ingest then record.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from harvest import review
from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy, parse_class_map
from harvest.dataset.export import ExportError, ExportOptions, export_dataset
from harvest.dataset.ingest import ingest
from harvest.evaluate.report import EvaluateError, ground_truth
from harvest.onboard.detect import YoloDetector
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.store import MissionStore
from harvest.types import FrameStatus, Kind, Status

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
NAMES = "swimmer,boat,jetski,life_saving_appliances,buoy"
CLASS_MAP = "jetski=boat,life_saving_appliances=buoy"
HUMAN_BOXES = 956
IMGSZ = 320  # a quarter of 640's inference time; still hundreds of predictions at conf 0.01


def harvest(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT)


def _record(store: MissionStore, images: Path, demo_model: Path) -> None:
    detector = YoloDetector(demo_model, conf=0.01, imgsz=IMGSZ)
    Recorder(store, detector, TAX, RecordOptions(conf=0.01)).run(iter_source(str(images)))


def _label_rows(export: Path) -> int:
    return sum(len(p.read_text().splitlines()) for p in export.glob("labels/*/*.txt"))


def _pending_predictions(store: MissionStore) -> list[dict]:
    return [d for d in store.view().detections(kind=Kind.MERGED) if d.status == Status.PENDING]


@pytest.fixture(scope="module")
def record_then_ingest(realdata, demo_model, tmp_path_factory):
    """The README's order, through the CLI: record, ingest the labels, export."""
    ws = tmp_path_factory.mktemp("rti") / "ws"
    sds = realdata / "seadronessee" / "val"
    rec = harvest("record", sds / "images", "--mission", "sds", "--conf", "0.01", "--workspace", ws, "--quiet",
                  "--model", demo_model, "--imgsz", IMGSZ)
    assert rec.returncode == 0, rec.stderr
    ing = harvest("ingest", sds, "--mission", "sds", "--workspace", ws, "--quiet", "--names", NAMES,
                  "--class-map", CLASS_MAP)
    return ws, ing


@pytest.fixture(scope="module")
def ingest_then_record(realdata, demo_model, tmp_path_factory):
    """The other order, through the library: labels first, then the model runs on the same frames."""
    root = tmp_path_factory.mktemp("itr") / "ws" / "missions" / "sds"
    sds = realdata / "seadronessee" / "val"
    ingest(sds, root, TAX, names=NAMES.split(","), class_map=parse_class_map(CLASS_MAP))
    store = MissionStore.open(root)
    assert not store.view().detections(kind=Kind.MERGED)
    _record(store, sds / "images", demo_model)
    return store


def test_record_then_ingest_exports_only_the_human_boxes(record_then_ingest, tmp_path):
    ws, ing = record_then_ingest
    assert ing.returncode == 0, ing.stdout + ing.stderr  # attaching labels is work done
    assert "labels attached to 160 recorded frames" in ing.stdout
    store = MissionStore.open(ws / "missions" / "sds")
    pending = _pending_predictions(store)
    assert len(pending) > 100  # the model's boxes are there, and stay predictions
    out = harvest("export", "--mission", "sds", "--workspace", ws, "--out", tmp_path / "export", "--quiet")
    assert out.returncode == 0, out.stderr
    assert _label_rows(tmp_path / "export") == HUMAN_BOXES
    assert f"{len(pending)} unconfirmed predictions on reviewed frames left out" in out.stdout
    manifest = json.loads((tmp_path / "export" / "manifest.json").read_text())
    labelled = {d for f in manifest["files"] for d in f["detections"]}
    assert not labelled & {d.det_id for d in pending}
    assert not any(f["pseudo_labels"] for f in manifest["files"])


def test_ingest_then_record_keeps_the_labels_as_the_only_truth(ingest_then_record, demo_model, tmp_path):
    store = ingest_then_record
    view = store.view()
    assert len(view.frames()) == 160 and all(f.status == FrameStatus.REVIEWED for f in view.frames())
    assert all(f.predicted for f in view.frames())  # the model ran on the ingested frames
    assert len(_pending_predictions(store)) > 100
    summary = export_dataset([store], tmp_path / "export", TAX)
    assert summary.boxes == HUMAN_BOXES and _label_rows(tmp_path / "export") == HUMAN_BOXES
    # recording again adds nothing: the frames have their predictions now
    before = len(view.detections())
    _record(store, Path(view.frames()[0].source_names[0]).parent, demo_model)
    assert len(store.view().detections()) == before


@pytest.mark.parametrize("order", ["record_then_ingest", "ingest_then_record"])
def test_evaluate_ground_truth_holds_the_human_boxes_only(order, request):
    fixture = request.getfixturevalue(order)
    store = fixture if isinstance(fixture, MissionStore) else MissionStore.open(fixture[0] / "missions" / "sds")
    truth = ground_truth(store, TAX)
    assert len(truth) == 160 and sum(len(boxes) for _, boxes, _ in truth) == HUMAN_BOXES


def test_a_prediction_accepted_in_review_becomes_a_label(ingest_then_record, tmp_path):
    store = ingest_then_record
    pending = _pending_predictions(store)
    moved, relabelled = pending[0], pending[1]
    x1, y1, x2, y2 = moved.box
    review.apply(store, review.move, moved.det_id, [x1 + 1, y1, x2 + 1, y2], user=LOCAL)
    other = next(i for i, n in enumerate(TAX.names) if n != relabelled.class_name)
    review.apply(store, review.relabel, relabelled.det_id, other, TAX, user=LOCAL)
    summary = export_dataset([store], tmp_path / "export", TAX)
    assert summary.boxes == HUMAN_BOXES + 2
    truth = ground_truth(store, TAX)
    assert sum(len(boxes) for _, boxes, _ in truth) == HUMAN_BOXES + 2
    review.apply(store, review.undo, user=LOCAL)
    review.apply(store, review.undo, user=LOCAL)
    assert sum(len(b) for _, b, _ in ground_truth(store, TAX)) == HUMAN_BOXES


def test_pseudo_labels_only_on_request_and_flagged_per_detection(realdata, demo_model, tmp_path):
    store = MissionStore.create(tmp_path / "ws" / "missions" / "m")
    images = sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))[:6]
    folder = tmp_path / "frames"
    folder.mkdir()
    for p in images:
        (folder / p.name).write_bytes(p.read_bytes())
    _record(store, folder, demo_model)
    pending = _pending_predictions(store)
    assert pending
    with pytest.raises(ExportError, match="none is reviewed"):
        export_dataset([store], tmp_path / "plain", TAX)
    summary = export_dataset([store], tmp_path / "pseudo", TAX, ExportOptions(include_unreviewed=True))
    assert summary.pseudo_boxes == len(pending) == summary.boxes
    manifest = json.loads((tmp_path / "pseudo" / "manifest.json").read_text())
    flagged = {d for f in manifest["files"] for d in f["pseudo_detections"]}
    assert flagged == {d.det_id for d in pending}
    with pytest.raises(EvaluateError, match="no reviewed frames"):
        ground_truth(store, TAX)  # pseudo-labels are never the truth
