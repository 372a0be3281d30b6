"""Live MAVLink on loopback: a real pymavlink sender at 10 Hz, frames recorded meanwhile carry what
was sent, the sender killed mid-run leaves the recorder running, and the stream is kept as a .tlog."""

from __future__ import annotations

import math
import socket
import threading
import time

from harvest.classes import load_taxonomy
from harvest.onboard.mavlink_live import MavlinkLink
from harvest.onboard.recorder import RecordOptions
from harvest.onboard.run import RecordRun, record
from harvest.telemetry import read_log
from tests.test_live import make_video

LAT0, LON0, RATE = 47.6700000, 9.2700000, 1e-5  # degrees; the vehicle moves north RATE deg/s


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bound(port: int) -> bool:
    """Someone listens on the UDP port (we cannot bind it ourselves)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


class Sender(threading.Thread):
    """A flight controller on loopback: HEARTBEAT, GLOBAL_POSITION_INT and ATTITUDE at 10 Hz, for at
    most ``seconds`` (bounded), lat = LAT0 + RATE * (t - t0)."""

    def __init__(self, port: int, seconds: float):
        super().__init__(daemon=True)
        self.port, self.seconds, self.stop = port, seconds, threading.Event()
        self.t0, self.last = time.time(), 0.0

    def run(self) -> None:
        from pymavlink import mavutil

        deadline = time.time() + 30
        while not self.stop.is_set() and time.time() < deadline and not _bound(self.port):
            time.sleep(0.05)  # the recorder loads its model first, then listens
        self.t0 = time.time()
        out = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}", source_system=1)
        k = 0
        while not self.stop.is_set() and time.time() - self.t0 < self.seconds:
            t = time.time() - self.t0
            out.mav.heartbeat_send(2, 3, 0, 0, 4)  # quadrotor, ArduPilot
            out.mav.global_position_int_send(int(t * 1000), int(round((LAT0 + RATE * t) * 1e7)), int(LON0 * 1e7),
                                             120_000, 30_000, 0, 0, 0, 9000)
            out.mav.attitude_send(int(t * 1000), 0.0, math.radians(-5), 0.0, 0, 0, 0)
            self.last = t
            k += 1
            time.sleep(max(0.0, self.t0 + k * 0.1 - time.time()))
        out.close()


def test_frames_carry_the_sent_positions_and_a_dead_link_never_stops_the_recording(demo_model, tmp_path):
    port = free_udp_port()
    video = make_video(tmp_path / "flight.avi", 120, fps=30.0)  # 4 s at its own speed
    sender = Sender(port, seconds=1.8)  # dies before the video ends
    run = RecordRun(source=str(video), mission_root=tmp_path / "ws" / "missions" / "live", model=demo_model,
                    live=True, mavlink=f"udpin:127.0.0.1:{port}")
    sender.start()
    store, summary = record(run, RecordOptions(imgsz=160), load_taxonomy())
    sender.join(timeout=5)
    frames = store.view().frames()
    placed = [f for f in frames if f.position]
    assert summary.frames == len(frames) > 0 and 0 < len(placed) < len(frames)  # the run went on unplaced
    for f in placed:  # what was sent, interpolated at the frame's capture time (held up to 1 s beyond either end)
        pos = f.position
        expected = LAT0 + RATE * min(max(pos["time"] - sender.t0, 0.0), sender.last)
        assert abs(pos["lat"] - expected) < RATE * 0.1 + 2e-7, (pos, expected)
        assert abs(pos["lon"] - LON0) < 1e-6 and abs(pos["alt_rel"] - 30.0) < 0.01 and abs(pos["heading"] - 90) < 0.01
    late = [f for f in frames if not f.position]
    assert all(f.taken_at > placed[0].taken_at for f in late[-3:])  # frames after the link died
    link = summary.link
    assert link["positions"] >= 10 and link["messages"] >= 3 * link["positions"] - 3
    assert "frames without a position" in summary.line()
    assert store.view().mission["links"][-1]["positions"] == link["positions"]
    track = read_log(store.root / "mavlink.tlog")  # the raw stream, joinable again later
    assert len(track) == link["positions"]


def test_a_link_that_never_answers_or_cannot_open_is_a_state_not_an_error():
    silent = MavlinkLink(f"udpin:127.0.0.1:{free_udp_port()}")
    broken = MavlinkLink("tcp:127.0.0.1:1")  # refused
    deadline = time.monotonic() + 30
    while broken.state()["error"] is None and time.monotonic() < deadline:  # its reader thread has tried
        time.sleep(0.1)
    time.sleep(1.0)  # and the silent one has listened a while
    try:
        assert silent.positions_at([time.time()]) == [None] and silent.state()["messages"] == 0
        state = broken.state()
        assert state["positions"] == 0 and state["error"] and "127.0.0.1:1" in state["error"]
    finally:
        silent.close()
        broken.close()
