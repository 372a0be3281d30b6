"""Review actions on a real recorded mission: each writes the store and an event, and undoes."""

from __future__ import annotations

import subprocess
import sys

import pytest

from harvest import review
from harvest.classes import load_taxonomy
from harvest.record import Recorder, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, write_frames

TAX = load_taxonomy()
BOAT, SHIP, BUOY, SWIMMER = (TAX.resolve(n) for n in ("boat", "ship", "buoy", "swimmer"))


@pytest.fixture
def mission(tmp_path):
    write_frames(tmp_path / "in", 3)
    store = MissionStore.create(tmp_path / "m")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "in")))
    return store


def first_frame(store):
    view = store.view()
    frame = view.frames()[0]
    return view, frame, review.open_boxes(view, frame["frame_id"])


def test_relabel_writes_the_store_and_an_event_visible_to_another_process(mission):
    view, frame, boxes = first_frame(mission)
    target = max(boxes, key=lambda d: len(d["members"]))
    review.apply(mission, review.relabel, target["det_id"], SHIP, TAX)
    code = (f"from harvest.store import MissionStore; v = MissionStore.open({str(mission.root)!r}).view(); "
            f"d = v.detection({target['det_id']!r}); print(d['class_name'], d['status'], v.events()[-1]['action'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["ship", "relabelled", "relabel"]
    event = mission.view().events()[-1]
    assert event["before"][target["det_id"]]["class_name"] == "boat"
    assert event["after"][target["det_id"]]["class_name"] == "ship"


def test_each_action_and_its_undo(mission):
    view, frame, boxes = first_frame(mission)
    fid = frame["frame_id"]
    merged = max(boxes, key=lambda d: len(d["members"]))
    lone = min(boxes, key=lambda d: len(d["members"]))
    snapshot = {d["det_id"]: d for d in mission.view().detections(fid)}

    review.apply(mission, review.move, lone["det_id"], [1, 2, 30, 40])
    assert mission.view().detection(lone["det_id"])["box"] == [1, 2, 30, 40]
    review.apply(mission, review.delete, lone["det_id"])
    assert mission.view().detection(lone["det_id"])["status"] == "rejected"
    added = review.apply(mission, review.add_box, fid, [50, 50, 80, 70], SWIMMER, TAX)
    new_id = added.put[0]["det_id"]
    assert mission.view().detection(new_id)["kind"] == "human"
    split = review.apply(mission, review.split, merged["det_id"])
    pieces = [d for d in split.put if d.get("split_from") == merged["det_id"]]
    assert sorted(p["members"][0] for p in pieces) == sorted(merged["members"])
    assert mission.view().detection(merged["det_id"])["status"] == "rejected"
    review.apply(mission, review.accept_frame, fid)
    view = mission.view()
    assert view.frame(fid)["status"] == "reviewed"
    assert all(d["status"] != "pending" for d in review.open_boxes(view, fid))

    for expected in ("accept", "split", "add", "delete", "move"):
        change = review.apply(mission, review.undo)
        undone = next(e for e in mission.view().events() if e["event_id"] == change.undoes)
        assert undone["action"] == expected and undone["undone_by"] == change.event["event_id"]
    view = mission.view()
    assert view.frame(fid)["status"] == "pending"
    assert {d["det_id"]: d for d in view.detections(fid)} == snapshot  # exactly as recorded
    with pytest.raises(review.ReviewError, match="nothing to undo"):
        review.apply(mission, review.undo)


def test_bad_actions_change_nothing(mission):
    view, frame, boxes = first_frame(mission)
    before = mission.log_path.read_bytes()
    raw = view.detections(frame["frame_id"], kind="raw")[0]
    for action, args, words in [
        (review.relabel, ("nope", BOAT, TAX), "no detection"),
        (review.relabel, (raw["det_id"], BOAT, TAX), "raw prediction"),
        (review.relabel, (boxes[0]["det_id"], 42, TAX), "outside"),
        (review.move, (boxes[0]["det_id"], [500, 500, 600, 600]), "empty inside"),
        (review.split, (min(boxes, key=lambda d: len(d["members"]))["det_id"],), "not a merge"),
        (review.accept_frame, ("f" * 64,), "no frame"),
    ]:
        with pytest.raises(review.ReviewError, match=words):
            review.apply(mission, action, *args)
    assert mission.log_path.read_bytes() == before


def test_bulk_relabel_from_the_gallery_is_one_event(mission):
    view = mission.view()
    boats = [d["det_id"] for d in view.detections(kind="merged") if d["class_name"] == "boat"]
    assert len(boats) == 3
    review.apply(mission, review.relabel, boats, BUOY, TAX)
    view = mission.view()
    assert {view.detection(d)["class_name"] for d in boats} == {"buoy"}
    assert [e["action"] for e in view.events()] == ["relabel"]
    review.apply(mission, review.undo)
    assert {mission.view().detection(d)["class_name"] for d in boats} == {"boat"}


def test_queue_puts_protected_merges_first_then_disagreement_then_low_scores(mission):
    view = mission.view()
    frames = [f["frame_id"] for f in view.frames()]
    # frame 2: make its merge involve a swimmer; frame 1 keeps boat/ship disagreement
    merged2 = max(review.open_boxes(view, frames[2]), key=lambda d: len(d["members"]))
    with mission.transaction() as tx:
        change = review.Change("test", (frames[2],), put=({**merged2, "class_scores": {"swimmer": 0.6, "boat": 0.4}},),
                               event={"event_id": "t", "action": "test", "frame_ids": [frames[2]]})
        tx.apply_change(change)
    queue = review.review_queue(mission.view(), TAX)
    assert queue[0].frame_id == frames[2] and queue[0].reason == "protected class in a merge"
    assert {q.reason for q in queue[1:]} == {"members disagree on the class"}
    review.apply(mission, review.accept_frame, frames[2])
    assert frames[2] not in [q.frame_id for q in review.review_queue(mission.view(), TAX)]
    assert len(review.review_queue(mission.view(), TAX, status=None)) == 3
    assert review.review_queue(mission.view(), TAX, cls="garbage") == []
