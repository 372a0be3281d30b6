"""End to end in a real browser: `harvest app` on loopback, Debian's Chromium driven by Playwright.

The operator relabels a box with a key, draws one, deletes one, accepts the frame, reloads; the
store (read from disk, as another process would) must hold every correction. A screenshot is saved
under tests/artifacts/ (review_corrected.png, review_after_reload.png) for people to look at.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, answers, stop_process_group, write_frames

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = ROOT / "tests" / "artifacts"
TAX = load_taxonomy()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def serve(workspace: Path, *extra: str, env: dict[str, str] | None = None):
    """`harvest app` on a free loopback port (with ``extra`` options and ``env`` added to this process's
    environment), in its own process group, killed with it."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "harvest.cli", "app", "--workspace", str(workspace), "--port", str(port), *extra],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        env={**os.environ, **(env or {})},
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if answers(url):
                break
            time.sleep(0.3)
        else:
            pytest.fail(f"harvest app did not start: {proc.stdout.read()}")
        yield url
    finally:
        stop_process_group(proc)


@pytest.fixture
def app(new_page, app_server, tmp_path):
    """The shared server (conftest.app_server), a mission of this test's own in its workspace."""
    ws, url = app_server
    write_frames(tmp_path / "frames", 3)
    store = MissionStore.create(ws / "missions" / "flight1")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "frames")))
    return url, store


def wait_for(predicate, timeout=40.0, what="the store to change"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def fresh(store: MissionStore):
    """The log as another process sees it: read from disk now, by a store of its own."""
    view = MissionStore(store.root).view()
    return {table: dict(enumerate(docs)) for table, docs in
            (("events", view.events()), ("detections", [d.to_doc() for d in view.detections()]),
             ("frames", [f.to_doc() for f in view.frames()]))}


def test_relabel_draw_delete_accept_reload_in_a_real_browser(app, new_page):
    url, store = app
    view = store.view()
    # one page of the shared Chromium (conftest.chromium), closed with its context after the test
    page = new_page(viewport={"width": 1400, "height": 1000})
    page.goto(f"{url}/review?mission=flight1", wait_until="domcontentloaded")
    canvas = page.locator("canvas.hv-canvas")
    canvas.wait_for(state="visible", timeout=30_000)
    frame_id = wait_for(lambda: page.evaluate("new URLSearchParams(location.search).get('frame')"),
                        what="the review page to pick a frame")
    frame = view.frame(frame_id)
    merged = view.detections(frame_id, kind="merged")
    cluster = next(d for d in merged if len(d.members) > 1)
    lone = next(d for d in merged if len(d.members) == 1)

    def at(x, y):
        box = wait_for(canvas.bounding_box, what="the editor canvas")  # it redraws after each action
        return box["x"] + x * box["width"] / frame.width, box["y"] + y * box["height"] / frame.height

    def events():
        return [e["action"] for e in fresh(store)["events"].values()]

    # relabel: click the merged boat, press 2 (ship)
    x1, y1, x2, y2 = cluster.box
    page.mouse.click(*at(x2 - 3, y1 + 3))
    page.keyboard.press("2")
    wait_for(lambda: events() == ["relabel"], what="the relabel")
    page.get_by_text("ship · confirmed").wait_for(timeout=30_000)  # the page has redrawn
    canvas.wait_for(state="visible")
    # draw: drag on open water
    page.mouse.move(*at(120, 90))
    page.mouse.down()
    page.mouse.move(*at(135, 100), steps=5)
    page.mouse.move(*at(150, 112), steps=5)
    page.mouse.up()
    wait_for(lambda: events() == ["relabel", "add"], what="the drawn box")
    page.get_by_text("boat · human").wait_for(timeout=30_000)
    canvas.wait_for(state="visible")
    # delete: select the lone box, press Delete
    lx1, ly1, lx2, ly2 = lone.box
    page.mouse.click(*at((lx1 + lx2) / 2, (ly1 + ly2) / 2))
    page.keyboard.press("Delete")
    wait_for(lambda: events() == ["relabel", "add", "delete"], what="the delete")
    ARTIFACTS.mkdir(exist_ok=True)
    page.get_by_text("2 boxes").wait_for(timeout=30_000)
    canvas.wait_for(state="visible")
    page.wait_for_timeout(1000)
    page.screenshot(path=str(ARTIFACTS / "review_corrected.png"), full_page=True)
    # accept the frame
    page.get_by_role("button", name="Accept frame").click()
    wait_for(lambda: events() == ["relabel", "add", "delete", "accept"], what="the accept")
    page.reload(wait_until="domcontentloaded")
    page.get_by_text("1 of 3 frames reviewed").wait_for(timeout=30_000)
    canvas.wait_for(state="visible", timeout=30_000)
    # zoom with the wheel over the frame (large frames are shown scaled; boxes stay in frame pixels)
    page.mouse.move(*at(80, 60))
    page.mouse.wheel(0, -300)
    page.get_by_text(re.compile(r"zoom 1\.[1-9]x")).wait_for(timeout=10_000)
    page.wait_for_timeout(1000)
    page.screenshot(path=str(ARTIFACTS / "review_after_reload.png"), full_page=True)

    log = fresh(store)
    dets = {d["det_id"]: d for d in log["detections"].values()}
    assert dets[cluster.det_id]["class_name"] == "ship" and dets[cluster.det_id]["status"] == "relabelled"
    assert dets[lone.det_id]["status"] == "rejected"
    drawn = [d for d in dets.values() if d["kind"] == "human"]
    assert len(drawn) == 1 and drawn[0]["class_name"] == "boat" and drawn[0]["frame_id"] == frame_id
    bx1, by1, bx2, by2 = drawn[0]["box"]
    assert 115 < bx1 < 125 and 85 < by1 < 95 and 145 < bx2 < 155 and 107 < by2 < 117  # original pixels
    frames = {f["frame_id"]: f for f in log["frames"].values()}
    assert frames[frame_id]["status"] == "reviewed"
    for shot in ("review_corrected.png", "review_after_reload.png"):
        assert (ARTIFACTS / shot).stat().st_size > 10_000


def _edge_coverage(shot, x: float, y1: float, y2: float, colour: str, tolerance: float = 60) -> float:
    """Share of the rows along a vertical box edge (canvas pixels) where the class colour is drawn."""
    import numpy as np

    rgb = np.array([int(colour.lstrip("#")[k : k + 2], 16) for k in (0, 2, 4)], dtype=float)
    rows = range(int(y1 + 0.2 * (y2 - y1)), int(y2 - 0.2 * (y2 - y1)))
    hits = [np.linalg.norm(shot[r, max(0, int(x) - 2) : int(x) + 3, :3].astype(float) - rgb, axis=-1).min() < tolerance
            for r in rows]
    return sum(hits) / max(1, len(hits))


def test_human_boxes_and_predictions_look_different_on_a_real_frame(realdata, new_page, app_server, tmp_path):
    """Class colours, solid lines for what a person made, dashes for what only the model says; read
    back from the pixels of a real browser's canvas."""
    import io

    import numpy as np
    from PIL import Image

    from harvest import review

    ws, url = app_server
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "13925.jpg").write_bytes((realdata / "seadronessee/val/images/13925.jpg").read_bytes())
    store = MissionStore.create(ws / "missions" / "real")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(frames)))
    frame = store.view().frames()[0]
    human_class = TAX.resolve("swimmer")
    review.apply(store, review.add_box, frame.frame_id, [150, 760, 450, 1000], human_class, TAX, user=LOCAL)
    prediction = max(store.view().detections(frame.frame_id, kind="merged"),
                     key=lambda d: (d.box[2] - d.box[0]) * (d.box[3] - d.box[1]))
    colour = {c.name: c.colour for c in TAX.classes}
    # the shared server and Chromium (conftest)
    page = new_page(viewport={"width": 1400, "height": 1100})
    page.goto(f"{url}/review?mission=real", wait_until="domcontentloaded")
    page.get_by_text("prediction nobody confirmed: not a label").wait_for(timeout=30_000)
    canvas = page.locator("canvas.hv-canvas")
    canvas.wait_for(state="visible", timeout=30_000)
    x1, y1, _, y2 = prediction.box
    deadline = time.monotonic() + 30
    while True:  # until the frame image has loaded and the boxes are drawn (slow on a loaded machine)
        page.wait_for_timeout(500)
        shot = np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("RGB"))
        k = shot.shape[1] / frame.width
        human = _edge_coverage(shot, 150 * k, 760 * k, 1000 * k, colour["swimmer"])
        predicted = _edge_coverage(shot, x1 * k, y1 * k, y2 * k, colour[prediction.class_name])
        if (human > 0.9 and predicted > 0.3) or time.monotonic() > deadline:
            break
    ARTIFACTS.mkdir(exist_ok=True)
    Image.fromarray(shot).save(ARTIFACTS / "review_styles.png")
    assert human > 0.9, human  # solid, in the swimmer colour
    assert 0.3 < predicted < 0.85, predicted  # dashed, in its class colour


def test_sigterm_to_harvest_app_frees_its_port_and_leaves_no_child(tmp_path):
    (tmp_path / "ws").mkdir()
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "harvest.cli", "app", "--workspace", str(tmp_path / "ws"), "--port", str(port)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    try:
        wait_for(lambda: answers(f"http://127.0.0.1:{port}"), timeout=60, what="harvest app to start")
        proc.send_signal(signal.SIGTERM)  # to `harvest app` alone, as a service manager would
        proc.wait(timeout=5)
        assert not answers(f"http://127.0.0.1:{port}")
        with pytest.raises(ProcessLookupError):
            os.killpg(proc.pid, 0)  # nothing of its process group is left
    finally:
        stop_process_group(proc)


