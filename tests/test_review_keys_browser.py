"""Keyboard-only review of real SeaDronesSee frames (1080p and 4K) in a real browser: `harvest app` on
loopback, Debian's Chromium driven by Playwright, the store read afterwards by another process.

Tab selects, 2 relabels, Delete deletes, Enter accepts and goes on, the arrows go forward and back
(back reaches an accepted frame that left the queue), U undoes; Streamlit's own R shortcut never
fires, and every change is in the store. Screenshots of the key map and the box list with its crops
go to docs/img/ (review_keys.png) and tests/artifacts/.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from harvest import review
from harvest.classes import load_taxonomy
from harvest.store import MissionStore
from tests.helpers import record_real
from tests.test_app_browser import wait_for

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
FRAMES = ["12046", "13925", "13931", "13936", "13940"]  # one 4K frame, four 1080p ones

READ = """
import json, sys
from harvest.store import MissionStore
v = MissionStore(sys.argv[1]).view()
print(json.dumps({"events": [[e["action"], e.get("frame_id"), sorted(e.get("after", {}))] for e in v.events()],
                  "dets": {d.det_id: [d.class_name, d.status] for d in v.detections()},
                  "frames": {f.frame_id: f.status for f in v.frames()}}))
"""


def another_process(store: MissionStore) -> dict:
    """The store as another process reads it, from disk."""
    out = subprocess.run([sys.executable, "-c", READ, str(store.root)], cwd=ROOT, capture_output=True, text=True,
                         check=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    return json.loads(out.stdout)


@pytest.fixture
def real_mission(realdata, new_page, app_server, tmp_path, request):
    """The shared server (conftest.app_server): its url, and a mission named after the test in its workspace."""
    ws, url = app_server
    name = "keys-" + request.node.name.removeprefix("test_")[:40].replace("_", "-")
    return url, record_real(realdata, tmp_path, FRAMES, mission=name, ws=ws)


def open_review(new_page, url: str, store: MissionStore):
    """A page of the shared Chromium on the review page of the test's mission: (page, the editor's canvas)."""
    page = new_page(viewport={"width": 1500, "height": 1100})
    page.goto(f"{url}/review?mission={store.root.name}", wait_until="domcontentloaded")
    return page, page.locator("canvas.hv-canvas")


def test_five_real_frames_reviewed_with_the_keyboard_only(real_mission, new_page):
    url, store = real_mission
    page, canvas = open_review(new_page, url, store)
    canvas.wait_for(state="visible", timeout=60_000)

    def painted() -> dict:
        return canvas.evaluate("c => ({frame: c.dataset.frame, painted: Number(c.dataset.painted),"
                               " image: c.dataset.image, state: c.dataset.state})")

    def settle(frame=None, after=None) -> dict:
        """Until the canvas shows ``frame`` (with its whole image) as saved, painted after run ``after``."""
        return wait_for(lambda: (lambda s: s if s["image"] == "1" and s["state"] == "saved"
                                 and (frame is None or s["frame"] == frame)
                                 and (after is None or s["painted"] > after) else None)(painted()),
                        timeout=60, what=f"the canvas to show {frame and frame[:8]}")

    def boxes_of(fid):
        view = MissionStore(store.root).view()
        return sorted((d for d in view.detections(fid, kind="merged") if d.status != "rejected"),
                      key=lambda d: -float(d.score))

    first = settle()
    f1 = first["frame"]
    page.wait_for_timeout(1500)  # the first runs settle (the login cookie's component, the prefetch)
    canvas.focus()
    b1, b2 = boxes_of(f1)[:2]
    # Tab selects the first box (its row lights up); 2 relabels it as a ship
    before = painted()["painted"]
    page.keyboard.press("Tab")
    page.locator(".hv-row.hv-selected").wait_for(timeout=10_000)
    assert page.locator(".hv-row.hv-selected").get_attribute("data-id") == b1.det_id
    page.keyboard.press("r")  # raw boxes on: the editor's key, never Streamlit's rerun
    page.wait_for_timeout(800)
    assert painted()["painted"] == before  # nothing ran on the server for Tab and R
    page.keyboard.press("2")
    settle(f1, before)
    page.get_by_text("1. ship · confirmed").wait_for(timeout=30_000)
    # Tab to the second box, Delete rejects it
    page.keyboard.press("Tab")
    assert page.locator(".hv-row.hv-selected").get_attribute("data-id") == b2.det_id
    now = painted()["painted"]
    page.keyboard.press("Delete")
    settle(f1, now)
    wait_for(lambda: another_process(store)["dets"][b2.det_id][1] == "rejected", what="the delete")
    # the key map over the canvas, the box list with its crops: the screenshot for the docs
    page.keyboard.press("?")
    page.locator(".hv-keys").wait_for(state="visible", timeout=10_000)
    shot = ROOT / "docs" / "img" / "review_keys.png"
    shot.parent.mkdir(parents=True, exist_ok=True)
    page.locator(".hv-root").screenshot(path=str(shot))
    page.keyboard.press("Escape")  # closes the map; the canvas keeps the focus
    assert page.locator(".hv-keys").is_hidden()
    # Enter accepts and shows the next frame
    now = painted()["painted"]
    page.keyboard.press("Enter")
    f2 = wait_for(lambda: (lambda s: s["frame"] if s["frame"] != f1 and s["image"] == "1" else None)(painted()),
                  what="the next frame after Enter")  # painted at once, marked as saving
    settle(f2, now)  # the mark goes when the accept is committed
    assert page.locator(".hv-busy").is_hidden()
    assert another_process(store)["frames"][f1] == "reviewed"
    page.keyboard.press("ArrowRight")  # next, no action
    wait_for(lambda: (lambda s: s["frame"] if s["frame"] not in (f1, f2) and s["image"] == "1"
                      and s["state"] == "saved" else None)(painted()), what="the frame after ArrowRight")
    page.keyboard.press("ArrowLeft")
    settle(f2)
    page.keyboard.press("p")  # back again: the accepted frame, which left the queue
    settle(f1)
    page.get_by_text("1. ship · confirmed").wait_for(timeout=30_000)
    page.get_by_text("this frame is reviewed").wait_for(timeout=30_000)
    # go on twice (the learned order may have refitted meanwhile: whichever frames it gives), then U:
    # the undo of the accept, and its frame is shown again
    for _ in range(2):
        here = painted()
        page.keyboard.press("n")
        wait_for(lambda h=here: (lambda s: s["frame"] != h["frame"] and s["image"] == "1"
                                 and s["state"] == "saved")(painted()), what="the next frame after N")
    page.keyboard.press("u")
    settle(f1)
    wait_for(lambda: another_process(store)["frames"][f1] == "pending", what="the undo")
    # Enter through all five frames: each accepted, the page moves on each time
    accepted = []
    for _ in range(5):
        state = painted()
        accepted.append(state["frame"])
        page.keyboard.press("Enter")
        wait_for(lambda s=state: page.get_by_text("Nothing left in this queue").count() or (
            lambda n: n["painted"] > s["painted"] and n["frame"] != s["frame"] and n["state"] == "saved")(painted()),
                 what="the next frame")  # the last accept leaves no canvas to ask
    page.get_by_text("Nothing left in this queue").wait_for(timeout=30_000)

    log = another_process(store)
    assert [e[0] for e in log["events"]] == ["relabel", "delete", "accept", "undo", "accept", "accept", "accept",
                                            "accept", "accept"]
    assert log["events"][0][2] == [b1.det_id] and log["events"][1][2] == [b2.det_id]
    assert log["dets"][b1.det_id] == ["ship", "relabelled"] and log["dets"][b2.det_id][1] == "rejected"
    assert sorted(accepted) == sorted(log["frames"]) and set(log["frames"].values()) == {"reviewed"}
    assert shot.stat().st_size > 20_000


CHANGE = """
import sys
from harvest import review
from harvest.accounts import User
from harvest import review
from harvest.classes import load_taxonomy
from harvest.store import MissionStore
store, action, det = MissionStore.open(sys.argv[1]), sys.argv[2], sys.argv[3]
someone = User("ines", "reviewer")
if action == "relabel":
    review.apply(store, review.relabel, det, load_taxonomy().resolve("buoy"), load_taxonomy(), user=someone)
else:
    review.apply(store, review.delete, det, user=someone)
"""


def test_a_refused_key_paints_what_the_store_holds_never_the_change(real_mission, new_page):
    """The editor paints a key's change at once, marked as saving; when the commit is refused (someone
    changed the box, or the frame, meanwhile) the page paints the store's state and says why."""
    url, store = real_mission
    page, canvas = open_review(new_page, url, store)
    state = lambda: canvas.evaluate("c => ({frame: c.dataset.frame, state: c.dataset.state, "  # noqa: E731
                                    "image: c.dataset.image})")
    f1 = wait_for(lambda: canvas.count() and (lambda s: s["frame"] if s["image"] == "1" else None)(state()),
                  timeout=60, what="the first frame")
    page.wait_for_timeout(1500)
    boxes = sorted((d for d in MissionStore(store.root).view().detections(f1, kind="merged")),
                   key=lambda d: -float(d.score))
    canvas.focus()
    page.keyboard.press("Tab")
    # someone else relabels the selected box meanwhile; this page's 2 (ship) is refused
    subprocess.run([sys.executable, "-c", CHANGE, str(store.root), "relabel", boxes[0].det_id], cwd=ROOT,
                   check=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    page.keyboard.press("2")
    page.get_by_text("changed by ines").first.wait_for(timeout=60_000)  # the warning and the editor say it
    wait_for(lambda: state()["state"] == "saved", what="the saving mark to go")
    assert page.locator(".hv-busy").is_hidden()
    page.get_by_text("1. buoy").first.wait_for(timeout=30_000)  # the store's class, not the key's
    assert not page.get_by_text("1. ship").count()
    # someone deletes a box of this frame; Enter paints the next frame at once, the accept is refused
    # (the frame shown is not the one in the store any more), and the page shows this frame again
    subprocess.run([sys.executable, "-c", CHANGE, str(store.root), "delete", boxes[1].det_id], cwd=ROOT,
                   check=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    page.keyboard.press("Enter")
    page.get_by_text("changed by ines").first.wait_for(timeout=60_000)  # the warning and the editor say it
    wait_for(lambda: (lambda s: s["state"] == "saved" and s["frame"] == f1)(state()),
             what="the refused accept's frame again")
    log = another_process(store)
    assert log["frames"][f1] == "pending"
    assert log["dets"][boxes[0].det_id] == ["buoy", "relabelled"] and log["dets"][boxes[1].det_id][1] == "rejected"
    assert [e[0] for e in log["events"]] == ["relabel", "delete"]
    # the mouse controls: an expander drawn empty until opened; opened, a select box and buttons per box
    mouse = page.locator('[data-testid="stExpander"]').filter(has_text="with the mouse")
    assert not mouse.locator('[data-testid="stSelectbox"]').count()
    mouse.get_by_text("Class, delete and split with the mouse").click()
    still_open = review.open_boxes(MissionStore(store.root).view(), f1)
    wait_for(lambda: mouse.locator('[data-testid="stSelectbox"]').count() == len(still_open),
             what="a select box per open box")
    mouse.locator('[data-testid^="stBaseButton"]').first.click()  # the first box's delete (rejects it)
    wait_for(lambda: another_process(store)["dets"][boxes[0].det_id][1] == "rejected", what="the box deleted")
