"""Telemetry on the real logs, the frame join, ground positions by hand, GeoJSON, the map page."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.dataset.export import ExportOptions, export_dataset
from harvest.dataset.ingest import ingest
from harvest.geo import EARTH_RADIUS_M, Camera, ground_offset, ground_position
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from harvest.telemetry import TelemetryError, join_positions, parse_time, read_log
from tests.helpers import ClusterDetector, write_frames, write_video

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
TLOG = "telemetry/dronekit-python/examples/flight_replay/flight.tlog"
BIN = "telemetry/pymavlink/tests/test.BIN"


@pytest.fixture(scope="module")
def tlog(realdata):
    return read_log(realdata / TLOG)


def test_tlog_positions_airborne_interval_and_skipped_noise(tlog):
    s = tlog.summary()
    assert s["positions"] == 2684  # GLOBAL_POSITION_INT with a GPS fix
    assert s["packets_skipped"] == 1314  # the radio noise, counted, not fatal
    assert s["first"].startswith("2015-07-05T00:27") and s["last"].startswith("2015-07-05T00:44")
    start, end = tlog.airborne
    assert abs(start - parse_time("2015-07-05T00:34:40Z")) < 2 and abs(end - parse_time("2015-07-05T00:43:32Z")) < 2
    lat0, lon0, lat1, lon1 = s["bbox"]
    assert -35.363 < lat0 < lat1 < -35.361 and 149.165 < lon0 < lon1 < 149.167
    assert 13 < s["max_alt_rel_m"] < 14
    assert tlog.source == "tlog:flight.tlog"


def test_dataflash_bin(realdata):
    t = read_log(realdata / BIN)
    assert len(t) == 5 and t.skipped == 0
    assert t.lat[0] == pytest.approx(-35.3626277) and t.lon[0] == pytest.approx(149.1653034)
    assert t.alt_amsl[0] == pytest.approx(588.82)
    assert t.summary()["first"].startswith("2017-10-29")
    assert t.source == "bin:test.BIN"


def test_join_interpolates_inside_the_airborne_interval_and_refuses_disjoint_clocks(tlog):
    start, end = tlog.airborne
    times = [start + 10.25, (start + end) / 2, end - 1]
    positions = join_positions(tlog, times)
    for t, p in zip(times, positions, strict=True):
        assert p["time"] == t and p["source"] == "tlog:flight.tlog"
        k = int((tlog.time < t).sum())
        lo, hi = sorted((tlog.lat[k - 1], tlog.lat[k]))
        assert lo - 1e-9 <= p["lat"] <= hi + 1e-9  # between the two neighbouring fixes
        lo, hi = sorted((tlog.alt_rel[k - 1], tlog.alt_rel[k]))
        assert lo - 1e-6 <= p["alt_rel"] <= hi + 1e-6 and 0 <= p["heading"] < 360
    with pytest.raises(TelemetryError, match="do not overlap.*--offset"):
        join_positions(tlog, [start + 86_400, start + 86_410])
    shifted = join_positions(tlog, [start + 86_400], offset=-86_400)
    assert shifted[0]["lat"] == pytest.approx(join_positions(tlog, [start])[0]["lat"])


def test_heading_interpolates_the_short_way_round():
    from harvest.telemetry import Track

    t = Track.from_rows("x", [[0, 0, 0, 10, 10, 350, 0, 0], [10, 0, 0, 10, 10, 10, 0, 0]])
    assert t.at([5])[0]["heading"] == pytest.approx(0.0, abs=1e-6)


def test_ground_position_by_hand():
    # nadir, 100 m up, 90 degree field of view: the frame's half width is 100 m on the water
    assert ground_offset(500, 0, 1000, 100.0, 90.0, -90.0) == pytest.approx((0.0, 100.0))
    assert ground_offset(0, -250, 1000, 100.0, 90.0, -90.0) == pytest.approx((50.0, 0.0))  # image up = forward
    pos = {"lat": 0.0, "lon": 10.0, "alt_rel": 100.0, "heading": 0.0}
    cam = Camera(hfov_deg=90.0, pitch_deg=-90.0)
    lat, lon = ground_position(pos, (990, 490, 1010, 510), 1000, 1000, cam)  # box centred at the right edge
    assert lat == pytest.approx(0.0, abs=1e-12)
    assert lon == pytest.approx(10.0 + math.degrees(100.0 / EARTH_RADIUS_M))
    north_up = ground_position({**pos, "heading": 90.0}, (990, 490, 1010, 510), 1000, 1000, cam)
    assert north_up[0] == pytest.approx(-math.degrees(100.0 / EARTH_RADIUS_M))  # heading east: right is south
    # oblique: 45 degrees down, the centre pixel hits the water 100 m ahead; above the horizon: nothing
    assert ground_offset(0, 0, 1000, 100.0, 90.0, -45.0) == pytest.approx((100.0, 0.0))
    assert ground_offset(0, -600, 1000, 100.0, 90.0, -20.0) is None
    assert ground_position({"lat": 1.0, "lon": 2.0, "alt_rel": None}, (0, 0, 1, 1), 10, 10) is None


def test_coco_meta_positions_in_all_three_shapes(realdata, tmp_path):
    summary = ingest(realdata / "seadronessee", tmp_path / "m", TAX, label_format="coco",
                     class_map={"jetski": "boat", "life_saving_appliances": "buoy"})
    assert summary.positioned == 10 + 25 + 24  # video frames, stills, stills with the coordinates in *_ref
    shapes = {f.position["source"] for f in MissionStore.open(tmp_path / "m").view().frames() if f.position}
    assert shapes == {"coco-meta:video", "coco-meta:still", "coco-meta:still(ref-keys)"}


def test_record_with_telemetry_joins_file_times_and_exports_geojson(realdata, tlog, tmp_path):
    start, _ = tlog.airborne
    paths = write_frames(tmp_path / "frames", 4)
    for k, p in enumerate(paths):
        os.utime(p, (start + 30 + 2 * k, start + 30 + 2 * k))
    ws = tmp_path / "ws"
    store = MissionStore.create(ws / "missions" / "m1")
    with store.transaction() as tx:
        tx.update_mission(camera={"hfov_deg": 84.0, "pitch_deg": -90.0})
    Recorder(store, ClusterDetector(), TAX, track=tlog).run(iter_source(str(tmp_path / "frames")))
    frames = store.view().frames()
    assert all(f.position and f.position["source"] == "tlog:flight.tlog" for f in frames)
    assert [f.position["time"] for f in frames] == [start + 30 + 2 * k for k in range(4)]
    from harvest import review

    for f in frames:
        review.apply(store, review.accept_frame, f.frame_id, user=LOCAL)
    export_dataset([store], tmp_path / "e", TAX, ExportOptions(geojson=True))
    geo = json.loads((tmp_path / "e" / "detections.geojson").read_text())
    assert geo["type"] == "FeatureCollection" and len(geo["features"]) == 8
    for feat in geo["features"]:
        lon, lat = feat["geometry"]["coordinates"]
        assert -35.3625 < lat < -35.3615 and 149.165 < lon < 149.167  # near the drone, a few metres up
        assert {"class", "score", "frame_id", "time"} <= set(feat["properties"])
    rows = list(csv.DictReader((tmp_path / "e" / "detections.csv").open()))
    assert len(rows) == 8 and all(r["lat"] for r in rows)


def test_cli_telemetry_and_a_record_whose_clock_is_off(realdata, tmp_path):
    cli = [sys.executable, "-m", "harvest.cli"]
    out = subprocess.run([*cli, "telemetry", realdata / TLOG, "--json"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0
    s = json.loads(out.stdout)
    assert s["positions"] == 2684 and s["airborne"][0].startswith("2015-07-05T00:34:39")
    text = subprocess.run([*cli, "telemetry", realdata / BIN], capture_output=True, text=True, cwd=ROOT).stdout
    assert "5 positions" in text and "0 corrupt packets" in text
    bad = subprocess.run([*cli, "telemetry", tmp_path / "none.tlog"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "no such log file" in bad.stderr
    write_frames(tmp_path / "frames", 2)  # file times are now: years after the 2015 flight
    off = subprocess.run([*cli, "record", tmp_path / "frames", "--telemetry", realdata / TLOG, "--model",
                          ROOT / "models" / "harvest-demo.pt", "--workspace", tmp_path / "ws", "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert off.returncode == 2 and "do not overlap" in off.stderr and "--offset" in off.stderr


def test_map_page_places_the_detections(realdata, tmp_path, monkeypatch):
    from streamlit.testing.v1 import AppTest

    ws = tmp_path / "ws"
    ingest(realdata / "seadronessee", ws / "missions" / "sds", TAX, label_format="coco",
           class_map={"jetski": "boat", "life_saving_appliances": "buoy"})
    monkeypatch.setenv("HARVEST_WORKSPACE", str(ws))
    at = AppTest.from_file(str(ROOT / "app" / "page_map.py"), default_timeout=60)
    at.query_params["mission"] = "sds"
    at.run()
    assert not at.exception, at.exception
    assert "59 positioned frames" in at.caption[0].value
    (table,) = at.dataframe
    assert len(table.value) > 100 and table.value["lat"].between(47, 54).all()


def test_exif_gps_becomes_the_frame_position(tmp_path):
    import io

    from PIL import ExifTags, Image

    from harvest.media import decode_image

    exif = Image.Exif()
    exif[ExifTags.Base.DateTime] = "2021:08:19 11:56:11"
    exif[ExifTags.IFD.GPSInfo] = {1: "N", 2: (53.0, 43.0, 18.0), 3: "E", 4: (7.0, 9.0, 36.0), 5: 0, 6: 40.5}
    buf = io.BytesIO()
    Image.new("RGB", (64, 48), (20, 60, 90)).save(buf, format="JPEG", exif=exif.tobytes())
    decoded = decode_image(buf.getvalue(), "gps.jpg")
    assert decoded.gps["lat"] == pytest.approx(53 + 43 / 60 + 18 / 3600)
    assert decoded.gps["lon"] == pytest.approx(7 + 9 / 60 + 36 / 3600)
    assert decoded.gps["alt_amsl"] == pytest.approx(40.5) and decoded.gps["source"] == "exif"
    assert decoded.gps["time"] == parse_time("2021-08-19T11:56:11Z")
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "gps.jpg").write_bytes(buf.getvalue())
    store = MissionStore.create(tmp_path / "m")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "in")))
    (frame,) = store.view().frames()
    assert frame.position["lat"] == pytest.approx(53.721667, abs=1e-5)


def test_ingest_with_telemetry_and_a_video_with_start_time(realdata, tlog, tmp_path):

    start, _ = tlog.airborne
    # ingest: a labelled folder whose file times fall in the flight
    src = tmp_path / "labelled"
    paths = write_frames(src / "images", 3)
    (src / "labels").mkdir()
    (src / "data.yaml").write_text("names: [boat]\n")
    for k, p in enumerate(paths):
        (src / "labels" / f"{p.stem}.txt").write_text("0 0.5 0.5 0.2 0.2\n")
        os.utime(p, (start + 100 + k, start + 100 + k))
    s = ingest(src, tmp_path / "ws" / "missions" / "lab", TAX, track=tlog)
    assert s.positioned == 3
    frames = MissionStore.open(tmp_path / "ws" / "missions" / "lab").view().frames()
    assert all(f.position["source"] == "tlog:flight.tlog" for f in frames)
    # the same frames a day late: a clear error, and --offset fixes it
    late = tmp_path / "late"
    for k, p in enumerate(write_frames(late / "images", 2, start=10)):
        (late / "labels").mkdir(exist_ok=True)
        (late / "labels" / f"{p.stem}.txt").write_text("0 0.5 0.5 0.2 0.2\n")
        os.utime(p, (start + 86_400 + k, start + 86_400 + k))
    (late / "data.yaml").write_text("names: [boat]\n")
    with pytest.raises(TelemetryError, match="do not overlap"):
        ingest(late, tmp_path / "ws" / "missions" / "late", TAX, track=tlog)
    assert not (tmp_path / "ws" / "missions" / "late").exists()  # nothing was written
    fixed = ingest(late, tmp_path / "ws" / "missions" / "late", TAX, track=tlog, offset=-86_400)
    assert fixed.positioned == 2
    # a video: frame time = --start + its time in the video
    video = write_video(tmp_path / "flight.avi", 4, fps=2, step=30)
    store = MissionStore.create(tmp_path / "ws" / "missions" / "video")
    Recorder(store, ClusterDetector(), TAX, track=tlog).run(iter_source(str(video), start=start + 200))
    times = sorted(f.position["time"] for f in store.view().frames())
    assert times == pytest.approx([start + 200 + 0.5 * k for k in range(4)], abs=0.01)


def test_every_time_harvest_writes_has_milliseconds_and_one_format(tmp_path):
    """Camera frames used to get whole seconds and video frames milliseconds; the 10 Hz telemetry
    join needs the milliseconds everywhere."""
    import re

    from harvest.clock import utc_iso
    from harvest.store.mission import utc_now

    assert utc_iso(1.5) == "1970-01-01T00:00:01.500Z"
    assert utc_iso(parse_time("2015-07-05T00:34:40.25Z")) == "2015-07-05T00:34:40.250Z"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z", utc_now())
