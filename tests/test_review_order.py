"""The learned review order on real missions: real SeaDronesSee frames recorded with the bundled
real-footage model at imgsz 320 (the demo model, trained on synthetic scenes, finds 2 boxes in 14 of
these frames), reviewed through harvest.review actions. The bundled model's prior on a fresh mission
and the workspace's own model taking over from it, the fallback to the heuristic for a model without
a prior or with a broken one, a refit changing the order, a near-identical neighbour moving back once
its group is reviewed, the correction-counting rules, the claims, and ``harvest queue``."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harvest import review
from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.onboard.detect import source_card
from harvest.onboard.options import RecordOptions
from harvest.onboard.run import RecordRun, record
from harvest.resources import DEMO_WEIGHTS, REAL_WEIGHTS
from harvest.review import prior as priors
from harvest.review.order import MIN_REVIEWED, count_corrections, fit_order, training_rows
from harvest.store import MissionStore
from harvest.store.claims import claim_first
from harvest.store.features import FEATURES
from harvest.types import FrameStatus

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
FRAMES = 25


@pytest.fixture(scope="module")
def recorded_mission(realdata, tmp_path_factory) -> Path:
    """25 real SeaDronesSee frames (1920x1080): the first three in name order (one video's
    neighbours) and every seventh, recorded with models/harvest-sds.pt at imgsz 320 (about 12 s)."""
    base = tmp_path_factory.mktemp("order")
    src = base / "frames"
    src.mkdir()
    names = sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))
    for p in names[:3] + names[10::7]:
        shutil.copy(p, src)
    root = base / "ws" / "missions" / "flight"
    record(RecordRun(source=str(src), mission_root=root, model=REAL_WEIGHTS), RecordOptions(imgsz=320, tile=0), TAX)
    return root


@pytest.fixture
def store(recorded_mission, tmp_path) -> MissionStore:
    """A copy of the recorded mission this test may change."""
    root = tmp_path / "ws" / "missions" / "flight"
    shutil.copytree(recorded_mission, root)
    return MissionStore.open(root)


def boxes_of(store, frame_id):
    return review.open_boxes(store.view(), frame_id)


def review_frame(store, frame_id, *, delete: int = 0, add: int = 0) -> None:
    """Delete the first ``delete`` boxes, draw ``add`` boxes, accept."""
    dets = boxes_of(store, frame_id)
    if delete and dets:
        review.apply(store, review.delete, [d.det_id for d in dets[:delete]], user=LOCAL)
    for k in range(add):
        review.apply(store, review.add_box, frame_id, [10 + 40 * k, 10, 40 + 40 * k, 40], 0, TAX, user=LOCAL)
    review.apply(store, review.accept_frame, frame_id, user=LOCAL)


def test_frames_store_their_group_and_features_as_recorded(store):
    rows = store.view().digest_rows()
    assert len(rows) == FRAMES
    assert all(len(r["feat"]) == len(FEATURES) and r.get("group") for r in rows)
    frames = {f.frame_id: f for f in store.view().frames()}
    assert all(frames[r["frame_id"]].group == r["group"] for r in rows)
    assert len({r["group"] for r in rows}) < FRAMES  # one video's neighbouring frames share one
    before = {r["frame_id"]: r["feat"] for r in rows}
    fid = next(r["frame_id"] for r in rows if len(r["open"]) >= 2)
    dets = boxes_of(store, fid)
    review.apply(store, review.relabel, dets[0].det_id, 1 if dets[0].class_id != 1 else 0, TAX, user=LOCAL)
    review.apply(store, review.move, dets[1].det_id, [5, 5, 300, 300], user=LOCAL)
    review.apply(store, review.delete, [dets[0].det_id], user=LOCAL)
    review_frame(store, fid)
    assert {r["frame_id"]: r["feat"] for r in store.view().digest_rows()} == before  # review changes none of it


def test_a_fresh_mission_is_ordered_by_its_model_s_prior_and_each_entry_says_so(store):
    entry = source_card(REAL_WEIGHTS)[priors.CARD_KEY]  # the card names the shipped prior, and its sha256
    prior = priors.load_prior(REAL_WEIGHTS.parent / entry["file"], entry["sha256"])
    items = review.review_queue(store, TAX)
    assert len(items) == FRAMES and all(q.expected_corrections is not None for q in items)
    assert all(q.reason.startswith("learned order (prior of harvest-sds.pt) · expected ") for q in items)
    feat = {r["frame_id"]: r["feat"] for r in store.view().digest_rows()}
    expected = prior.predict(np.array([feat[q.frame_id] for q in items])).sum(axis=1)
    assert [q.expected_corrections for q in items] == pytest.approx(expected.tolist())
    assert [q.priority for q in items] == sorted((q.priority for q in items), reverse=True)
    heuristic = review.review_queue(store, TAX, prior=False)  # what the queue was before the prior
    assert all(q.expected_corrections is None for q in heuristic)
    assert heuristic[0].reason == (f"heuristic order (0 reviewed frames; the learned order needs {MIN_REVIEWED}): "
                                   f"{review.RISK_LABELS[heuristic[0].risk]}")
    assert entry["fitted_on"]["frames"] > 100 and "test half" in entry["fitted_on"]["excluded"]


def test_the_workspace_s_own_model_takes_over_from_the_prior_at_min_reviewed(store):
    rows = store.view().digest_rows()
    for k, r in enumerate(rows[:5]):
        review_frame(store, r["frame_id"], delete=k % 2, add=1)
    before = review.review_queue(store, TAX, min_reviewed=6)
    assert all(q.reason.startswith("learned order (prior of harvest-sds.pt) · ") for q in before)
    review_frame(store, rows[5]["frame_id"], add=2)
    after = review.review_queue(store, TAX, min_reviewed=6)
    assert len(after) == FRAMES - 6 and all(q.reason.startswith("expected ") for q in after)  # its own fit now
    prior_of = {q.frame_id: q.expected_corrections for q in before}
    assert {q.frame_id: q.expected_corrections for q in after} != {q.frame_id: prior_of[q.frame_id] for q in after}


def test_a_model_without_a_prior_falls_back_to_the_heuristic_and_says_so(realdata, tmp_path):
    src = tmp_path / "frames"
    src.mkdir()
    for p in sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))[:3]:
        shutil.copy(p, src)
    store, _ = record(RecordRun(source=str(src), mission_root=tmp_path / "ws" / "missions" / "demo", model=DEMO_WEIGHTS),
                      RecordOptions(imgsz=320, tile=0), TAX)
    assert not (DEMO_WEIGHTS.parent / "harvest-demo.order.json").exists()  # the demo model ships no prior
    items = review.review_queue(store, TAX)
    assert [q.frame_id for q in items] == [q.frame_id for q in review.review_queue(store, TAX, prior=False)]
    assert all(q.expected_corrections is None for q in items)
    assert items[0].reason == (f"heuristic order (no prior for harvest-demo.pt; 0 reviewed frames, the learned order "
                               f"needs {MIN_REVIEWED}): {review.RISK_LABELS[items[0].risk]}")
    assert priors.prior_for({}).why == "no model recorded this mission, so it has no prior"  # an ingested one


def test_a_corrupted_or_mismatched_prior_falls_back_with_a_warning_naming_the_file(store, tmp_path, monkeypatch, caplog):
    """The queue never stops a review over a broken prior: the heuristic, a reason and a logged warning
    that name the file; load_prior itself raises PriorError naming it."""
    models = tmp_path / "models"
    models.mkdir()
    card = json.loads(REAL_WEIGHTS.with_suffix(".json").read_text())
    prior_file = models / card[priors.CARD_KEY]["file"]
    good = (REAL_WEIGHTS.parent / prior_file.name).read_bytes()
    prior_file.write_bytes(good[:-200] + b"x" * 200)  # damaged: its sha256 is not the card's any more
    (models / "harvest-sds.json").write_text(json.dumps(card))
    monkeypatch.setattr(priors, "shipped_models", lambda: models)
    with pytest.raises(priors.PriorError, match=f"{prior_file}: sha256 .* its model card names"):
        priors.load_prior(prior_file, card[priors.CARD_KEY]["sha256"])
    with caplog.at_level("WARNING", logger="harvest.review"):
        items = review.review_queue(store, TAX)
    assert items[0].reason.startswith("heuristic order (the prior of harvest-sds.pt cannot be used: "
                                      "harvest-sds.order.json, see the log; 0 reviewed frames, the learned order needs")
    assert [q.frame_id for q in items] == [q.frame_id for q in review.review_queue(store, TAX, prior=False)]
    assert str(prior_file) in caplog.text and "make prior" in caplog.text
    doc = json.loads(good)  # intact, but fitted with other features than harvest computes now
    doc["features"] = doc["features"][:-1]
    prior_file.write_text(json.dumps(doc))
    with pytest.raises(priors.PriorError, match=f"{prior_file}: fitted with features .* `make prior` fits it again"):
        priors.load_prior(prior_file)


def test_a_prior_file_predicts_what_its_scikit_learn_fit_predicts(store, tmp_path):
    rows = store.view().digest_rows()
    for k, r in enumerate(rows[:12]):
        review_frame(store, r["frame_id"], delete=len(r["open"]) if k % 3 == 0 else 0, add=k % 2)
    x, y = training_rows([store.view()])
    fit = fit_order(x, y)
    path = tmp_path / "m.order.json"
    sha = priors.write_prior(path, fit, fitted_on={"frames": len(x)})
    loaded = priors.load_prior(path, sha)
    pending = np.array([r["feat"] for r in rows[12:]])
    assert np.array_equal(loaded.predict(pending), fit.predict(pending))
    assert json.loads(path.read_text())["format"] == priors.FORMAT  # plain JSON: nothing in it runs


def test_corrections_count_once_per_box_and_action_and_not_accepts_or_undone_actions(store):
    fid = next(r["frame_id"] for r in store.view().digest_rows() if len(r["open"]) >= 4)
    a, b, c, d = boxes_of(store, fid)[:4]
    other = 1 if a.class_id != 1 else 0
    review.apply(store, review.relabel, a.det_id, other, TAX, user=LOCAL)
    review.apply(store, review.relabel, a.det_id, 2 if other != 2 else 3, TAX, user=LOCAL)  # the same box again: once
    review.apply(store, review.relabel, b.det_id, b.class_id, TAX, user=LOCAL)  # to its own class: no correction
    review.apply(store, review.move, a.det_id, [1, 1, 200, 120], user=LOCAL)
    review.apply(store, review.delete, [c.det_id, d.det_id], user=LOCAL)  # one event, two boxes
    review.apply(store, review.add_box, fid, [10, 10, 60, 60], 0, TAX, user=LOCAL)
    review.apply(store, review.undo, user=LOCAL)  # the add is taken back
    review.apply(store, review.accept_frame, fid, user=LOCAL)
    assert count_corrections(store.view()) == {fid: {"relabel": 1, "move": 1, "delete": 2}}


def test_the_corrections_tallied_as_the_trail_grows_are_the_whole_trail_s(store, backend):
    """count_corrections reads only the events since its last call (an undo taking back an event read
    before, a box corrected twice, a second process's reviews): after every action it says what the
    whole trail says, on both backends."""
    from harvest.review.order import corrections_in

    mission = backend(store)
    other = backend.reopen(mission)  # another process's reviews, read by this one's tally
    fids = [r["frame_id"] for r in mission.view().digest_rows() if len(r["open"]) >= 2][:2]
    a, b = boxes_of(mission, fids[0])[:2]
    c = boxes_of(mission, fids[1])[0]

    def whole(view):
        out = {}
        for frame_id, _, action in corrections_in(view.events()):
            out.setdefault(frame_id, {}).setdefault(action, 0)
            out[frame_id][action] += 1
        return out

    steps = [(mission, review.relabel, (a.det_id, (a.class_id + 1) % 4, TAX)),
             (other, review.relabel, (a.det_id, (a.class_id + 2) % 4, TAX)),  # the same box again: once
             (mission, review.move, (b.det_id, [1, 1, 90, 90])),
             (mission, review.undo, ()),  # the move, read before, taken back
             (other, review.delete, ([c.det_id],)),
             (mission, review.undo, ()),  # the delete, another process's
             (other, review.undo, ()),  # the second relabel: the first still corrects the box
             (other, review.accept_frame, (fids[1],)),
             (mission, review.undo, ()),  # the accept: no correction either way
             (mission, review.undo, ())]  # the first relabel: nothing corrected is left
    seen = []
    for who, action, args in steps:
        review.apply(who, action, *args, user=LOCAL)
        view = mission.view()
        got = {fid: dict(c) for fid, c in count_corrections(view).items()}
        assert got == whole(view)
        seen.append(got)
    relabelled = {fids[0]: {"relabel": 1}}
    assert seen[0] == seen[1] == seen[3] == seen[5] == seen[6] == seen[7] == seen[8] == relabelled
    assert seen[2] == {fids[0]: {"relabel": 1, "move": 1}}
    assert seen[4] == {**relabelled, fids[1]: {"delete": 1}}
    assert seen[9] == {}


def test_the_events_after_one_are_the_trail_behind_it_and_none_for_an_event_it_lacks(store, backend):
    """events_after, which the tally reads: on both backends the trail's tail behind any of its events
    (an undo's mark made as far as the undo is in that tail), [] after the newest, None for an id the
    trail lacks (the tally then counts the whole trail again)."""
    mission = backend(store)
    fid = next(r["frame_id"] for r in mission.view().digest_rows() if r["open"])
    box = boxes_of(mission, fid)[0]
    review.apply(mission, review.relabel, box.det_id, (box.class_id + 1) % 4, TAX, user=LOCAL)
    review.apply(mission, review.accept_frame, fid, user=LOCAL)
    review.apply(mission, review.undo, user=LOCAL)
    view = mission.view()
    trail = view.events()
    assert len(trail) == 3 and trail[1].get("undone_by") == trail[2]["event_id"]
    for k, event in enumerate(trail):
        tail = view.events_after(event["event_id"])
        assert [e["event_id"] for e in tail] == [e["event_id"] for e in trail[k + 1:]]
        assert all(e.get("undone_by") == trail[2]["event_id"] for e in tail if e["event_id"] == trail[1]["event_id"])
    assert view.events_after(trail[-1]["event_id"]) == []
    assert view.events_after("no-such-event") is None


def test_a_refit_after_new_reviews_changes_the_order(store):
    rows = store.view().digest_rows()
    by_boxes = sorted(rows, key=lambda r: len(r["open"]))
    few, many = by_boxes[:3], by_boxes[-3:]
    for r in many:  # first: the busy frames are the ones with false alarms
        review_frame(store, r["frame_id"], delete=len(r["open"]))
    for r in few:
        review_frame(store, r["frame_id"])
    first = review.review_queue(store, TAX, min_reviewed=6)
    assert all(q.expected_corrections is not None for q in first)
    assert first[0].reason.startswith("expected ")
    pending = [q.frame_id for q in first]
    # then the quiet frames turn out to hide missed objects, and the busy ones to be right
    middle = by_boxes[3:-3]
    for r in middle[:2]:
        review_frame(store, r["frame_id"], add=4)
    for r in middle[-2:]:
        review_frame(store, r["frame_id"])
    second = review.review_queue(store, TAX, min_reviewed=6)
    still = [q.frame_id for q in second]
    assert [f for f in pending if f in still] != still
    assert {q.frame_id: q.expected_corrections for q in first if q.frame_id in still} != {
        q.frame_id: q.expected_corrections for q in second}


def test_one_frame_of_a_near_identical_group_reviewed_moves_its_neighbours_back(store):
    rows = store.view().digest_rows()
    groups = {}
    for r in rows:
        groups.setdefault(r["group"], []).append(r["frame_id"])
    group = next(g for g, members in groups.items() if len(members) >= 2)
    outside = [r for r in rows if r["group"] != group][:6]
    for k, r in enumerate(outside):
        review_frame(store, r["frame_id"], delete=k % 3, add=k % 2)
    before = review.review_queue(store, TAX, min_reviewed=6)
    ahead = next(q for q in before if q.group == group)  # the group's frame queued first
    assert ahead.priority == pytest.approx(ahead.expected_corrections)
    neighbour = next(q for q in before if q.group == group and q.frame_id != ahead.frame_id)
    assert neighbour.priority == pytest.approx(neighbour.expected_corrections * 0.5)  # not two of a group in a row
    review_frame(store, neighbour.frame_id)
    after = {q.frame_id: q for q in review.review_queue(store, TAX, min_reviewed=6)}
    moved = after[ahead.frame_id]
    assert moved.priority == pytest.approx(moved.expected_corrections * 0.5)
    assert "1 near-identical frame reviewed" in moved.reason
    order = list(after)
    assert order.index(ahead.frame_id) > [q.frame_id for q in before if q.frame_id in after].index(ahead.frame_id)


def test_each_reviewer_s_queue_leaves_out_frames_others_claimed(store):
    first = review.review_queue(store, TAX)
    assert claim_first(store, "alice", [first[0].frame_id]) == first[0].frame_id
    mine = review.review_queue(store, TAX, user="bob")
    assert first[0].frame_id not in [q.frame_id for q in mine]
    assert [q.frame_id for q in review.review_queue(store, TAX, user="alice")] == [q.frame_id for q in first]


def test_harvest_queue_lists_the_order_as_json(store):
    for r in store.view().digest_rows()[:MIN_REVIEWED]:
        review_frame(store, r["frame_id"], delete=1)
    ws = store.root.parent.parent
    out = subprocess.run([sys.executable, "-m", "harvest.cli", "queue", "--mission", "flight", "--workspace", str(ws),
                          "--budget", "3", "--json"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    items = json.loads(out.stdout)
    pending = {f.frame_id for f in store.view().frames(FrameStatus.PENDING)}
    assert len(items) == 3 and all(i["frame_id"] in pending for i in items)
    assert all(isinstance(i["expected_corrections"], float) and i["reason"].startswith("expected ") for i in items)
    assert [i["expected_corrections"] for i in items] == sorted((i["expected_corrections"] for i in items), reverse=True) \
        or len({i["group"] for i in items}) < 3
    bad = subprocess.run([sys.executable, "-m", "harvest.cli", "queue", "--mission", "nowhere", "--workspace", str(ws)],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert bad.returncode == 2 and "nowhere" in bad.stderr


def test_the_app_s_background_refit_runs_at_most_once_a_while(store, monkeypatch):
    """refit="background" answers from the last fit at once; while reviews keep changing the state, a
    new fit starts at most once every REFIT_EVERY_S (a team's pace kept a core busy fitting)."""
    import threading

    from harvest.review import order

    ids = [r["frame_id"] for r in store.view().digest_rows()]
    for fid in ids[:MIN_REVIEWED]:
        review_frame(store, fid, delete=1)
    first, _ = order.fitted([store.view()], refit="wait")
    started = []
    real = threading.Thread

    def counted(*args, **kwargs):
        if kwargs.get("name") == "harvest-review-order-fit":
            started.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(order.threading, "Thread", counted)
    monkeypatch.setattr(order, "REFIT_EVERY_S", 3600.0)
    for fid in ids[MIN_REVIEWED:MIN_REVIEWED + 3]:  # three new states within the window: one fit
        review_frame(store, fid, delete=1)
        model, reviewed = order.fitted([store.view()], refit="background")
        assert model is not None and reviewed >= MIN_REVIEWED
    assert len(started) == 1
    monkeypatch.setattr(order, "REFIT_EVERY_S", 0.0)  # the window over: the next state is fitted again
    while order._RUNNING:
        threading.Event().wait(0.05)
    review_frame(store, ids[MIN_REVIEWED + 3], delete=1)
    order.fitted([store.view()], refit="background")
    assert len(started) == 2
    assert first is not None
