"""The map page in a real browser: the track and detections render without tiles, and clicking a
detection opens its frame in review."""

from __future__ import annotations

import io
import os
import time

import numpy as np
from PIL import Image

from harvest.classes import load_taxonomy
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from harvest.telemetry import read_log
from tests.helpers import ClusterDetector, write_frames
from tests.test_app_browser import ROOT

TAX = load_taxonomy()


def test_clicking_a_detection_on_the_map_opens_its_frame(realdata, new_page, app_server, tmp_path):
    ws, url = app_server  # the shared server and Chromium (conftest), a mission of this test's own
    track = read_log(realdata / "telemetry/dronekit-python/examples/flight_replay/flight.tlog")
    start, _ = track.airborne
    for k, p in enumerate(write_frames(tmp_path / "frames", 6)):
        os.utime(p, (start + 60 + 40 * k, start + 60 + 40 * k))
    store = MissionStore.create(ws / "missions" / "flight")
    Recorder(store, ClusterDetector(), TAX, track=track).run(iter_source(str(tmp_path / "frames")))
    frames = {f.frame_id for f in store.view().frames()}
    page = new_page(viewport={"width": 1400, "height": 1000})
    page.goto(f"{url}/map?mission=flight")
    page.get_by_text("6 positioned frames").wait_for(timeout=60_000)
    boat = np.array([0x1F, 0x77, 0xB4])
    deadline = time.monotonic() + 60
    while True:  # deck.gl draws in its own time (seconds on a loaded machine)
        page.wait_for_timeout(500)
        shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)
        ys, xs = np.nonzero((np.abs(shot - boat) < 14).all(axis=2))
        if len(xs) > 0 or time.monotonic() > deadline:
            break
    assert len(xs) > 0, "no detection drawn on the map"
    page.wait_for_timeout(1000)  # the layer has settled where it was first seen
    shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)
    ys, xs = np.nonzero((np.abs(shot - boat) < 14).all(axis=2))
    assert len(xs) > 0, "the detections vanished from the map"
    k = int(np.argmin(xs))
    page.mouse.click(int(xs[k]) + 3, int(ys[k]))
    deadline = time.monotonic() + 30
    while "/review" not in page.url and time.monotonic() < deadline:
        page.wait_for_timeout(200)
    page.screenshot(path=str(ROOT / "tests" / "artifacts" / "map_click.png"))
    assert "/review" in page.url
    frame = page.url.split("frame=")[1].split("&")[0]
    assert frame in frames
