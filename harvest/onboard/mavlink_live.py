"""Live MAVLink positions for ``harvest record --mavlink URL``: the flight controller's own stream.

A background thread reads a pymavlink connection (``udpin:0.0.0.0:14550``, ``/dev/ttyACM0`` with a
baud rate, ``tcp:host:port``), keeps every GLOBAL_POSITION_INT (with the latest ATTITUDE's pitch and
roll) and writes the raw stream beside the mission as a .tlog, so the flight can be joined again
later with ``--telemetry``. Each frame gets the position interpolated at its capture time, as with
a saved log.

A link that drops, never answers or cannot even be opened never stops the recording: the reader
keeps trying, frames outside the received track get no position, and the link state (messages,
positions, gaps, the last fix, the last error) goes into the mission and the run's summary.
"""

from __future__ import annotations

import bisect
import contextlib
import math
import struct
import threading
import time
from pathlib import Path

import numpy as np

from harvest.telemetry import Track

GAP_S = 1.0
"""Silence longer than this is a gap in the link; frames more than this from a fix get no position."""
RETRY_S = 1.0


class MavlinkLink:
    """The positions a live MAVLink link has delivered so far (a Track that grows)."""

    def __init__(self, url: str, *, baud: int = 57600, tlog: str | Path | None = None):
        self.url, self.baud = url, int(baud)
        self.tlog = Path(tlog) if tlog else None
        self.messages = self.gaps = 0
        self.error: str | None = None
        self._rows: list[list[float]] = []
        self._times: list[float] = []  # the rows' times, for bisect
        self._attitude = (math.nan, math.nan)
        self._last_message: float | None = None
        self._log = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="harvest-mavlink", daemon=True)
        self._thread.start()

    # --- the reader ----------------------------------------------------------------------------------
    def _connect(self):
        from pymavlink import mavutil

        # retries=0: pymavlink would sleep and print between its own retries; this loop retries instead
        conn = mavutil.mavlink_connection(self.url, baud=self.baud, source_system=255, robust_parsing=True, retries=0)
        if self.tlog is not None and self._log is None:
            self.tlog.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.tlog, "ab")  # noqa: SIM115 - kept open for the whole link, closed in close()
        return conn

    def _read(self) -> None:
        conn = None
        while not self._stop.is_set():
            if conn is None:
                try:
                    conn = self._connect()
                except Exception as exc:  # no device, refused, bad URL: note it and try again
                    self.error = f"{self.url}: {type(exc).__name__}: {exc}"
                    self._stop.wait(RETRY_S)
                    continue
            try:
                msg = conn.recv_match(blocking=True, timeout=0.25)
            except Exception as exc:  # a link that broke: reopen it
                self.error = f"{self.url}: {type(exc).__name__}: {exc}"
                conn = _close(conn)
                continue
            now = time.time()
            with self._lock:
                if self._last_message is not None and now - self._last_message > GAP_S and msg is not None:
                    self.gaps += 1
                if msg is None or msg.get_type() == "BAD_DATA":
                    continue
                self.messages += 1
                self._last_message = now
                if self._log is not None:  # a .tlog: each packet behind its µs timestamp, as ground stations write it
                    self._log.write(struct.pack(">Q", int(getattr(msg, "_timestamp", now) * 1e6) & ~3)
                                    + msg.get_msgbuf())
                    if self.messages % 50 == 0:
                        self._log.flush()
                kind = msg.get_type()
                if kind == "ATTITUDE":
                    self._attitude = (math.degrees(msg.pitch), math.degrees(msg.roll))
                elif kind == "GLOBAL_POSITION_INT" and not (msg.lat == 0 and msg.lon == 0):
                    heading = msg.hdg / 100.0 if msg.hdg != 65535 else math.nan
                    when = getattr(msg, "_timestamp", now)
                    self._rows.append([when, msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0,
                                       msg.alt / 1000.0, heading, *self._attitude])
                    self._times.append(when)
        _close(conn)

    # --- what the recorder asks ----------------------------------------------------------------------
    def positions_at(self, times) -> list[dict | None]:
        """The position at each frame time, None where the link had no fix within GAP_S. Only the
        fixes around the asked times are read, so the cost stays flat over a long flight."""
        known = [math.nan if t is None else float(t) for t in times]
        finite = [t for t in known if math.isfinite(t)]
        if not finite:
            return [None] * len(known)
        with self._lock:  # fixes arrive in time order
            lo = bisect.bisect_left(self._times, min(finite) - 2 * GAP_S)
            hi = bisect.bisect_right(self._times, max(finite) + 2 * GAP_S)
            rows = [list(r) for r in self._rows[lo:hi]]
        if not rows:
            return [None] * len(known)
        track = Track.from_rows(f"mavlink:{self.url}", rows)
        out = track.at(known, tolerance=GAP_S)
        # inside the track but inside a gap of the link: no position either
        for k, t in enumerate(known):
            if out[k] is not None and _seconds_to_nearest_fix(track.time, t) > GAP_S:
                out[k] = None
        return out

    def state(self) -> dict:
        with self._lock:
            last = self._rows[-1] if self._rows else None
            return {
                "url": self.url, "messages": self.messages, "positions": len(self._rows), "gaps": self.gaps,
                "last_fix": None if last is None else {"time": last[0], "lat": last[1], "lon": last[2],
                                                       "alt_rel": last[3]},
                "error": self.error, "tlog": str(self.tlog) if self.tlog else None,
            }

    def line(self) -> str:
        s = self.state()
        text = f"mavlink {self.url}: {s['messages']} messages, {s['positions']} positions, {s['gaps']} gaps"
        return text + (f", last error: {s['error']}" if s["error"] and not s["positions"] else "")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)
        if self._log is not None:
            self._log.close()


def _seconds_to_nearest_fix(times: np.ndarray, t: float) -> float:
    if not math.isfinite(t) or len(times) == 0:
        return math.inf
    k = int(np.searchsorted(times, t))
    near = [abs(times[j] - t) for j in (k - 1, k) if 0 <= j < len(times)]
    return min(near)


def _close(conn):
    if conn is not None:
        with contextlib.suppress(Exception):  # closing a broken link may fail too; it is gone either way
            conn.close()
    return None
