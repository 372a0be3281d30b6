"""Tracks on real video frames: linked within a sequence only, reviewed in one action each (through
review.apply, with roles, the stale check and undo), never undone by a recompute; proposals are no
labels until a person confirms them. The track actions and a recompute run on both backends of the
store (``on_both``: the folder, and the same mission in the catalogue).

The frames are the shared SeaDronesSee's (ten consecutive frames of one North Sea video and three of
another video), recorded by a stand-in that fires each frame's ground-truth boxes (tests.helpers
.LabelDetector): real pixels, objects that really move, known boxes."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from harvest import review
from harvest.accounts import LOCAL, User
from harvest.classes import load_taxonomy
from harvest.dataset.export import label_boxes
from harvest.review.tracker import TrackerSettings
from harvest.review.tracks import assign_tracks, group_frame_ids, mission_tracks, track_detections, track_of
from harvest.store import MissionStore
from harvest.types import Kind, Status
from tests.helpers import record_real

TAX = load_taxonomy()
VIDEO = [f"{n}.jpg" for n in range(13925, 13935)]  # NorthSea_Sat_Z30_DJI003, consecutive
OTHER = ["12046.jpg", "12047.jpg", "12048.jpg"]  # NorthSea_Thu_DJI_0108: another video
VIEWER = User("vera", "viewer")
REVIEWER = User("rex", "reviewer")


def record(realdata, tmp_path, names=VIDEO + OTHER):
    return record_real(realdata, tmp_path, [n.rsplit(".", 1)[0] for n in names], mission="video")


@pytest.fixture(scope="module")
def recorded(realdata, tmp_path_factory):
    """The two videos recorded and linked once; each test reviews a copy of its own."""
    store = record(realdata, tmp_path_factory.mktemp("tracks"))
    assign_tracks(store)
    return store.root.parent.parent


@pytest.fixture
def video(recorded, tmp_path):
    shutil.copytree(recorded, tmp_path / "ws")
    return MissionStore.open(tmp_path / "ws" / "missions" / "video")


@pytest.fixture
def on_both(video, backend):
    """The video mission on the backend of the run (the folder, or synced into the catalogue)."""
    return backend(video)


def seen_track(store, track_id):
    """What the track's strip shows: its frames and boxes as they are now."""
    view = store.view()
    dets = track_detections(view, track_of(view, track_id))
    return review.Seen.of({d.frame_id for d in dets}, dets)


def longest(store):
    return mission_tracks(store.view())[0]


def test_tracks_link_one_video_s_frames_and_never_cross_sequences(video):
    view = video.view()
    group_of = {f.frame_id: f.group for f in view.frames()}
    assert len(set(group_of.values())) == 2  # the two videos are two sequences
    tracks = mission_tracks(view)
    assert tracks and tracks[0].frames >= 8  # a swimmer seen across most of the ten frames
    for t in tracks:
        assert len({group_of[b.frame_id] for b in t.boxes}) == 1
        assert len({b.frame_id for b in t.boxes}) == len(t.boxes)  # one box a frame
    every = {d.det_id for d in view.detections() if d.kind == Kind.MERGED}
    assert every == {b.det_id for t in tracks for b in t.boxes}  # each box is in exactly one track
    assert all(a.frames >= b.frames for a, b in zip(tracks, tracks[1:], strict=False))  # longest first


def test_each_track_action_is_one_event_and_undoes_whole(on_both):
    track = longest(on_both)
    before = {d.det_id: d for d in track_detections(on_both.view(), track)}
    events = len(on_both.view().events())
    for action, args, check in (
        (review.confirm_track, (), lambda d: d.status == Status.ACCEPTED),
        (review.relabel_track, (TAX.resolve("buoy"), TAX), lambda d: d.class_name == "buoy"
         and d.status == Status.RELABELLED),
        (review.delete_track, (), lambda d: d.status == Status.REJECTED),
    ):
        review.apply(on_both, action, track.track_id, *args, user=REVIEWER, seen=seen_track(on_both, track.track_id))
        view = on_both.view()
        assert all(check(view.detection(d)) for d in before)
        assert len(view.events()) == events + 1 and view.events()[-1]["user"] == "rex"
        review.apply(on_both, review.undo, user=REVIEWER)
        view = on_both.view()
        assert {d: view.detection(d) for d in before} == before  # the whole track back as it was
        events += 2


def test_split_cuts_a_track_in_two_and_undo_joins_it_again(on_both):
    track = longest(on_both)
    cut = track.boxes[len(track.boxes) // 2]
    change = review.apply(on_both, review.split_track, track.track_id, cut.frame_id, user=LOCAL,
                          seen=seen_track(on_both, track.track_id))
    view = on_both.view()
    first, second = track_of(view, track.track_id), track_of(view, change.event["new_track_id"])
    assert [b.det_id for b in first.boxes + second.boxes] == [b.det_id for b in track.boxes]
    assert second.boxes[0].frame_id == cut.frame_id
    with pytest.raises(review.ReviewError, match="nothing before it"):
        review.apply(on_both, review.split_track, second.track_id, cut.frame_id, user=LOCAL)
    review.apply(on_both, review.undo, user=LOCAL)
    assert [b.det_id for b in track_of(on_both.view(), track.track_id).boxes] == [b.det_id for b in track.boxes]


def test_a_viewer_changes_no_track_and_a_stale_strip_is_refused(on_both):
    track = longest(on_both)
    seen = seen_track(on_both, track.track_id)
    with pytest.raises(review.AccessDenied):
        review.apply(on_both, review.confirm_track, track.track_id, user=VIEWER, seen=seen)
    short = review.Seen.of(seen.frame_ids, seen.boxes[:-1])  # the tracker added a box after the strip was drawn
    with pytest.raises(review.StaleEdit):
        review.apply(on_both, review.confirm_track, track.track_id, user=REVIEWER, seen=short)
    moved = review.Seen.of(seen.frame_ids, (*seen.boxes[:-1], replace(seen.boxes[-1], class_name="boat")))
    with pytest.raises(review.StaleEdit):
        review.apply(on_both, review.delete_track, track.track_id, user=REVIEWER, seen=moved)
    assert all(d.status == Status.PENDING for d in track_detections(on_both.view(), track))  # nothing written


def test_recomputing_tracks_keeps_every_review(on_both):
    tracks = mission_tracks(on_both.view())
    confirmed, split = tracks[0], tracks[1]
    review.apply(on_both, review.confirm_track, confirmed.track_id, user=LOCAL, seen=seen_track(on_both, confirmed.track_id))
    cut = split.boxes[len(split.boxes) // 2].frame_id
    new = review.apply(on_both, review.split_track, split.track_id, cut, user=LOCAL,
                       seen=seen_track(on_both, split.track_id)).event["new_track_id"]
    other = next(d for d in on_both.view().detections() if d.kind == Kind.MERGED and d.track_id
                 not in (confirmed.track_id, split.track_id, new))
    review.apply(on_both, review.relabel, other.det_id, TAX.resolve("boat"), TAX, user=LOCAL)
    before = {d.det_id: d for d in on_both.view().detections()}
    for settings in (TrackerSettings(), TrackerSettings(kind="ocsort", match=0.5), TrackerSettings(kind="botsort")):
        assign_tracks(on_both, settings)
        after = {d.det_id: d for d in on_both.view().detections()}
        for det_id, d in before.items():
            a = after[det_id]
            assert (a.status, a.class_name, a.box, a.kind) == (d.status, d.class_name, d.box, d.kind)
            if d.status != Status.PENDING or d.track_fixed:
                assert a.track_id == d.track_id  # reviewed, or its track set by a person: kept
    view = on_both.view()
    assert [b.det_id for b in track_of(view, confirmed.track_id).boxes] == [b.det_id for b in confirmed.boxes]
    assert {b.det_id for b in track_of(view, new).boxes} | {b.det_id for b in track_of(view, split.track_id).boxes} \
        == {b.det_id for b in split.boxes}  # the split stays split


def test_a_mission_recorded_before_tracks_gets_them(realdata, tmp_path):
    store = record(realdata, tmp_path, VIDEO[:4])
    assert not any(d.track_id for d in store.view().detections())
    run = assign_tracks(store, only_missing=True)
    assert run.sequences == 1 and run.changed > 0
    again = assign_tracks(store, only_missing=True)
    assert again.sequences == 0 and again.changed == 0  # opened again: no tracker run


def test_proposals_are_no_labels_until_a_person_confirms_them(video):
    view = video.view()
    frames = [f for f in sorted(view.frames(), key=lambda f: f.source_names[0]) if Path(f.source_names[0]).name in VIDEO]
    track = longest(video)
    det = view.detection(track.boxes[0].det_id)  # "missed": the object a person draws on the first frame
    review.apply(video, review.delete_track, track.track_id, user=LOCAL, seen=seen_track(video, track.track_id))
    drawn = review.apply(video, review.add_box, det.frame_id, det.box, det.class_id, TAX, user=LOCAL).put[0]
    proposals = review.carry(video, det.frame_id, det.box)
    assert len(proposals) >= 3 and all(p.frame_id != det.frame_id for p in proposals)
    truth = {b.frame_id: video.view().detection(b.det_id).box for b in track.boxes}
    import numpy as np

    from harvest.geometry import iou_matrix
    hits = [float(iou_matrix(np.asarray([p.box]), np.asarray([truth[p.frame_id]]))[0, 0]) for p in proposals
            if p.frame_id in truth]
    assert np.median(hits) >= 0.5  # it follows the object
    stored = {d.det_id for d in video.view().detections()}
    for f in frames:
        review.apply(video, review.accept_frame, f.frame_id, user=LOCAL)
    labelled = {d.det_id for f in frames for d in label_boxes(video.view(), f.frame_id)}
    assert labelled == {drawn.det_id} | {d.det_id for f in frames for d in review.open_boxes(video.view(), f.frame_id)}
    assert len(stored) == len({d.det_id for d in video.view().detections()})  # nothing was written for them

    keep = proposals[:-1]  # the person removed one from the strip before confirming
    with pytest.raises(review.StaleEdit):  # a proposal on a frame the strip did not show
        review.apply(video, review.confirm_proposals, keep, det.class_id, TAX, drawn=drawn.det_id, user=LOCAL,
                     seen=review.Seen.of([det.frame_id], []))
    change = review.apply(video, review.confirm_proposals, keep, det.class_id, TAX, drawn=drawn.det_id, user=LOCAL,
                          seen=review.Seen.of([det.frame_id, *(p.frame_id for p in keep)], [drawn]))
    view = video.view()
    made = [d for d in change.put if d.det_id != drawn.det_id]
    assert len(made) == len(keep) and all(d.kind == Kind.HUMAN and d.status == Status.ACCEPTED for d in made)
    assert len({d.track_id for d in change.put}) == 1 and view.detection(drawn.det_id).track_id == made[0].track_id
    labelled = {d.det_id for f in frames for d in label_boxes(view, f.frame_id)}
    assert {d.det_id for d in made} <= labelled and proposals[-1].frame_id not in {d.frame_id for d in made}
    review.apply(video, review.undo, user=LOCAL)
    assert not any(video.view().detection(d.det_id) for d in made)


def test_interpolation_between_two_drawn_boxes(video):
    view = video.view()
    track = longest(video)
    a, b = track.boxes[0], track.boxes[-1]
    between = review.between(view, (a.frame_id, view.detection(a.det_id).box), (b.frame_id, view.detection(b.det_id).box))
    ids = group_frame_ids(view, view.frame(a.frame_id).group)
    assert [p.frame_id for p in between] == ids[ids.index(a.frame_id) + 1: ids.index(b.frame_id)]  # every frame between
    first, last = view.detection(a.det_id).box, view.detection(b.det_id).box
    mid = between[len(between) // 2]
    t = mid.offset / (b.position - a.position)
    assert mid.box == pytest.approx(tuple(x + (y - x) * t for x, y in zip(first, last, strict=True)))


def test_harvest_tracks_lists_them_as_json(video):
    ws = video.root.parent.parent
    out = subprocess.run([sys.executable, "-m", "harvest.cli", "tracks", "--mission", "video", "--workspace", str(ws),
                          "--json"], capture_output=True, text=True, check=True).stdout
    listed = json.loads(out)
    assert listed and set(listed[0]) >= {"track_id", "class_name", "frames", "boxes"}
    assert listed[0]["frames"] == len(listed[0]["boxes"]) == longest(video).frames
    view = video.view()
    order = {f.frame_id: k for k, f in enumerate(sorted(view.frames(), key=lambda f: f.source_names[0]))}
    positions = [order[b["frame_id"]] for b in listed[0]["boxes"]]
    assert positions == sorted(positions)  # frame order
    bad = subprocess.run([sys.executable, "-m", "harvest.cli", "tracks", "--mission", "nowhere", "--workspace", str(ws)],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "nowhere" in bad.stderr


def test_the_camera_s_shift_between_real_video_frames_is_found_from_the_pictures(realdata):
    """Phase correlation on the reduced frames (what BoT-SORT is fed) puts each true box of one frame
    within 20 px of a true box of the next; with no shift, the drone's sway leaves some frames' boxes
    far from any (the reason a box-only tracker loses them)."""
    import numpy as np

    from harvest.media import open_upright
    from harvest.review.tracker import GMC_SIDE, CameraMotion

    sds = realdata / "seadronessee" / "val"
    camera, prev, moved, still = CameraMotion("phase"), None, [], []
    for stem in range(13925, 13935):
        im = open_upright(sds / "images" / f"{stem}.jpg", reduced_by=2)
        assert max(im.size) >= GMC_SIDE
        camera.factor = 1920 / im.size[0]
        dx, dy = camera.apply(np.asarray(im.convert("L")))[:, 2]
        rows = np.loadtxt(sds / "labels" / f"{stem}.txt", ndmin=2)
        centres = rows[:, 1:3] * [1920, 1080]
        if prev is not None:
            moved.append(_residual(prev + [dx, dy], centres))
            still.append(_residual(prev, centres))
        prev = centres
    assert max(moved) < 20, moved
    assert max(still) > 60, still


def _residual(centres, nxt) -> float:
    """The median distance from each of one frame's box centres to the nearest of the next frame's."""
    import numpy as np

    return float(np.median(np.linalg.norm(centres[:, None, :] - nxt[None, :, :], axis=2).min(axis=1)))
