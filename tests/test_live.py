"""Live capture keeps only the newest frame: a real video file played as a live source faster than
the model, the drop count, flat memory, and a run stopped by SIGTERM and resumed; a real MPEG-TS stream
on loopback UDP that stops, is said to have stopped, and comes back."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np
from PIL import Image

from harvest.onboard.live import LiveSource
from harvest.store import MissionStore
from tests.helpers import stop_process_group, write_frames

ROOT = Path(__file__).resolve().parent.parent


def make_video(path: Path, n: int, fps: float = 30.0, scenes: int | None = None) -> Path:
    """``n`` frames at ``fps``: ``scenes`` synthetic scenes (default ``n``) in turn, each frame marked in its
    corner, so no two frames of a video are alike (a long video costs a few scenes, not one per frame)."""
    import cv2

    frames = write_frames(path.parent / f"{path.stem}_frames", min(n, scenes or n))
    rgbs = [np.asarray(Image.open(p).convert("RGB")) for p in frames]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (160, 120))
    for k in range(n):
        rgb = rgbs[k % len(rgbs)].copy()
        rgb[:6, :6] = (k * 7) % 256  # every frame distinct, even after compression (mark and scene together)
        writer.write(np.ascontiguousarray(rgb[..., ::-1]))
    writer.release()
    return path


def consume(source: LiveSource, seconds_per_frame: float) -> int:
    taken = 0
    for _ in source.frames():
        time.sleep(seconds_per_frame)  # a model slower than the camera
        taken += 1
    return taken


def test_a_slow_consumer_gets_the_newest_frames_and_every_other_one_is_counted_dropped(tmp_path):
    video = make_video(tmp_path / "v.avi", 90)
    live = LiveSource(str(video), speed=4.0)  # 120 frames a second
    taken = consume(live, 0.03)  # about 33 a second
    s = live.stats
    assert s.seen == 90 and taken == s.taken
    assert s.taken + s.dropped == s.seen and s.dropped > 20
    assert s.effective_fps > 10


def test_memory_stays_flat_however_long_the_flight(tmp_path):
    peaks = []
    for n in (60, 240):
        video = make_video(tmp_path / f"v{n}.avi", n, scenes=60)
        live = LiveSource(str(video), speed=8.0)
        tracemalloc.start()
        consume(live, 0.02)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert live.stats.dropped > 0
    assert peaks[1] < 1.5 * peaks[0], peaks  # four times the frames, not four times the memory


def test_max_fps_caps_the_work(tmp_path):
    video = make_video(tmp_path / "v.avi", 60)
    live = LiveSource(str(video), max_fps=10.0)  # the video plays at 30 fps for 2 s
    taken = consume(live, 0.0)
    assert 12 <= taken <= 25 and live.stats.dropped >= 30


def test_record_live_through_the_cli_then_sigterm_then_resume(demo_model, tmp_path):
    video = make_video(tmp_path / "flight.avi", 150, fps=30.0)  # 5 s at its own speed
    ws = tmp_path / "ws"
    cmd = [sys.executable, "-m", "harvest.cli", "record", str(video), "--live", "--model", str(demo_model),
           "--imgsz", "160", "--mission", "live", "--workspace", str(ws), "--quiet"]
    fast = subprocess.run([*cmd, "--speed", "10"], capture_output=True, text=True, cwd=ROOT)
    assert fast.returncode == 0, fast.stderr
    m = re.search(r"live: (\d+) frames seen, (\d+) taken, (\d+) dropped", fast.stdout)
    assert m, fast.stdout
    seen, taken, dropped = map(int, m.groups())
    assert seen == 150 and taken + dropped == seen and dropped > 0
    first = len(MissionStore.open(ws / "missions" / "live").view().frames())
    assert 0 < first <= taken
    # played at its own speed, stopped by SIGTERM once it has taken new frames (their originals are on
    # disk) but long before its next timed commit: what was taken is committed by the signal's unwinding
    long = make_video(tmp_path / "long.avi", 900, fps=30.0, scenes=150)  # 30 s: a slow machine cannot reach its end
    originals = ws / "missions" / "live" / "originals"

    def written() -> int:  # originals complete on disk (a write in progress is a hidden temp file)
        return sum(1 for p in originals.iterdir() if not p.name.startswith("."))

    proc = subprocess.Popen([*cmd[:4], str(long), *cmd[5:]], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, start_new_session=True,
                            env={**os.environ, "HARVEST_STOP_S": "45"})  # a stop that hangs says where, in err
    try:
        deadline = time.monotonic() + 60
        while written() <= first and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
        os.kill(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=60)  # its last commit's sync may wait on a busy disk
    finally:  # a recorder that did not end on SIGTERM fails the test, and is not left running
        stop_process_group(proc)
    assert proc.returncode == 130, out + err
    assert "interrupted, all taken frames committed" in out
    view = MissionStore.open(ws / "missions" / "live").view()
    assert len(view.frames()) > first
    assert written() == len(view.frames())  # every original written is named by the log
    assert len({f.frame_id for f in view.frames()}) == len(view.frames())
    assert len(view.mission["runs"]) == 2


SENDER = """
import sys, time
import cv2, numpy as np
out = cv2.VideoWriter(sys.argv[1], cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"MPEG"), 25, (160, 120))
assert out.isOpened()
k = 0
while True:  # until it is stopped, as a camera's encoder would
    frame = np.full((120, 160, 3), (k * 5) % 256, np.uint8)
    cv2.putText(frame, str(k), (20, 80), cv2.FONT_HERSHEY_SIMPLEX, 1.5, (255, 255, 255), 2)
    out.write(frame)
    k += 1
    time.sleep(0.04)
"""


def free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def send_stream(port: int) -> subprocess.Popen:
    """A real MPEG-TS stream (MPEG-2 video, 25 frames/s) on loopback UDP, by FFmpeg inside OpenCV,
    until it is stopped: what `ffmpeg -f mpegts udp://...` sends."""
    return subprocess.Popen([sys.executable, "-c", SENDER, f"udp://127.0.0.1:{port}/live.ts"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def test_a_stream_that_stops_is_said_after_a_few_seconds_and_awaited_until_it_comes_back(tmp_path):
    port = free_udp_port()
    url = f"udp://127.0.0.1:{port}"
    senders = [send_stream(port)]
    notices: list[str] = []

    def notice(message: str) -> None:
        notices.append(message)
        if "no frame" in message and len(senders) == 1:  # the link comes back once it was said
            senders.append(send_stream(port))

    try:
        live = LiveSource(url, stall_s=1.0, on_notice=notice)
        after = 0
        for k, _ in enumerate(live.frames()):
            if k == 10:
                senders[0].terminate()  # the stream ends; the recorder must not
            if any("again" in n for n in notices):
                after += 1
                if after == 10:
                    break
    finally:
        for s in senders:
            s.kill()
            s.wait()
    assert re.fullmatch(rf"live: no frame from {url} for 1 s; still waiting, the link may come back "
                        r"\(Ctrl-C stops the recording\)", notices[0]), notices
    assert re.fullmatch(rf"live: frames from {url} again, after \d+ s without", notices[-1]), notices
    assert live.stats.stalls == 1 and live.stats.longest_stall_s >= 1.0
    assert "1 stall without frames (longest" in live.stats.line()


def test_record_live_from_a_stream_that_ends_says_so_keeps_waiting_and_stops_on_sigterm(demo_model, tmp_path):
    port = free_udp_port()
    ws = tmp_path / "ws"
    sender = send_stream(port)
    proc = subprocess.Popen([sys.executable, "-m", "harvest.cli", "record", f"udp://127.0.0.1:{port}", "--live",
                             "--stall-warning", "2", "--model", str(demo_model), "--imgsz", "160", "--mission", "link",
                             "--workspace", str(ws), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, start_new_session=True,
                            env={**os.environ, "HARVEST_STOP_S": "45"})  # a stop that hangs says where, in `lines`
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    originals = ws / "missions" / "link" / "originals"
    try:
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline and not (
                originals.is_dir() and sum(1 for p in originals.iterdir() if not p.name.startswith(".")) >= 3):
            time.sleep(0.1)
        sender.kill()  # the stream ends, with the recorder taking frames
        sender.wait()
        deadline = time.monotonic() + 30
        while proc.poll() is None and time.monotonic() < deadline and not any("no frame" in n for n in lines):
            time.sleep(0.1)
        assert any(f"live: no frame from udp://127.0.0.1:{port} for 2 s; still waiting" in n for n in lines), lines
        time.sleep(3)
        assert proc.poll() is None, lines  # still waiting for the link
        os.kill(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)  # its last commit's sync may wait on a busy disk
    finally:
        sender.kill()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, out + "".join(lines)
    assert "interrupted, all taken frames committed" in out and "1 stall without frames" in out, out
    assert len(MissionStore.open(ws / "missions" / "link").view().frames()) >= 3
