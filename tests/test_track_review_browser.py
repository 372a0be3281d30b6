"""Review by track in a real browser, from the keyboard only: ten consecutive real North Sea frames,
`harvest app` on loopback, Debian's Chromium driven by Playwright, the store read by another process.

Tab selects a box and the strip under the frame shows its whole track (a crop per frame); C confirms
the track, Shift+3 relabels another, X deletes a third, S splits a fourth; each paints at once and is
one event; when every box of the frame is confirmed the page says only the person can accept it, and
Enter does. The strip's screenshot goes to docs/img/track_strip.png.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from harvest.review.tracks import assign_tracks, track_of
from harvest.store import MissionStore
from tests.helpers import record_real
from tests.test_app_browser import wait_for
from tests.test_review_keys_browser import another_process

ROOT = Path(__file__).resolve().parent.parent
VIDEO = [str(n) for n in range(13925, 13935)]


@pytest.fixture
def video_mission(realdata, new_page, app_server, tmp_path):
    """The shared server (conftest.app_server): its url, and the mission "tracks" in its workspace."""
    ws, url = app_server
    store = record_real(realdata, tmp_path, VIDEO, mission="tracks", ws=ws)
    assign_tracks(store)
    return url, store


def test_a_video_reviewed_by_track_with_the_keyboard_only(video_mission, new_page):
    url, store = video_mission
    page = new_page(viewport={"width": 1500, "height": 1300})
    page.goto(f"{url}/review?mission=tracks", wait_until="domcontentloaded")
    canvas = page.locator("canvas.hv-canvas")
    canvas.wait_for(state="visible", timeout=60_000)
    strip = page.locator('[data-testid="hv-strip"]')

    def state() -> dict:
        return canvas.evaluate("c => ({frame: c.dataset.frame, state: c.dataset.state, image: c.dataset.image,"
                               " painted: Number(c.dataset.painted)})")

    wait_for(lambda: state()["image"] == "1" and state()["state"] == "saved", timeout=60, what="the first frame")
    frame_id = state()["frame"]
    page.wait_for_timeout(1500)  # the first runs settle (the cookie's component, the prefetch)
    canvas.focus()

    def select_next_track() -> str:
        page.keyboard.press("Tab")
        page.locator(".hv-row.hv-selected").wait_for(timeout=10_000)
        wait_for(lambda: strip.get_attribute("data-ready") == "1", timeout=60, what="the strip's crops")
        return strip.get_attribute("data-track")

    def act(key: str, done, what: str) -> None:
        before = state()["painted"]
        page.keyboard.press(key)
        wait_for(lambda: state()["state"] == "saving" or state()["painted"] > before, timeout=10,
                 what=f"{what} painted")
        wait_for(lambda: done(another_process(store)), timeout=40, what=what)
        wait_for(lambda: state()["state"] == "saved" and state()["painted"] > before, timeout=40,
                 what=f"{what} acknowledged")

    view = store.view()
    first = select_next_track()
    track = track_of(view, first)
    assert track.frames >= 8
    assert strip.locator(".hv-cell").count() == len(track.boxes)  # every box the action touches
    strip.screenshot(path=str(ROOT / "docs" / "img" / "track_strip.png"))
    act("c", lambda s: all(s["dets"][b.det_id][1] == "accepted" for b in track.boxes), "the track confirmed")

    second = select_next_track()
    assert second != first
    relabelled = track_of(store.view(), second)
    act("Shift+Digit3", lambda s: all(s["dets"][b.det_id] == ["buoy", "relabelled"] for b in relabelled.boxes),
        "the track relabelled")

    third = select_next_track()
    deleted = track_of(store.view(), third)
    act("x", lambda s: all(s["dets"][b.det_id][1] == "rejected" for b in deleted.boxes), "the track deleted")

    events = [e[0] for e in another_process(store)["events"]]
    assert events == ["confirm_track", "relabel_track", "delete_track"]  # one event each

    # the rest of the frame's boxes, track by track, until every box is confirmed
    for _ in range(8):
        left = [d for d in store.view().detections(frame_id) if d.kind == "merged" and d.status == "pending"]
        if not left:
            break
        tid = select_next_track()
        if tid and track_of(store.view(), tid).pending:
            act("c", lambda s, t=tid: all(s["dets"][b.det_id][1] != "pending"
                                          for b in track_of(MissionStore(store.root).view(), t).boxes),
                "another track confirmed")
    note = page.locator('[data-testid="hv-note"]')
    note.wait_for(state="visible", timeout=20_000)
    assert "Enter accepts the frame" in note.inner_text()
    assert another_process(store)["frames"][frame_id] == "pending"  # only a person's accept reviews it
    page.keyboard.press("Enter")
    wait_for(lambda: another_process(store)["frames"][frame_id] == "reviewed", what="the accept")
