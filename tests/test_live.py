"""Live capture keeps only the newest frame: a real video file played as a live source faster than
the model, the drop count, flat memory, and a run stopped by SIGTERM and resumed."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
from PIL import Image

from harvest.onboard.live import LiveSource
from harvest.store import MissionStore
from tests.helpers import write_frames

ROOT = Path(__file__).resolve().parent.parent


def make_video(path: Path, n: int, fps: float = 30.0) -> Path:
    import cv2

    frames = write_frames(path.parent / f"{path.stem}_frames", n)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (160, 120))
    for k, p in enumerate(frames):
        rgb = np.asarray(Image.open(p).convert("RGB")).copy()
        rgb[:6, :6] = (k * 7) % 256  # every frame distinct, even after compression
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
        video = make_video(tmp_path / f"v{n}.avi", n)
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
    long = make_video(tmp_path / "long.avi", 900, fps=30.0)  # 30 s: a slow machine cannot reach its end
    originals = ws / "missions" / "live" / "originals"

    def written() -> int:  # originals complete on disk (a write in progress is a hidden temp file)
        return sum(1 for p in originals.iterdir() if not p.name.startswith("."))

    proc = subprocess.Popen([*cmd[:4], str(long), *cmd[5:]], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, start_new_session=True)
    deadline = time.monotonic() + 60
    while written() <= first and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert proc.poll() is None, proc.communicate()
    os.kill(proc.pid, signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, out + err
    assert "interrupted, all taken frames committed" in out
    view = MissionStore.open(ws / "missions" / "live").view()
    assert len(view.frames()) > first
    assert written() == len(view.frames())  # every original written is named by the log
    assert len({f.frame_id for f in view.frames()}) == len(view.frames())
    assert len(view.mission["runs"]) == 2
