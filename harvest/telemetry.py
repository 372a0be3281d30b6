"""Where the drone was: MAVLink .tlog, ArduPilot DataFlash .bin, EXIF GPS and COCO ``meta`` -> positions.

The only module that reads flight logs (through pymavlink). A :class:`Track` is a time-sorted set of
positions (UTC seconds, lat, lon, altitude relative to home and above mean sea level, heading,
pitch, roll) with the source named, plus how many corrupt packets were skipped: real radio links
drop bytes, and a parser that stops at the first bad packet loses the flight.

* .tlog (a ground station's log: every packet behind an 8-byte µs timestamp): GLOBAL_POSITION_INT
  for position, altitudes and heading, ATTITUDE for pitch and roll (nearest in time).
* .bin (the autopilot's own log): GPS for position, AMSL altitude and course, ATT for attitude;
  relative altitude from POS.RelHomeAlt when logged, else GPS altitude above the first fix.
* DJI's .SRT beside a video (harvest.telemetry_dji reads its cues): a track on the video's own clock
  (``clock`` "video": seconds into that video), so the video's frames join by their place in it, the
  drone's clock (``date``, zone unknown) beside it for anything else; the gimbal's attitude as the
  camera's (``camera_pitch``, ``camera_heading``, ``camera_roll``).
* JPEG EXIF GPS, and the per-image ``meta`` of the SeaDronesSee COCO file in its three shapes
  (video-frame metadata; stills with gps_latitude; stills whose coordinates sit in the *_ref keys).

Interpolation is linear in time (headings the short way round); outside the track it is refused. A
MAVLink log fills a field a packet lacks from its neighbours; a DJI track (``fill_gaps`` False) knows
a value only between two cues that both give it, so a cue without a fix is a gap, not a position.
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
CAMERA_FIELDS = ("camera_pitch", "camera_roll", "camera_heading")


class TelemetryError(ValueError):
    """A log cannot be read, or frame times do not fall inside it; the message says which and why."""


@dataclass
class Track:
    """Positions sorted by time (UTC seconds since the epoch, or seconds into the video where ``clock`` is
    "video"); NaN where a field is unknown."""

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
    clock: str = "utc"  # "video": ``time`` is seconds into the video the log belongs to (a DJI .SRT)
    date: np.ndarray | None = None  # clock "video": the drone's own clock at each row (NaN: not given)
    camera_pitch: np.ndarray | None = None  # a gimbal's attitude, where the log gives it (-90: straight down)
    camera_roll: np.ndarray | None = None
    camera_heading: np.ndarray | None = None
    fill_gaps: bool = True  # False: a value only between two rows that both have it (a DJI .SRT)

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
        """The interpolated position at each time; None outside the track (beyond ``tolerance`` s) and
        where it has no latitude and longitude (a gap of a DJI track)."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if len(self) == 0:
            return [None] * len(t)
        out = []
        inside = (t >= self.time[0] - tolerance) & (t <= self.time[-1] + tolerance)
        tc = np.clip(t, self.time[0], self.time[-1])
        strict = not self.fill_gaps
        columns = {name: getattr(self, name) for name in FIELDS[1:] + CAMERA_FIELDS if getattr(self, name) is not None}
        values = {name: (_interp_angle if name.endswith("heading") else _interp)(tc, self.time, col, strict)
                  for name, col in columns.items()}
        when = _interp(tc, self.time, self.date, True) if self.clock == "video" and self.date is not None else None
        for k in range(len(t)):
            if not inside[k] or not (math.isfinite(values["lat"][k]) and math.isfinite(values["lon"][k])):
                out.append(None)
                continue
            pos = {"time": float(t[k])}
            if self.clock == "video":  # the place in the video, and the drone's clock there
                pos = {"time": None if when is None or not math.isfinite(when[k]) else round(float(when[k]), 3),
                       "video_s": float(t[k])}
            for name, v in values.items():
                pos[name] = None if not math.isfinite(v[k]) else round(float(v[k]), 7)
            pos["source"] = self.source
            out.append(pos)
        return out

    def when(self, t: float) -> str:
        """A time of this track as people read it: UTC, or the place in the video (HH:MM:SS.mmm)."""
        return utc_iso(t)[11:23] if self.clock == "video" else utc_iso(t)

    def by_date(self) -> Track:
        """A video-clock track on the drone's own clock, for frames that are not its video's (images
        with EXIF times): TelemetryError when its cues carry no date."""
        if self.clock != "video":
            return self
        ok = np.isfinite(self.date) if self.date is not None else np.zeros(len(self), bool)
        if not ok.any():
            raise TelemetryError(f"{self.source}: its cues carry no date, so only its own video's frames can "
                                 "be placed with it (record that video)")
        order = np.argsort(self.date[ok], kind="stable")
        pick = {name: getattr(self, name)[ok][order] for name in FIELDS[1:] + CAMERA_FIELDS
                if getattr(self, name) is not None}
        return Track(self.source, self.date[ok][order], **pick, skipped=self.skipped, messages=self.messages,
                     notes=[*self.notes, "joined on the drone's clock (DJI writes no time zone: the one it was set to)"],
                     fill_gaps=self.fill_gaps)

    def summary(self) -> dict:
        air = self.airborne
        fixes = int((np.isfinite(self.lat) & np.isfinite(self.lon)).sum())
        first, last = (self.time[0], self.time[-1]) if len(self) else (None, None)
        video = None
        if self.clock == "video" and len(self):
            video = [self.when(first), self.when(last)]
            dates = self.date[np.isfinite(self.date)] if self.date is not None else np.array([])
            first, last = (dates.min(), dates.max()) if len(dates) else (None, None)
        return {
            "source": self.source,
            "clock": self.clock,
            "positions": fixes,
            "gaps": len(self) - fixes,  # rows without a fix (a DJI cue at 0/0 or N/A)
            "messages": self.messages,
            "packets_skipped": self.skipped,
            "first": None if first is None else utc_iso(first),
            "last": None if last is None else utc_iso(last),
            "video": video,
            "airborne": [self.when(air[0]), self.when(air[1])] if air else None,
            "airborne_seconds": round(air[1] - air[0], 1) if air else 0.0,
            "max_alt_rel_m": round(float(np.nanmax(self.alt_rel)), 2) if len(self) and np.isfinite(self.alt_rel).any() else None,
            "bbox": self.bbox(),
            "notes": self.notes,
        }


def _interp(t, xp, fp, strict: bool = False) -> np.ndarray:
    ok = np.isfinite(fp)
    if ok.sum() == 0:
        return np.full(len(t), np.nan)
    return _known(np.interp(t, xp[ok], fp[ok]), t, xp, ok, strict)


def _interp_angle(t, xp, deg, strict: bool = False) -> np.ndarray:
    ok = np.isfinite(deg)
    if ok.sum() == 0:
        return np.full(len(t), np.nan)
    rad = np.unwrap(np.radians(deg[ok]))
    return _known(np.degrees(np.interp(t, xp[ok], rad)) % 360.0, t, xp, ok, strict)


def _known(values, t, xp, ok, strict: bool) -> np.ndarray:
    """``strict``: NaN where a row next to the time (before or after it) lacks the value: a gap is
    not bridged, and a file that changes shape does not lend one shape's field to the other."""
    if not strict:
        return values
    after = np.clip(np.searchsorted(xp, t, side="left"), 0, len(xp) - 1)
    before = np.clip(np.searchsorted(xp, t, side="right") - 1, 0, len(xp) - 1)
    return np.where(ok[before] & ok[after], values, np.nan)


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
    """A .tlog, a .bin or a DJI .SRT (by extension; anything else is tried as a .tlog)."""
    path = Path(path)
    if not path.is_file():
        raise TelemetryError(f"{path}: no such log file")
    if path.suffix.lower() in (".bin", ".log"):
        return read_dataflash(path)
    if path.suffix.lower() == ".srt":
        return read_srt(path)
    return read_tlog(path)


def read_srt(path: Path) -> Track:
    """A DJI .SRT as a track on its video's clock; TelemetryError naming the file and the line when
    it cannot be read (harvest.telemetry_dji)."""
    from harvest.telemetry_dji import SrtError
    from harvest.telemetry_dji import read_srt as read_cues

    try:
        log = read_cues(path)
    except SrtError as exc:
        raise TelemetryError(str(exc)) from None
    return Track(f"srt:{path.name}", **log.columns(), messages=len(log.cues), notes=log.notes, clock="video",
                 fill_gaps=False)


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
    """Positions for frame times (+ ``offset`` seconds); TelemetryError when none falls in the track.
    The times are the track's clock: UTC, or seconds into the video for a DJI .SRT's track."""
    times = [None if t is None else t + offset for t in frame_times]
    known = [t for t in times if t is not None]
    if not known:
        what = "a place in a video" if track.clock == "video" else "a time (EXIF, video --start or file time)"
        raise TelemetryError(f"no frame has {what} to join with the log {track.source}")
    lo, hi = track.time[0], track.time[-1]
    if max(known) < lo - tolerance or min(known) > hi + tolerance:
        where = " in the video" if track.clock == "video" else ""
        raise TelemetryError(
            f"the frame times ({track.when(min(known))} .. {track.when(max(known))}{where}) do not overlap the log "
            f"{track.source} ({track.when(lo)} .. {track.when(hi)}{where}); fix the clock with --offset SECONDS "
            f"(about {lo - min(known):+.0f} s would align the first frame with the log's start)"
        )
    positions = track.at([t if t is not None else math.nan for t in times], tolerance=tolerance)
    return [p if t is not None else None for p, t in zip(positions, times, strict=True)]
