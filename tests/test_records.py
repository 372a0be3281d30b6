"""Frame and Detection records through the store: every field survives, and so do keys we do not know."""

from __future__ import annotations

import json

import pytest

from harvest import review
from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.store import MissionStore, StoreError
from harvest.types import Detection, Frame, FrameStatus, Kind, Status

TAX = load_taxonomy()
FID = "a" * 64

FRAME = Frame(frame_id=FID, original=f"originals/{FID}.jpg", source_names=("flight/f1.jpg", "copy/f1.jpg"),
              width=640, height=480, taken_at="2026-05-01T10:00:00Z", position={"lat": 54.1, "lon": 10.2, "alt": 40.0},
              status=FrameStatus.PENDING, recorded_at="2026-05-01T10:05:00Z", predicted=False,
              extra={"weather": "fog"})
DET = Detection(det_id="d1", frame_id=FID, box=(10.0, 20.0, 110.0, 90.0), class_id=TAX.resolve("boat"), class_name="boat", score=0.75,
                kind=Kind.MERGED, status=Status.ACCEPTED, members=("r1", "r2"), class_scores={"boat": 0.75, "ship": 0.5},
                flagged=True, crop="crops/d1.jpg", tile=(0, 0, 320, 320), moved=True, split=False, split_from="d0",
                extra={"note": {"by": "ops", "text": "checked"}})


def _block_file(root) -> tuple:
    manifest = json.loads((root / "log.json").read_text())
    path = root / next(iter(manifest["segments"].values()))["file"]
    return path, json.loads(path.read_text())


def test_every_field_and_unknown_keys_of_a_hand_edited_log_survive_the_store_and_a_review(tmp_path):
    store = MissionStore.create(tmp_path / "m")
    with store.transaction() as tx:
        tx.add_frame(FRAME)
        tx.add_detections([DET])
    view = store.view()
    assert view.frame(FID) == FRAME and view.frames() == [FRAME] and view.page() == [FRAME]
    assert view.detection("d1") == DET and view.detections(FID) == [DET]

    # a hand edit (or a newer harvest) adds keys this harvest does not know
    path, tables = _block_file(store.root)
    (fkey,) = tables["frames"]
    (dkey,) = tables["detections"]
    tables["frames"][fkey]["camera_serial"] = "X-17"
    tables["detections"][dkey]["reviewer_hint"] = [1, 2]
    path.write_text(json.dumps(tables))
    view = MissionStore.open(store.root).view()
    assert view.frame(FID).extra == {"weather": "fog", "camera_serial": "X-17"}
    assert view.detection("d1").extra == {"note": {"by": "ops", "text": "checked"}, "reviewer_hint": [1, 2]}

    store = MissionStore.open(store.root)
    review.apply(store, review.relabel, "d1", TAX.resolve("ship"), TAX, user=LOCAL)  # a review writes the record back
    review.apply(store, review.accept_frame, FID, user=LOCAL)
    _, tables = _block_file(store.root)
    stored_det = next(iter(tables["detections"].values()))
    assert stored_det["reviewer_hint"] == [1, 2] and stored_det["note"] == {"by": "ops", "text": "checked"}
    assert stored_det["tile"] == [0, 0, 320, 320] and stored_det["moved"] is True and stored_det["split_from"] == "d0"
    assert next(iter(tables["frames"].values()))["camera_serial"] == "X-17"
    got = store.view().detection("d1")
    assert (got.class_name, got.status, got.members, got.class_scores) == (
        "ship", Status.RELABELLED, ("r1", "r2"), {"boat": 0.75, "ship": 0.5})
    review.apply(store, review.undo, user=LOCAL)
    review.apply(store, review.undo, user=LOCAL)  # undo rebuilds the record from the event, extra keys and all
    assert store.view().detection("d1").extra == {"note": {"by": "ops", "text": "checked"}, "reviewer_hint": [1, 2]}
    assert store.view().detection("d1").class_name == "boat"


def test_a_record_at_its_defaults_is_stored_as_before():
    """No new key at its default value: a log of today's records is no bigger than before."""
    det = Detection(det_id="d", frame_id=FID, box=(1.0, 2.0, 3.0, 4.0), class_id=0, class_name="boat", score=0.5,
                    kind=Kind.RAW)
    assert list(det.to_doc()) == ["det_id", "frame_id", "box", "class_id", "class_name", "score", "kind", "status",
                                  "members", "class_scores", "flagged", "crop"]
    assert Detection.from_doc(det.to_doc()) == det
    frame = Frame(frame_id=FID, original="o.jpg", source_names=("s.jpg",), width=4, height=3)
    assert list(frame.to_doc()) == ["frame_id", "original", "source_names", "width", "height", "taken_at", "position",
                                    "status", "recorded_at", "predicted"]
    assert Frame.from_doc(frame.to_doc()) == frame


def test_a_stored_doc_that_is_no_record_is_a_store_error(tmp_path):
    store = MissionStore.create(tmp_path / "m")
    with store.transaction() as tx:
        tx.add_frame(FRAME)
        tx.add_detections([DET])
    path, tables = _block_file(store.root)
    del next(iter(tables["detections"].values()))["box"]
    path.write_text(json.dumps(tables))
    with pytest.raises(StoreError, match="Detection d1: the record in the mission log is malformed"):
        MissionStore.open(store.root).view().detections(FID)
