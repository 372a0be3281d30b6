"""DJI .SRT telemetry on the real files of twelve models: every shape read, every broken file named
with its line, gaps kept as gaps, and a video recorded with its own .SRT beside it."""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harvest.classes import load_taxonomy
from harvest.store import MissionStore
from harvest.telemetry import TelemetryError, read_log
from harvest.telemetry_dji import SrtError, read_cues, read_srt, srt_beside
from tests.conftest import REALDATA
from tests.helpers import write_frames

ROOT = Path(__file__).resolve().parent.parent
SRT_DIR = REALDATA / "telemetry" / "dji_srt"
SAMPLES = sorted(p.name for p in SRT_DIR.glob("*") if p.suffix.lower() == ".srt") if SRT_DIR.is_dir() else []
BROKEN = {  # the line each one is refused at, and why
    "broken_empty.SRT": (1, "empty"),
    "broken_empty2.SRT": (1, "not a subtitle cue"),
    "broken_incomplete.SRT": (117, "cue 20 ends without a position"),
    "broken_incomplete2.SRT": (17, "cue 3 is cut off mid-way"),
    "mavic_2_style.SRT": (1, "not a subtitle cue"),  # cues without a time range: no place in a video
    "mavic_air.SRT": (3, "no position in any of its 2 cues"),
}


def _utc(text: str) -> float:
    return dt.datetime.fromisoformat(text).replace(tzinfo=dt.UTC).timestamp()


@pytest.fixture(scope="module")
def srt_dir(realdata) -> Path:
    return SRT_DIR


@pytest.mark.parametrize("name", SAMPLES)
def test_every_sample_parses_or_is_refused_naming_its_file_and_line(srt_dir, name):
    path = srt_dir / name
    try:
        track = read_log(path)
    except TelemetryError as exc:
        m = re.match(rf"{re.escape(str(path))}:(\d+): ", str(exc))
        assert m, f"the error names no file and line: {exc}"
        assert "\n" not in str(exc)
        if name in BROKEN:
            line, why = BROKEN[name]
            assert int(m.group(1)) == line and why in str(exc)
        else:  # a sample added later may be refused, but only with its place named
            assert int(m.group(1)) >= 1
        return
    assert name not in BROKEN, f"{name} should have been refused"
    s = track.summary()
    assert track.clock == "video" and s["positions"] > 0 and track.source == f"srt:{name}"
    ok = np.isfinite(track.lat)
    assert (np.abs(track.lat[ok]) <= 90).all() and (np.abs(track.lon[ok]) <= 180).all()
    assert (np.diff(track.time) >= 0).all()  # sorted by the place in the video
    mid = track.at([track.time[ok][len(track.time[ok]) // 2]])[0]
    assert mid["source"] == f"srt:{name}" and mid["video_s"] == track.time[ok][len(track.time[ok]) // 2]


def test_each_field_shape_reads_the_values_it_holds(srt_dir):
    p4 = read_srt(srt_dir / "p4_rtk.SRT").cues[0]  # GPS (lon, lat, satellites), H, F.PRY, G.PRY; no date
    assert (p4.lat, p4.lon, p4.alt_rel, p4.date) == (-34.237922, -58.851745, 85.80, None)
    assert (p4.pitch, p4.roll, p4.heading) == (2.7, -7.0, 110.1)
    assert (p4.gimbal_pitch, p4.gimbal_roll, p4.gimbal_heading) == (-24.4, 0.0, 110.4)
    assert (p4.start, p4.end, p4.line) == (0.0, 1.0, 3)
    m3 = read_srt(srt_dir / "MAVIC3.srt").cues[0]  # bracket lat/lon, rel_alt and abs_alt, a date in ms
    assert (m3.lat, m3.lon, m3.alt_rel, m3.alt_amsl) == (3.41531, -3.37440, -2.4, 0.401)
    assert m3.date == pytest.approx(_utc("2021-12-25 12:27:52.373"))
    air = read_srt(srt_dir / "air2s.srt").cues[0]  # a date with microseconds, altitude above the sea only
    assert air.date == pytest.approx(_utc("2022-08-07 13:40:40.774808")) and (air.alt_amsl, air.alt_rel) == (117.0, None)
    zoom = read_srt(srt_dir / "m2zoom.SRT").cues[0]  # DJI's 'longtitude'
    assert (zoom.lat, zoom.lon, zoom.alt_amsl) == (31.452012, 74.398751, 213.983002)
    m300 = read_srt(srt_dir / "matrice_300.srt").cues[0]  # GPS(lat, lon, 0.0M): the latitude first
    assert (m300.lat, m300.lon, m300.alt_rel) == (36.6146, -6.1120, 0.3)
    assert m300.date == _utc("2022-06-21 16:06:17")
    pro = read_srt(srt_dir / "mavic_pro.SRT").cues[0]  # GPS(lon, lat, satellites), BAROMETER, HOME .. date
    assert (pro.lat, pro.lon, pro.alt_rel, pro.start) == (-20.2533, 149.0251, 1.9, 1.0)
    assert pro.date == _utc("2017-08-05 14:11:51")
    old = read_srt(srt_dir / "old_format.SRT").cues[0]  # Hb, and a date without leading zeros
    assert (old.lat, old.lon, old.alt_rel, old.date) == (-20.2533, 149.0251, 1.9, _utc("2017-08-05 14:11:51"))
    mix = read_srt(srt_dir / "mix_p4rtk_mavic2pro.srt")  # two shapes in one file
    assert {"GPS(lon, lat, satellites)", "bracket latitude/longitude"} <= set(mix.shapes)
    assert mix.cues[0].alt_rel == 17.39 and mix.cues[-1].alt_amsl == 120.140999 and mix.cues[-1].alt_rel is None


def test_a_shape_does_not_lend_its_altitude_to_the_other_in_a_mixed_file(srt_dir):
    track = read_log(srt_dir / "mix_p4rtk_mavic2pro.srt")
    first, last = track.at([track.time[0], track.time[-1]])
    assert first["alt_rel"] == 17.39 and first["camera_pitch"] == -27.3
    assert last["alt_rel"] is None and last["camera_pitch"] is None and last["alt_amsl"] == pytest.approx(120.140999)


def _p4_cues(srt_dir, n: int) -> str:
    """The first ``n`` cues of the real P4 RTK file, as its text."""
    blocks = (srt_dir / "p4_rtk.SRT").read_text(encoding="utf-8").replace("\r\n", "\n").split("\n\n")
    return "\n\n".join(blocks[:n]) + "\n"


def test_zero_zero_and_na_are_gaps_not_positions(srt_dir, tmp_path):
    text = _p4_cues(srt_dir, 3)
    second = re.findall(r"GPS \(([^)]*)\)", text)[1]
    gap = tmp_path / "gap.SRT"
    gap.write_text(text.replace(f"GPS ({second})", "GPS (0.000000, 0.000000, 0)"), encoding="utf-8")
    cues = read_srt(gap).cues
    assert [c.lat is None for c in cues] == [False, True, False] and all(c.gps for c in cues)
    track = read_log(gap)
    assert track.summary()["gaps"] == 1 and track.summary()["positions"] == 2
    at = track.at([0.0, 0.5, 1.0, 1.5, 2.0], tolerance=1.0)
    assert at[0]["lat"] == cues[0].lat and at[4]["lat"] == cues[2].lat
    assert at[1] is None and at[2] is None and at[3] is None  # nothing is made up across the gap
    # the real file with N/A cues (no fix yet): gaps too, and the rest of the flight is there
    buggy = read_log(srt_dir / "mavic_pro_buggy.SRT")
    gaps = buggy.time[~np.isfinite(buggy.lat)]
    assert len(gaps) == 16 and all(p is None for p in buggy.at(gaps))
    assert all(p is not None for p in buggy.at(buggy.time[np.isfinite(buggy.lat)]))
    with pytest.raises(SrtError, match=r"x\.SRT:3: no cue has a GPS fix"):
        read_cues(re.sub(r"GPS \([^)]*\)", "GPS (0.000000, 0.000000, 0)", text), "x.SRT")


def _video(path: Path, frames: int, fps: int = 10) -> Path:
    """A short real video (MJPG) of procedural water scenes, the kind the demo model was trained on."""
    import cv2

    from harvest.synth import labelled_scene

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (320, 240))
    for k in range(frames):
        scene = labelled_scene(load_taxonomy().names, 320, 240, seed=k, max_objects=3)
        writer.write(np.asarray(scene.image)[..., ::-1])
    writer.release()
    return path


def test_a_video_with_its_srt_beside_it_is_geotagged_when_recorded(srt_dir, tmp_path):
    from harvest.catalog import placed_detections
    from harvest.review import open_boxes

    n = 25
    video = _video(tmp_path / "DJI_0001.avi", n)
    (tmp_path / "DJI_0001.SRT").write_text(_p4_cues(srt_dir, 4), encoding="utf-8")  # cues at 0, 1, 2, 3 s
    assert srt_beside(video) == tmp_path / "DJI_0001.SRT"
    out = subprocess.run([sys.executable, "-m", "harvest.cli", "record", video, "--model",
                          ROOT / "models" / "harvest-demo.pt", "--workspace", tmp_path / "ws", "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert f"positions from DJI_0001.SRT (found beside the video): {n} of {n} frames placed" in out.stdout
    store = MissionStore.open(tmp_path / "ws" / "missions" / "DJI_0001")
    frames = store.view().frames()
    cues = read_srt(tmp_path / "DJI_0001.SRT").cues
    starts = np.array([c.start for c in cues])
    assert len(frames) == n
    for f in frames:
        p = f.position
        t = p["video_s"]
        assert p["source"] == "srt:DJI_0001.SRT" and 0 <= t <= 2.5 and p["time"] is None  # this shape has no date
        k = int(np.searchsorted(starts, t, side="right")) - 1
        w = (t - starts[k]) / (starts[k + 1] - starts[k])
        for key, field in (("lat", "lat"), ("lon", "lon"), ("alt_rel", "alt_rel"), ("camera_pitch", "gimbal_pitch")):
            a, b = getattr(cues[k], field), getattr(cues[k + 1], field)
            assert p[key] == pytest.approx(a + w * (b - a), abs=1e-6)  # between the two cues around it
    assert any(min(abs(f.position["lat"] - c.lat) for c in cues) > 1e-7 for f in frames)  # not only cues' values
    view = store.view()
    by_frame = {f.frame_id: f for f in frames}
    placed = [p for p in placed_detections("DJI_0001", view, [(f, open_boxes(view, f.frame_id)) for f in frames])
              if p.lat is not None]
    assert placed, "the demo model found nothing to place"
    for p in placed:  # 86 m up, the gimbal 24 degrees down, heading 110: on the water ahead, to the east
        drone = by_frame[p.frame_id].position
        assert drone["lon"] < p.lon < drone["lon"] + 0.05 and abs(p.lat - drone["lat"]) < 0.05


def test_cli_refuses_a_broken_srt_naming_it_with_exit_2(srt_dir, tmp_path):
    cli = [sys.executable, "-m", "harvest.cli"]
    broken = srt_dir / "broken_incomplete2.SRT"
    write_frames(tmp_path / "frames", 2)
    out = subprocess.run([*cli, "record", tmp_path / "frames", "--telemetry", broken, "--model",
                          ROOT / "models" / "harvest-demo.pt", "--workspace", tmp_path / "ws", "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and out.stderr.strip().splitlines() == [out.stderr.strip()]
    assert out.stderr.startswith(f"error: {broken}:17: ") and not (tmp_path / "ws" / "missions").exists()
    video = _video(tmp_path / "clip.avi", 2)  # its own .SRT beside it, cut off: found, refused, named
    (tmp_path / "clip.SRT").write_bytes((srt_dir / "broken_incomplete.SRT").read_bytes())
    found = subprocess.run([*cli, "record", video, "--model", ROOT / "models" / "harvest-demo.pt", "--workspace",
                            tmp_path / "ws", "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert found.returncode == 2 and found.stderr.startswith(f"error: {tmp_path / 'clip.SRT'}:117: ")
    assert "found beside the video" in found.stderr and not (tmp_path / "ws" / "missions").exists()
    tel = subprocess.run([*cli, "telemetry", srt_dir / "broken_empty.SRT"], capture_output=True, text=True, cwd=ROOT)
    assert tel.returncode == 2 and f"{srt_dir / 'broken_empty.SRT'}:1: " in tel.stderr
    s = json.loads(subprocess.run([*cli, "telemetry", srt_dir / "mavic_pro_buggy.SRT", "--json"], capture_output=True,
                                  text=True, cwd=ROOT).stdout)
    assert (s["positions"], s["gaps"], s["clock"], s["video"]) == (530, 16, "video", ["00:00:01.000", "00:09:06.000"])
    # ingest: images join on the drone's clock in the cues; a shape without one is refused, naming it
    src = tmp_path / "labelled"
    (src / "labels").mkdir(parents=True)
    (src / "data.yaml").write_text("names: [boat]\n")
    for k, p in enumerate(write_frames(src / "images", 2)):
        (src / "labels" / f"{p.stem}.txt").write_text("0 0.5 0.5 0.2 0.2\n")
        when = _utc("2017-08-05 14:15:00") + k
        os.utime(p, (when, when))
    no_date = subprocess.run([*cli, "ingest", src, "--telemetry", srt_dir / "p4_rtk.SRT", "--workspace",
                              tmp_path / "ws", "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert no_date.returncode == 2 and "p4_rtk.SRT: its cues carry no date" in no_date.stderr
    good = subprocess.run([*cli, "ingest", src, "--telemetry", srt_dir / "mavic_pro.SRT", "--workspace",
                           tmp_path / "ws", "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert good.returncode == 0, good.stderr
    positions = [f.position for f in MissionStore.open(tmp_path / "ws" / "missions" / "labelled").view().frames()]
    assert len(positions) == 2 and all(p["source"] == "srt:mavic_pro.SRT" and -20.26 < p["lat"] < -20.25
                                       for p in positions)
