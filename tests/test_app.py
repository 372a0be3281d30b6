"""The review app's pages under Streamlit's AppTest, on a real store with a recorded mission; the pages that
read or review a mission run on both backends of the store (the ``backend`` fixture: a workspace folder,
and the same missions in a catalogue, served from its ``postgresql://`` URL as ``harvest app`` serves one)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest
from streamlit.testing.v1 import AppTest

from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, write_frames

APP = Path(__file__).resolve().parent.parent / "app"
TAX = load_taxonomy()


@dataclass
class Site:
    """The workspace the app serves, on the backend under test. Missions are recorded into the folder
    ``folder`` and given to the backend (:meth:`add`): on a folder, ``$HARVEST_WORKSPACE`` is that folder and
    the app writes exports and evaluations into it (``out``); on a catalogue, each mission is synced into
    it, ``$HARVEST_WORKSPACE`` is its URL and ``out`` is ``$HARVEST_OUTPUT`` (what ``harvest app`` sets)."""

    folder: Path
    out: Path
    location: str
    backend: object
    added: dict = field(default_factory=dict)

    def add(self, store):
        """The mission recorded into ``store`` (a folder of ``folder``), as the app's workspace has it."""
        self.added[store.root.name] = store
        return self.backend(store)

    def mission(self, name: str = "flight1"):
        """The mission opened anew, as another process of the workspace would."""
        return self.backend.reopen(self.added[name])


@pytest.fixture
def workspace(tmp_path, monkeypatch, backend):
    """A :class:`Site` with the mission flight1 (4 frames recorded), on each backend in turn."""
    yield from make_site(tmp_path, monkeypatch, backend)


@pytest.fixture
def folder_workspace(tmp_path, monkeypatch):
    """The same workspace as a folder only, for a test about the folder's own files."""
    from tests.pg import FolderBackend

    yield from make_site(tmp_path, monkeypatch, FolderBackend())


def make_site(tmp_path, monkeypatch, backend):
    write_frames(tmp_path / "frames", 4)
    store = MissionStore.create(tmp_path / "ws" / "missions" / "flight1")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "frames")))
    folder = tmp_path / "ws"
    if backend.name == "folder":
        site = Site(folder, folder, str(folder), backend)
    else:
        site = Site(folder, tmp_path / "out", backend.url, backend)
        monkeypatch.setenv("HARVEST_OUTPUT", str(site.out))
    monkeypatch.setenv("HARVEST_WORKSPACE", site.location)
    monkeypatch.delenv("HARVEST_ACCOUNTS", raising=False)
    site.add(store)
    yield site
    forget_stores(site.location)


def forget_stores(location: str) -> None:
    """Close the stores the app kept for this workspace (app/stores.py: one per mission for the server's
    life; a catalogue's hold connections, which the next test's server would otherwise inherit)."""
    import sys
    import threading

    for linking in [t for t in threading.enumerate() if t.name == "harvest-tracks"]:
        linking.join(60)  # a page's tracker thread (harvest.review.tracks.link_in_background) ends first
    kept = getattr(sys.modules.get("stores"), "_STORES", {})
    for key in [k for k in kept if k[0] == location]:
        close = getattr(kept.pop(key), "close", None)
        if close is not None:
            close()


def run(page: str, **query) -> AppTest:
    at = AppTest.from_file(str(APP / page), default_timeout=30)
    for k, v in query.items():
        at.query_params[k] = v
    return at.run()


def open_mouse_controls(at: AppTest) -> AppTest:
    """The Review page's "with the mouse" expander opened, as a click on it does (its state is a widget's)."""
    at.session_state["review_mouse"] = True
    at.run()
    assert [s for s in at.selectbox if s.key and s.key.startswith("cls-")], "no mouse controls once opened"
    return at


def test_missions_page_lists_counts_classes_progress_and_model(workspace):
    at = run("page_missions.py")
    assert not at.exception
    (table,) = at.dataframe
    row = table.value.iloc[0]
    assert (row["mission"], row["frames"], row["reviewed"], row["raw"], row["merged"]) == ("flight1", 4, "0 / 4", 16, 8)
    assert row["classes"] == "boat 4, buoy 4"
    assert "flight1: 0 / 4 frames reviewed" in at.get("progress")[0].proto.text


def test_review_page_relabels_deletes_accepts_and_undoes(workspace):
    at = run("page_review.py", mission="flight1")
    assert not at.exception, at.exception
    assert "0 of 4 frames reviewed · 4 in this queue" in at.caption[0].value
    frame_id = at.query_params["frame"]
    store = workspace.mission()
    boxes = {d.det_id: d for d in store.view().detections(frame_id, kind="merged")}
    cluster = next(k for k, d in boxes.items() if len(d.members) > 1)
    # the mouse controls' expander is drawn empty until it is opened (opening it reruns the page)
    assert not [s for s in at.selectbox if s.key and s.key.startswith("cls-")]
    assert [e.label for e in at.expander] == ["Class, delete and split with the mouse"]
    open_mouse_controls(at)
    at.selectbox(key=f"cls-{cluster}-{boxes[cluster].class_id}").set_value(TAX.resolve("ship")).run()
    assert store.view().detection(cluster).class_name == "ship"
    lone = next(k for k, d in boxes.items() if len(d.members) == 1)
    at.button(key=f"del-{lone}").click().run()
    assert store.view().detection(lone).status == "rejected"
    at.button(key="accept").click().run()
    view = store.view()
    assert view.frame(frame_id).status == "reviewed"
    assert [e["action"] for e in view.events()] == ["relabel", "delete", "accept"]
    assert not at.exception
    # the accepted frame left the queue: the page moved on
    assert at.query_params["frame"] != frame_id
    assert "1 of 4 frames reviewed · 3 in this queue" in at.caption[0].value
    # undo takes back this user's last action wherever it was (the accept), and shows its frame
    at.button(key="undo").click().run()
    assert at.query_params["frame"] == frame_id
    assert workspace.backend.reopen(store).view().frame(frame_id).status == "pending"
    assert "0 of 4 frames reviewed · 4 in this queue" in at.caption[0].value
    at.button(key="undo").click().run()
    at.button(key="undo").click().run()  # the delete, the relabel; then nothing is left to undo
    at.button(key="undo").click().run()
    assert "nothing to undo" in at.warning[0].value
    assert [e["action"] for e in store.view().events()][-3:] == ["undo", "undo", "undo"]


def test_review_page_splits_a_merge_and_filters_by_class(workspace):
    at = run("page_review.py", mission="flight1")
    frame_id = at.query_params["frame"]
    store = workspace.mission()
    cluster = next(d for d in store.view().detections(frame_id, kind="merged") if len(d.members) > 1)
    open_mouse_controls(at)
    at.button(key=f"split-{cluster.det_id}").click().run()
    pieces = [d for d in store.view().detections(frame_id, kind="merged") if d.split_from == cluster.det_id]
    assert sorted(p.members[0] for p in pieces) == sorted(cluster.members)
    at.selectbox(key="class_filter").set_value("garbage").run()
    assert "Nothing left in this queue." in at.success[0].value


def test_gallery_relabels_several_crops_at_once(workspace):
    at = run("page_gallery.py", mission="flight1")
    assert not at.exception, at.exception
    store = workspace.mission()
    buoys = [d.det_id for d in store.view().detections(kind="merged") if d.class_name == "buoy"]
    at.radio(key="gallery_class").set_value("buoy").run()
    for det_id in buoys[:3]:
        at.checkbox(key=f"pick-{det_id}").check()
    at.selectbox(key="gallery_target").set_value("garbage").run()
    at.button(key="gallery_relabel").click().run()
    view = store.view()
    assert sorted(view.detection(d).class_name for d in buoys) == ["buoy", "garbage", "garbage", "garbage"]
    assert [e["action"] for e in view.events()] == ["relabel"]


def test_a_broken_mission_is_a_message_not_a_traceback(folder_workspace):
    # folder only: a broken log.json is a folder's file (a catalogue mission has none to break)
    (folder_workspace.folder / "missions" / "flight1" / "log.json").write_text("{broken")
    for page in ("page_missions.py", "page_review.py", "page_gallery.py"):
        at = run(page, mission="flight1")
        assert not at.exception, (page, at.exception)
        assert any("not valid JSON" in e.value for e in at.error), page


def test_an_empty_workspace_says_what_to_do(tmp_path, monkeypatch, backend):
    """A folder with no mission says to record one; a catalogue, before anything was synced into it (no
    tables yet) and with its tables but no mission, says to sync one in (a recording writes a folder)."""
    if backend.name == "folder":
        monkeypatch.setenv("HARVEST_WORKSPACE", str(tmp_path / "empty"))
        for page in ("page_missions.py", "page_review.py", "page_gallery.py"):
            at = run(page)
            assert not at.exception
            assert any("harvest demo" in i.value for i in at.info), page
        return
    from harvest.store.pg.schema import ensure_schema
    from harvest.store.pg.url import connect

    monkeypatch.setenv("HARVEST_WORKSPACE", backend.url)
    for tables in (False, True):
        if tables:
            with connect(backend.url) as conn:
                ensure_schema(conn, "the test's catalogue")
        # each place that says it: the missions page, every page's mission picker (common.py), the export page
        for page in ("page_missions.py", "page_review.py", *(("page_export.py",) if tables else ())):
            at = run(page)
            assert not at.exception, (page, at.exception)
            said = [m.value for m in (at.info if tables else at.error)]
            assert any("`harvest sync MISSION_DIR --to URL --files DIR`" in m for m in said), (page, tables, said)
            assert not any("harvest demo" in m.value for m in at.info), page


def test_export_page_writes_an_export_and_lists_it(workspace):
    at = run("page_export.py")
    assert not at.exception, at.exception
    at.checkbox(key="export_unreviewed").check().run()
    at.button(key="export_run").click().run()
    assert not at.exception
    assert "4 images" in at.success[0].value
    assert (workspace.out / "exports" / "flight1" / "data.yaml").is_file()
    (table,) = at.dataframe
    assert table.value.iloc[0]["images"] == 4 and table.value.iloc[0]["pseudo-labelled"] == 4
    at.button(key="export_run").click().run()  # again without "replace": a message, not a traceback
    assert "--force" in at.error[0].value


def test_export_page_writes_a_coco_export(workspace):
    from harvest import review

    store = workspace.mission()
    review.apply(store, review.accept_frame, store.view().frames()[0].frame_id, user=LOCAL)
    at = run("page_export.py")
    at.radio(key="export_format").set_value("coco").run()
    at.button(key="export_run").click().run()
    assert not at.exception, at.exception
    assert "RFDETR" in at.code[0].value
    made = workspace.out / "exports" / "flight1"
    assert (made / "train" / "_annotations.coco.json").is_file() and not (made / "data.yaml").exists()
    (table,) = at.dataframe
    assert table.value.iloc[0]["format"] == "coco"


def test_evaluate_page_shows_a_report(workspace, tmp_path):
    from harvest import review
    from harvest.evaluate.report import evaluate_models

    store = workspace.mission()
    for f in store.view().frames():
        review.apply(store, review.accept_frame, f.frame_id, user=LOCAL)
    evaluate_models(store, {"stand-in": ClusterDetector()}, TAX, workspace.out / "evaluations" / "flight1")
    at = run("page_evaluate.py")
    assert not at.exception, at.exception
    text = "\n".join(m.value for m in at.markdown)
    assert "Evaluation of mission `flight1`" in text and "Merge study" in text
    assert not at.get("image")  # never through Streamlit's media route, which serves anyone with the URL
    assert any("data:image/png;base64," in h.proto.body for h in at.get("html"))  # the plots, inline


def test_large_frames_go_to_the_editor_scaled_and_boxes_stay_in_frame_pixels(tmp_path):
    import base64
    import io
    import sys

    from PIL import Image

    sys.path.insert(0, str(APP))
    from frame_media import EDITOR_MAX_SIDE, frame_image

    big = tmp_path / "4k.jpg"
    Image.new("RGB", (3840, 2160), (20, 60, 90)).save(big, quality=80)
    url, missing = frame_image(str(big))
    assert not missing
    shown = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1])))
    assert max(shown.size) == EDITOR_MAX_SIDE and shown.size[0] / shown.size[1] == pytest.approx(3840 / 2160, rel=1e-3)


def test_export_and_evaluate_pages_take_tile_settings(folder_workspace):
    # folder only: the tile fields are the pages', whatever the store, and the run is the bundled model's
    # (seconds); the catalogue's export and evaluate pages read and write as in the tests above
    import json

    from harvest import review

    workspace = folder_workspace
    store = workspace.mission()
    for f in store.view().frames():
        review.apply(store, review.accept_frame, f.frame_id, user=LOCAL)
    at = run("page_export.py")
    at.toggle(key="export_tiled").set_value(True).run()
    at.number_input(key="export_tile").set_value(64).run()
    at.button(key="export_run").click().run()
    assert not at.exception, at.exception
    manifest = json.loads((workspace.out / "exports" / "flight1" / "manifest.json").read_text())
    assert manifest["parameters"]["tiles"]["tile"] == 64 and all("tile" in f for f in manifest["files"])
    at = run("page_evaluate.py")
    assert at.toggle(key="eval_card").value  # flight1 names no model here: the bundled one, as its card says
    at.toggle(key="eval_card").set_value(False).run()  # told otherwise: the fields below apply
    at.toggle(key="eval_tiled").set_value(True).run()
    at.number_input(key="eval_tile").set_value(96).run()
    at.number_input(key="eval_tile_imgsz").set_value(96).run()
    at.button(key="eval_run").click().run()
    assert not at.exception, at.exception
    report = json.loads((workspace.out / "evaluations" / "flight1" / "report.json").read_text())
    assert report["inference"]["tiles"]["tile"] == report["inference"]["tiles"]["tile_imgsz"] == 96
    assert next(iter(report["models"].values()))["passes"]["objects"] == report["objects"]


def test_evaluate_page_starts_from_the_model_and_settings_that_recorded_the_mission(workspace, tmp_path):
    """A mission recorded with the bundled demo model at imgsz 160 starts from it; flight1 (its model
    note names no weights) from the bundled real-footage model with its card's tiles, saying so."""
    import json

    from harvest import review
    from harvest.onboard.recorder import RecordOptions
    from harvest.onboard.run import RecordRun, record
    from harvest.resources import DEMO_WEIGHTS, REAL_WEIGHTS

    write_frames(tmp_path / "demo-frames", 3)
    recorded, _ = record(RecordRun(source=str(tmp_path / "demo-frames"),
                                   mission_root=workspace.folder / "missions" / "a-demo", model=DEMO_WEIGHTS),
                         RecordOptions(imgsz=160, tile=0), TAX)
    for s in (workspace.add(recorded), workspace.mission()):
        for f in s.view().frames():
            review.apply(s, review.accept_frame, f.frame_id, user=LOCAL)
    at = run("page_evaluate.py")
    assert not at.exception, at.exception
    assert at.selectbox(key="eval_mission").value == "a-demo"
    assert at.multiselect(key="eval_models").value == ["harvest-demo.pt"]
    assert (at.number_input(key="eval_imgsz").value, at.toggle(key="eval_tiled").value) == (160, False)
    assert any("a-demo was recorded with harvest-demo.pt (found by its sha256" in c.value for c in at.caption)
    at.selectbox(key="eval_mission").set_value("flight1").run()
    card = json.loads(REAL_WEIGHTS.with_suffix(".json").read_text())["recording"]
    assert at.multiselect(key="eval_models").value == ["harvest-sds.pt"] and at.toggle(key="eval_tiled").value
    assert at.toggle(key="eval_card").value and at.toggle(key="eval_tiled").disabled  # as the card says, shown
    assert (at.number_input(key="eval_tile").value, at.number_input(key="eval_tile_imgsz").value,
            at.selectbox(key="eval_box").value) == (card["tile"], card["tile_imgsz"], card["merge_box"])
    assert "the bundled real-footage model harvest-sds.pt is chosen instead" in at.warning[0].value
    assert any(c.value.startswith(f"`harvest-sds.pt`: Tiles of {card['tile']} px (overlap 0.2, imgsz "
                                  f"{card['tile_imgsz']}) plus the full frame at imgsz 640, merged box "
                                  f"{card['merge_box']} (from its card ") for c in at.caption)
    if workspace.backend.name != "folder":
        return  # what the page read from the mission is above; the runs below are the models' (seconds): a folder's
    at.button(key="eval_run").click().run()  # as harvest evaluate runs it without settings: the card's
    assert not at.exception, at.exception
    report = json.loads((workspace.out / "evaluations" / "flight1" / "report.json").read_text())
    assert report["inference"] == {"imgsz": 640, "merge_box": card["merge_box"],
                                   "tiles": {"tile": card["tile"], "overlap": 0.2, "full_frame": True,
                                             "tile_imgsz": card["tile_imgsz"]}}
    assert report["models"][str(REAL_WEIGHTS)]["from_card"] == ["tile", "tile_imgsz", "merge_box"]
    at.selectbox(key="eval_mission").set_value("a-demo").run()
    at.button(key="eval_run").click().run()
    assert not at.exception, at.exception
    report = json.loads((workspace.out / "evaluations" / "a-demo" / "report.json").read_text())
    assert report["inference"] == {"imgsz": 160, "tiles": None, "merge_box": "weighted"}
    assert list(report["models"]) == [str(DEMO_WEIGHTS)]


def test_a_viewer_s_review_page_offers_no_review_action(workspace):
    """A viewer sees the frame, its boxes and the queue, and no button, key or mouse control that
    would change them (each would be refused by review.apply anyway)."""
    import time

    from harvest.workspace import open_accounts

    accounts = open_accounts(workspace.location)  # a folder's accounts file, a catalogue's tables
    accounts.add("admin", "admin", "a long admin password")
    accounts.add("vera", "viewer", "a long viewer password")
    accounts = open_accounts(workspace.location)
    at = AppTest.from_file(str(APP / "page_review.py"), default_timeout=30)
    at.query_params["mission"] = "flight1"
    at.session_state["harvest_user"] = "vera"
    at.session_state["harvest_seen"] = time.time()
    at.session_state["harvest_key"] = accounts.session_key("vera")
    at.session_state["review_mouse"] = True  # the mouse controls' expander opened: nothing in it either
    at.run()
    assert not at.exception, at.exception
    labels = {b.label for b in at.button}
    assert not labels & {"Accept frame", "Undo"}, labels
    assert not [s for s in at.selectbox if s.key and s.key.startswith("cls-")]  # no relabel select boxes
    assert any("read-only" in i.value for i in at.info)
    assert "4 in this queue" in at.caption[0].value  # the queue is still there


def test_a_server_warms_its_missions_before_its_first_page(workspace):
    """app/server.py's warm-up opens each mission into the stores the pages use, orders its queue and
    makes its first frame's picture, and says a mission it cannot open without stopping."""
    import sys

    sys.path.insert(0, str(APP))
    import frame_media
    import stores
    import warmup

    from harvest import review

    folder = workspace.backend.name == "folder"
    if folder:  # a broken log.json is a folder's file (a catalogue mission has none to break)
        broken = workspace.folder / "missions" / "broken"
        MissionStore.create(broken)
        (broken / "log.json").write_text("{broken")
    said = []
    done = warmup.before_serving(say=lambda m, **_: said.append(m))
    assert [(w.mission, w.frames) for w in done] == [("flight1", 4)]
    assert not folder or any("mission broken not warmed" in m and "not valid JSON" in m for m in said), said
    assert any("1 missions (4 frames) opened" in m for m in said), said
    warmed = stores.store("flight1")
    first = review.review_queue(warmed, TAX).frame_ids[0]
    assert done[0].first_frame == first
    assert frame_media.ready(str(warmed.root / warmed.view().frame(first).original))
    at = run("page_review.py", mission="flight1")  # the page reads the store the warm-up opened
    assert not at.exception and not at.error, at.error  # a broken mission beside it stops nothing here
    assert stores.store("flight1") is warmed
