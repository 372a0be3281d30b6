"""Review actions on a real recorded mission: each writes the store and an event, and undoes; on both
backends of the store (a mission folder, and the same mission in the catalogue: the ``backend`` fixture)."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import pytest

from harvest import review
from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, write_frames

TAX = load_taxonomy()
BOAT, SHIP, BUOY, SWIMMER = (TAX.resolve(n) for n in ("boat", "ship", "buoy", "swimmer"))


@pytest.fixture
def mission(tmp_path, backend):
    write_frames(tmp_path / "in", 3)
    store = MissionStore.create(tmp_path / "m")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "in")))
    return backend(store)


def first_frame(store):
    view = store.view()
    frame = view.frames()[0]
    return view, frame, review.open_boxes(view, frame.frame_id)


def test_relabel_writes_the_store_and_an_event_visible_to_another_process(mission, backend):
    view, frame, boxes = first_frame(mission)
    target = max(boxes, key=lambda d: len(d.members))
    review.apply(mission, review.relabel, target.det_id, SHIP, TAX, user=LOCAL)
    code = (f"v = {backend.opener(mission)}.view(); "
            f"d = v.detection({target.det_id!r}); print(d.class_name, d.status, v.events()[-1]['action'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["ship", "relabelled", "relabel"]
    event = mission.view().events()[-1]
    assert event["before"][target.det_id]["class_name"] == "boat"
    assert event["after"][target.det_id]["class_name"] == "ship"


def test_each_action_and_its_undo(mission):
    view, frame, boxes = first_frame(mission)
    fid = frame.frame_id
    merged = max(boxes, key=lambda d: len(d.members))
    lone = min(boxes, key=lambda d: len(d.members))
    snapshot = {d.det_id: d for d in mission.view().detections(fid)}

    review.apply(mission, review.move, lone.det_id, [1, 2, 30, 40], user=LOCAL)
    assert mission.view().detection(lone.det_id).box == (1, 2, 30, 40)
    review.apply(mission, review.delete, lone.det_id, user=LOCAL)
    assert mission.view().detection(lone.det_id).status == "rejected"
    added = review.apply(mission, review.add_box, fid, [50, 50, 80, 70], SWIMMER, TAX, user=LOCAL)
    new_id = added.put[0].det_id
    assert mission.view().detection(new_id).kind == "human"
    split = review.apply(mission, review.split, merged.det_id, user=LOCAL)
    pieces = [d for d in split.put if d.split_from == merged.det_id]
    assert sorted(p.members[0] for p in pieces) == sorted(merged.members)
    assert mission.view().detection(merged.det_id).status == "rejected"
    review.apply(mission, review.accept_frame, fid, user=LOCAL)
    view = mission.view()
    assert view.frame(fid).status == "reviewed"
    assert all(d.status != "pending" for d in review.open_boxes(view, fid))

    for expected in ("accept", "split", "add", "delete", "move"):
        change = review.apply(mission, review.undo, user=LOCAL)
        undone = next(e for e in mission.view().events() if e["event_id"] == change.undoes)
        assert undone["action"] == expected and undone["undone_by"] == change.event["event_id"]
    view = mission.view()
    assert view.frame(fid).status == "pending"
    assert {d.det_id: d for d in view.detections(fid)} == snapshot  # exactly as recorded
    with pytest.raises(review.ReviewError, match="nothing to undo"):
        review.apply(mission, review.undo, user=LOCAL)


def test_bad_actions_change_nothing(mission):
    view, frame, boxes = first_frame(mission)
    before = view.state, view.events()
    raw = view.detections(frame.frame_id, kind="raw")[0]
    for action, args, words in [
        (review.relabel, ("nope", BOAT, TAX), "no detection"),
        (review.relabel, (raw.det_id, BOAT, TAX), "raw prediction"),
        (review.relabel, (boxes[0].det_id, 42, TAX), "outside"),
        (review.move, (boxes[0].det_id, [500, 500, 600, 600]), "empty inside"),
        (review.split, (min(boxes, key=lambda d: len(d.members)).det_id,), "not a merge"),
        (review.accept_frame, ("f" * 64,), "no frame"),
    ]:
        with pytest.raises(review.ReviewError, match=words):
            review.apply(mission, action, *args, user=LOCAL)
    after = mission.view()
    assert (after.state, after.events()) == before  # no commit: the same state


def test_bulk_relabel_from_the_gallery_is_one_event(mission):
    view = mission.view()
    boats = [d.det_id for d in view.detections(kind="merged") if d.class_name == "boat"]
    assert len(boats) == 3
    review.apply(mission, review.relabel, boats, BUOY, TAX, user=LOCAL)
    view = mission.view()
    assert {view.detection(d).class_name for d in boats} == {"buoy"}
    assert [e["action"] for e in view.events()] == ["relabel"]
    review.apply(mission, review.undo, user=LOCAL)
    assert {mission.view().detection(d).class_name for d in boats} == {"boat"}


def test_queue_puts_protected_merges_first_then_disagreement_then_low_scores(mission):
    view = mission.view()
    frames = [f.frame_id for f in view.frames()]
    # frame 2: make its merge involve a swimmer; frame 1 keeps boat/ship disagreement
    merged2 = max(review.open_boxes(view, frames[2]), key=lambda d: len(d.members))
    with mission.transaction() as tx:
        change = review.Change("test", (frames[2],), put=(replace(merged2, class_scores={"swimmer": 0.6, "boat": 0.4}),),
                               event={"event_id": "t", "action": "test", "frame_ids": [frames[2]]})
        tx.apply_change(change)
    queue = review.review_queue(mission, TAX)
    assert queue[0].frame_id == frames[2] and review.RISK_LABELS[queue[0].risk] == "protected class in a merge"
    assert {review.RISK_LABELS[q.risk] for q in queue[1:]} == {"members disagree on the class"}
    review.apply(mission, review.accept_frame, frames[2], user=LOCAL)
    assert frames[2] not in [q.frame_id for q in review.review_queue(mission, TAX)]
    assert len(review.review_queue(mission, TAX, status=None)) == 3
    assert review.review_queue(mission, TAX, cls="garbage") == []


def test_only_a_frame_with_a_low_scoring_prediction_is_labelled_low_score(mission):
    """ClusterDetector's lone box scores 0.2 (low); once it is gone the frame has nothing flagged."""
    view = mission.view()
    frame = view.frames()[0].frame_id
    boxes = review.open_boxes(view, frame)
    lone = next(d for d in boxes if len(d.members) == 1)
    cluster = next(d for d in boxes if len(d.members) > 1)
    review.apply(mission, review.delete, lone.det_id, user=LOCAL)
    review.apply(mission, review.relabel, cluster.det_id, BOAT, TAX, user=LOCAL)
    with mission.transaction() as tx:  # the cluster's members agree now: no disagreement left
        tx.apply_change(review.Change("test", (frame,), put=(replace(tx.detection(cluster.det_id),
                                                                      class_scores={"boat": 0.6}),),
                                      event={"event_id": "t2", "action": "test", "frame_ids": [frame]}))
    item = next(q for q in review.review_queue(mission, TAX) if q.frame_id == frame)
    assert review.RISK_LABELS[item.risk] == "nothing flagged" and item.score == 0.6
    second = mission.view().frames()[1].frame_id
    agreed = next(d for d in review.open_boxes(mission.view(), second) if len(d.members) > 1)
    with mission.transaction() as tx:  # the second frame keeps its 0.2 lone box
        tx.apply_change(review.Change("test", (second,), put=(replace(agreed, class_scores={"boat": 0.6}),),
                                      event={"event_id": "t3", "action": "test", "frame_ids": [second]}))
    reasons = {q.frame_id: review.RISK_LABELS[q.risk] for q in review.review_queue(mission, TAX)}
    assert reasons[second] == "low score"
    assert list(reasons.values()).count("members disagree on the class") == 1
    review.apply(mission, review.add_box, frame, [1, 1, 20, 20], SWIMMER, TAX, user=LOCAL)  # a human box: never low score
    item = next(q for q in review.review_queue(mission, TAX) if q.frame_id == frame)
    assert review.RISK_LABELS[item.risk] == "nothing flagged"


def test_splitting_a_merge_on_a_reviewed_frame_sends_the_frame_back_to_the_queue(mission):
    """The split boxes are predictions nobody confirmed: they are no labels until someone looks."""
    frame = mission.view().frames()[0].frame_id
    cluster = next(d for d in review.open_boxes(mission.view(), frame) if len(d.members) > 1)
    review.apply(mission, review.accept_frame, frame, user=LOCAL)
    assert mission.view().frame(frame).status == "reviewed"
    review.apply(mission, review.split, cluster.det_id, user=LOCAL)
    assert mission.view().frame(frame).status == "pending"
    assert frame in [q.frame_id for q in review.review_queue(mission, TAX)]
    review.apply(mission, review.undo, user=LOCAL)
    assert mission.view().frame(frame).status == "reviewed"
