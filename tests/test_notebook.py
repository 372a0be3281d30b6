"""The notebook widgets, driven as the front end drives them: by setting their traitlets."""

from __future__ import annotations

import pytest

from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.notebook import gallery, review
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, write_frames

TAX = load_taxonomy()


@pytest.fixture
def ws(tmp_path):
    write_frames(tmp_path / "frames", 3)
    store = MissionStore.create(tmp_path / "ws" / "missions" / "m1")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "frames")))
    return tmp_path / "ws"


def open_store(ws):
    return MissionStore.open(ws / "missions" / "m1")


def test_edits_in_the_bbox_widget_become_review_actions(ws):
    r = review("m1", workspace=ws)
    fid = r.frame_id
    boxes = [dict(b) for b in r.bbox.bboxes]
    assert len(boxes) == 2 and all("det_id" in b for b in boxes)
    cluster = max(boxes, key=lambda b: b["width"])
    lone = min(boxes, key=lambda b: b["width"])
    # the front end: relabel the cluster, move it, delete the lone box, draw a new one
    edited = [{**cluster, "label": "ship", "x": cluster["x"] + 4}, {"x": 120, "y": 90, "width": 30, "height": 20,
                                                                     "label": "swimmer"}]
    r.bbox.bboxes = edited
    view = open_store(ws).view()
    moved = view.detection(cluster["det_id"])
    assert moved.class_name == "ship" and moved.box[0] == pytest.approx(cluster["x"] + 4)
    assert view.detection(lone["det_id"]).status == "rejected"
    drawn = [d for d in view.detections(fid) if d.kind == "human"]
    assert len(drawn) == 1 and drawn[0].class_name == "swimmer" and drawn[0].box == (120, 90, 150, 110)
    assert [e["action"] for e in view.events()] == ["relabel", "move", "add", "delete"]
    # the widget redrew from the store: the drawn box now carries its det_id
    assert {b.get("det_id") for b in r.bbox.bboxes} == {cluster["det_id"], drawn[0].det_id}


def test_accept_undo_next_previous_and_the_app_sees_the_same_store(ws):
    r = review("m1", workspace=ws)
    first = r.frame_id
    assert "frame 1 of 3" in r.header.value
    r.accept()
    assert open_store(ws).view().frame(first).status == "reviewed"
    assert r.frame_id != first and "frame 2 of 3" in r.header.value
    r.previous()
    r.undo()
    assert open_store(ws).view().frame(first).status == "pending"
    r.next()
    r.next()
    r.next()  # past the end stays at the end
    assert "frame 3 of 3" in r.header.value
    r.show_raw.value = True  # raw boxes drawn in red into the picture
    assert r.bbox.image.startswith("data:image/jpeg;base64,")
    # a correction made in the "app" (the review actions on the store) shows up on the next render
    from harvest import review as actions

    det = actions.open_boxes(open_store(ws).view(), r.frame_id)[0]
    actions.apply(open_store(ws), actions.relabel, det.det_id, TAX.resolve("garbage"), TAX, user=LOCAL)
    r._render()
    assert any(b["label"] == "garbage" for b in r.bbox.bboxes)


def test_gallery_bulk_relabel_and_reject(ws):
    g = gallery("m1", cls="buoy", workspace=ws)
    assert len(g.ticks) == 3
    ids = list(g.ticks)
    g.ticks[ids[0]].value = True
    g.ticks[ids[1]].value = True
    g.relabel_ticked("garbage")
    view = open_store(ws).view()
    assert sorted(view.detection(i).class_name for i in ids) == ["buoy", "garbage", "garbage"]
    assert len(g.ticks) == 1  # the relabelled ones left the buoy gallery
    g.ticks[ids[2]].value = True
    g.reject_ticked()
    assert open_store(ws).view().detection(ids[2]).status == "rejected"


def test_the_example_notebook_runs_headless_and_its_correction_is_in_the_store(tmp_path, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    root = __import__("pathlib").Path(__file__).resolve().parent.parent
    monkeypatch.setenv("HARVEST_WORKSPACE", str(tmp_path / "ws"))
    nb = nbformat.read(root / "notebooks" / "review.ipynb", as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(root / "notebooks")}}).execute()
    code_cells = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.get("execution_count") for c in code_cells)
    assert not [o for c in code_cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    printed = "".join(o.get("text", "") for c in code_cells for o in c.get("outputs", []))
    frame_id, det_id, cls = next(line.split() for line in printed.splitlines() if "drowning_person" in line)
    view = MissionStore.open(tmp_path / "ws" / "missions" / "notebook-demo").view()
    assert view.detection(det_id).class_name == "drowning_person" == cls
    assert view.frame(frame_id).status == "reviewed"
    assert (tmp_path / "ws" / "exports" / "notebook-demo" / "data.yaml").is_file()
    assert (tmp_path / "ws" / "evaluations" / "notebook-demo" / "report.md").is_file()


def test_the_notebook_reviews_a_whole_track_and_carries_a_drawn_box(realdata, tmp_path):
    """Real video frames (tests/test_tracks.py's): the strip shows the track, one call confirms it, a
    drawn box is carried and its proposals confirmed as boxes the person drew."""
    from harvest import review as actions
    from harvest.review.tracks import assign_tracks, track_of
    from tests.test_tracks import VIDEO, record

    store = record(realdata, tmp_path, VIDEO[:5])
    assign_tracks(store)
    r = review("video", workspace=tmp_path / "ws")
    r.confirm_track()  # nothing shown yet: refused, nothing written
    assert "show_track" in r.message.value and not store.view().events()
    r.show_track(1)
    assert r.strip.value.count("<img") == track_of(store.view(), r._strip[0]).frames >= 4
    track_id = r._strip[0]
    r.confirm_track()
    view = store.view()
    assert all(view.detection(b.det_id).status == "accepted" for b in track_of(view, track_id).boxes)
    assert [e["action"] for e in view.events()] == ["confirm_track"]
    det = actions.open_boxes(view, r.frame_id)[1]
    actions.apply(store, actions.delete_track, det.track_id, user=LOCAL)  # the model "missed" that object
    drawn = actions.apply(store, actions.add_box, r.frame_id, det.box, det.class_id, TAX, user=LOCAL).put[0]
    r._render()
    proposals = r.carry(drawn.det_id)
    assert proposals
    r.confirm_proposals(drop=[0])
    made = [d for d in store.view().detections() if d.kind == "human" and d.det_id != drawn.det_id]
    assert len(made) == len(proposals) - 1 and {d.frame_id for d in made} == {p.frame_id for p in proposals[1:]}
