"""Where the drone was: MAVLink .tlog, ArduPilot DataFlash .bin, EXIF GPS and COCO ``meta`` -> positions.

The only module that reads flight logs (through pymavlink). A :class:`Track` is a time-sorted set of
positions (UTC seconds, lat, lon, altitude relative to home and above mean sea level, heading,
pitch, roll) with the source named, plus how many corrupt packets were skipped: real radio links
drop bytes, and a parser that stops at the first bad packet loses the flight.

* .tlog (a ground station's log: every packet behind an 8-byte µs timestamp): GLOBAL_POSITION_INT
  for position, altitudes and heading, ATTITUDE for pitch and roll (nearest in time).
* .bin (the autopilot's own log): GPS for position, AMSL altitude and course, ATT for attitude;
  relative altitude from POS.RelHomeAlt when logged, else GPS altitude above the first fix.
* JPEG EXIF GPS, and the per-image ``meta`` of the SeaDronesSee COCO file in its three shapes
  (video-frame metadata; stills with gps_latitude; stills whose coordinates sit in the *_ref keys).

Interpolation is linear in time (headings the short way round); outside the track it is refused.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harvest.clock import utc_iso

AIRBORNE_M = 2.0
"""Above this relative altitude the vehicle counts as airborne."""

FIELDS = ("time", "lat", "lon", "alt_rel", "alt_amsl", "heading", "pitch", "roll")


class TelemetryError(ValueError):
    """A log cannot be read, or frame times do not fall inside it; the message says which and why."""


@dataclass
class Track:
    """Positions sorted by time (UTC seconds since the epoch); NaN where a field is unknown."""

    source: str
    time: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt_rel: np.ndarray
    alt_amsl: np.ndarray
    heading: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    skipped: int = 0  # corrupt packets passed over
    messages: int = 0
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.time)

    @classmethod
    def from_rows(cls, source: str, rows: list[tuple], **kw) -> Track:
        arr = np.array(rows, dtype=np.float64).reshape(-1, len(FIELDS))
        arr = arr[np.argsort(arr[:, 0], kind="stable")]
        return cls(source, *(arr[:, k] for k in range(len(FIELDS))), **kw)

    @property
    def airborne(self) -> tuple[float, float] | None:
        """First and last time above AIRBORNE_M metres relative altitude."""
        up = np.flatnonzero(self.alt_rel > AIRBORNE_M)
        if len(up) == 0:
            return None
        return float(self.time[up[0]]), float(self.time[up[-1]])

    def bbox(self) -> tuple[float, float, float, float] | None:
        ok = np.isfinite(self.lat) & np.isfinite(self.lon)
        if not ok.any():
            return None
        return (float(self.lat[ok].min()), float(self.lon[ok].min()), float(self.lat[ok].max()), float(self.lon[ok].max()))

    def at(self, times, *, tolerance: float = 0.0) -> list[dict | None]:
        """The interpolated position at each time; None outside the track (beyond ``tolerance`` s)."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if len(self) == 0:
            return [None] * len(t)
        out = []
        inside = (t >= self.time[0] - tolerance) & (t <= self.time[-1] + tolerance)
        tc = np.clip(t, self.time[0], self.time[-1])
        values = {name: _interp(tc, self.time, getattr(self, name)) for name in FIELDS[1:] if name != "heading"}
        values["heading"] = _interp_angle(tc, self.time, self.heading)
        for k in range(len(t)):
            if not inside[k]:
                out.append(None)
                continue
            pos = {"time": float(t[k])}
            for name, v in values.items():
                pos[name] = None if not math.isfinite(v[k]) else round(float(v[k]), 7)
            pos["source"] = self.source
            out.append(pos)
        return out

    def summary(self) -> dict:
        air = self.airborne
        return {
            "source": self.source,
            "positions": len(self),
            "messages": self.messages,
            "packets_skipped": self.skipped,
            "first": utc_iso(self.time[0]) if len(self) else None,
            "last": utc_iso(self.time[-1]) if len(self) else None,
            "airborne": [utc_iso(air[0]), utc_iso(air[1])] if air else None,
            "airborne_seconds": round(air[1] - air[0], 1) if air else 0.0,
            "max_alt_rel_m": round(float(np.nanmax(self.alt_rel)), 2) if len(self) and np.isfinite(self.alt_rel).any() else None,
            "bbox": self.bbox(),
            "notes": self.notes,
        }


def _interp(t, xp, fp) -> np.ndarray:
    ok = np.isfinite(fp)
    if ok.sum() == 0:
        return np.full(len(t), np.nan)
    return np.interp(t, xp[ok], fp[ok])


def _interp_angle(t, xp, deg) -> np.ndarray:
    ok = np.isfinite(deg)
    if ok.sum() == 0:
        return np.full(len(t), np.nan)
    rad = np.unwrap(np.radians(deg[ok]))
    return np.degrees(np.interp(t, xp[ok], rad)) % 360.0


def parse_time(value: str) -> float:
    """ISO 8601 or 'YYYY:MM:DD HH:MM:SS' (EXIF) -> UTC seconds; a time without zone is taken as UTC."""
    text = str(value).strip().replace("Z", "+00:00")
    if len(text) >= 19 and text[4] == ":" and text[7] == ":":
        text = f"{text[:4]}-{text[5:7]}-{text[8:10]}T{text[11:]}"
    try:
        stamp = dt.datetime.fromisoformat(text.replace(" ", "T", 1))
    except ValueError:
        raise TelemetryError(f"not a time: {value!r} (expected ISO 8601, e.g. 2021-08-19T11:56:11Z)") from None
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=dt.UTC)
    return stamp.timestamp()


# --- MAVLink logs -------------------------------------------------------------------------------------


def read_log(path: str | Path) -> Track:
    """A .tlog or .bin (by extension; anything else is tried as a .tlog)."""
    path = Path(path)
    if not path.is_file():
        raise TelemetryError(f"{path}: no such log file")
    if path.suffix.lower() in (".bin", ".log"):
        return read_dataflash(path)
    return read_tlog(path)


def _connection(path: Path):
    from pymavlink import mavutil

    try:
        return mavutil.mavlink_connection(str(path), robust_parsing=True)
    except Exception as exc:
        raise TelemetryError(f"{path}: cannot open as a MAVLink log ({exc})") from None


def _scan(path: Path, handle) -> tuple[int, int, str | None]:
    """Call ``handle(msg)`` for every good message; returns (corrupt packets skipped, messages, note)."""
    conn = _connection(path)
    skipped = messages = 0
    try:
        while True:
            msg = conn.recv_match()
            if msg is None:
                return skipped, messages, None
            if msg.get_type() == "BAD_DATA":
                skipped += 1
                continue
            messages += 1
            handle(msg)
    except Exception as exc:  # pymavlink can raise on a truncated tail; keep what was read
        return skipped + 1, messages, f"stopped early: {type(exc).__name__}: {exc}"


def read_tlog(path: Path) -> Track:
    rows, attitude = [], []

    def handle(msg) -> None:
        kind = msg.get_type()
        if kind == "GLOBAL_POSITION_INT" and not (msg.lat == 0 and msg.lon == 0):  # 0, 0: no fix yet
            heading = msg.hdg / 100.0 if msg.hdg != 65535 else math.nan
            rows.append([msg._timestamp, msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0,
                         msg.alt / 1000.0, heading, math.nan, math.nan])
        elif kind == "ATTITUDE":
            attitude.append((msg._timestamp, math.degrees(msg.pitch), math.degrees(msg.roll)))

    skipped, messages, note = _scan(path, handle)
    if not rows:
        raise TelemetryError(f"{path}: no GLOBAL_POSITION_INT with a GPS fix in {messages} messages")
    track = Track.from_rows(f"tlog:{path.name}", rows, skipped=skipped, messages=messages)
    _attach_attitude(track, attitude)
    if note:
        track.notes.append(note)
    return track


def read_dataflash(path: Path) -> Track:
    rows, attitude, rel = [], [], []

    def handle(msg) -> None:
        kind = msg.get_type()
        if kind == "GPS" and getattr(msg, "Status", 0) >= 3:
            rows.append([msg._timestamp, msg.Lat, msg.Lng, math.nan, msg.Alt, getattr(msg, "GCrs", math.nan),
                         math.nan, math.nan])
        elif kind == "ATT":
            attitude.append((msg._timestamp, msg.Pitch, msg.Roll))
        elif kind == "POS" and hasattr(msg, "RelHomeAlt"):
            rel.append((msg._timestamp, msg.RelHomeAlt))

    skipped, messages, note = _scan(path, handle)
    if not rows:
        raise TelemetryError(f"{path}: no GPS message with a 3D fix in {messages} messages")
    track = Track.from_rows(f"bin:{path.name}", rows, skipped=skipped, messages=messages)
    if rel:
        r = np.array(rel)
        track.alt_rel = np.interp(track.time, r[:, 0], r[:, 1])
    else:
        track.alt_rel = track.alt_amsl - track.alt_amsl[0]
        track.notes.append("relative altitude: GPS altitude above the first fix (no POS.RelHomeAlt in the log)")
    _attach_attitude(track, attitude)
    if note:
        track.notes.append(note)
    return track


def _attach_attitude(track: Track, attitude: list[tuple[float, float, float]]) -> None:
    if not attitude:
        return
    a = np.array(attitude, dtype=np.float64)
    a = a[np.argsort(a[:, 0], kind="stable")]
    track.pitch = np.interp(track.time, a[:, 0], a[:, 1])
    track.roll = np.interp(track.time, a[:, 0], a[:, 2])


# --- images ---------------------------------------------------------------------------------------


def exif_position(image) -> dict | None:
    """GPS of a PIL image from its EXIF (None when it has none)."""
    from PIL import ExifTags

    try:
        gps = image.getexif().get_ifd(ExifTags.IFD.GPSInfo)
    except Exception:
        return None
    if not gps or 2 not in gps or 4 not in gps:
        return None

    def deg(v) -> float:
        d, m, s = (float(x) for x in v)
        return d + m / 60 + s / 3600

    lat = deg(gps[2]) * (-1 if str(gps.get(1, "N")).upper().startswith("S") else 1)
    lon = deg(gps[4]) * (-1 if str(gps.get(3, "E")).upper().startswith("W") else 1)
    alt = float(gps[6]) * (-1 if gps.get(5) == 1 else 1) if 6 in gps else None
    return {"lat": lat, "lon": lon, "alt_amsl": alt, "alt_rel": None, "heading": None, "pitch": None, "roll": None,
            "time": None, "source": "exif"}


def coco_meta_position(record: dict) -> dict | None:
    """A position from a SeaDronesSee COCO image record's ``meta`` (three shapes; None without one)."""
    meta = record.get("meta")
    if not isinstance(meta, dict):
        return None
    when = meta.get("datetime(utc)") or meta.get("date_time") or record.get("date_time")
    t = None
    if when:
        try:
            t = parse_time(str(when))
        except TelemetryError:
            t = None
    if "latitude" in meta and "longitude" in meta:  # video frames
        return {"time": t, "lat": float(meta["latitude"]), "lon": float(meta["longitude"]),
                "alt_rel": _num(meta.get("height_above_takeoff(meter)")), "alt_amsl": None,
                "heading": _num(meta.get("gimbal_heading(degrees)", meta.get("compass_heading(degrees)"))),
                "pitch": None, "roll": None, "camera_pitch": _pitch_from_gimbal(meta.get("gimbal_pitch(degrees)")),
                "source": "coco-meta:video"}
    lat, lon = meta.get("gps_latitude"), meta.get("gps_longitude")
    shape = "coco-meta:still"
    if lat is None and isinstance(meta.get("gps_latitude_ref"), (int, float)):  # the malformed shape
        lat, lon, shape = meta.get("gps_latitude_ref"), meta.get("gps_longitude_ref"), "coco-meta:still(ref-keys)"
    if lat is None or lon is None:
        return None
    return {"time": t, "lat": float(lat), "lon": float(lon), "alt_rel": _num(meta.get("altitude")), "alt_amsl": None,
            "heading": None, "pitch": None, "roll": None, "camera_pitch": _pitch_from_gimbal(meta.get("gimbal_pitch")),
            "source": shape}


def _num(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _pitch_from_gimbal(v) -> float | None:
    """Camera pitch in our convention: -90 is straight down. SeaDronesSee stills store 90 for nadir."""
    f = _num(v)
    if f is None:
        return None
    return -abs(f)


# --- frame times ----------------------------------------------------------------------------------


def join_positions(track: Track, frame_times: list[float | None], offset: float = 0.0,
                   tolerance: float = 1.0) -> list[dict | None]:
    """Positions for frame times (+ ``offset`` seconds); TelemetryError when none falls in the track."""
    times = [None if t is None else t + offset for t in frame_times]
    known = [t for t in times if t is not None]
    if not known:
        raise TelemetryError("no frame has a time (EXIF, video --start or file time) to join with the log")
    lo, hi = track.time[0], track.time[-1]
    if max(known) < lo - tolerance or min(known) > hi + tolerance:
        raise TelemetryError(
            f"the frame times ({utc_iso(min(known))} .. {utc_iso(max(known))}) do not overlap the log "
            f"{track.source} ({utc_iso(lo)} .. {utc_iso(hi)}); fix the clock with --offset SECONDS "
            f"(about {lo - min(known):+.0f} s would align the first frame with the log's start)"
        )
    positions = track.at([t if t is not None else math.nan for t in times], tolerance=tolerance)
    return [p if t is not None else None for p, t in zip(positions, times, strict=True)]
