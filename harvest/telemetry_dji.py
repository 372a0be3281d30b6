"""DJI's .SRT subtitle telemetry -> typed cues (:class:`DjiCue`), one per subtitle.

DJI drones write an .SRT beside each video: one SubRip cue per frame or per second whose text holds
the drone's clock, its position, its altitude and, on some models, the drone's and the gimbal's
attitude, in a wording that changed with nearly every model. The cues themselves are read by the
``srt`` package (SubRip is its job, and its errors give the place); only DJI's text inside a cue is
read here, by :data:`RULES`: one small named regex per field shape, so a new model's shape is one
more rule. The shapes met in the real files of twelve models (``../shared/realdata/telemetry/dji_srt``):

* ``[latitude: 41.42] [longitude: 2.23]``, also spelt ``[latitude : ..] [longtitude : ..]``
  (Mavic 2, Air 2, Air 2S, Mavic 3: once a frame), with ``[rel_alt: 3.6 abs_alt: 6.4]`` (Mavic 3) or
  ``[altitude: 117.0]`` (above sea level: a Mavic 2 Zoom over Lahore starts at 214 m, the ground
  there) and a date with milliseconds or microseconds (``2022-08-07 13:40:40,774,808``).
* ``GPS(149.0251,-20.2533,16) BAROMETER:1.9`` under ``HOME(..) 2017.08.05 14:11:51`` (Mavic Pro,
  Phantom 4, once a second), ``Hb:1.9`` in place of ``BAROMETER`` on older firmware: the longitude
  first, then the satellites; the barometer is the height above take-off.
* ``GPS(36.6146,-6.1120,0.0M) BAROMETER:0.3M`` (Matrice 300): the *latitude* first (a third value
  in metres marks this shape; DJI_SRT_Parser, where these samples come from, reads it so too, and
  it puts the flight on the coast at Cadiz, where the other order is inland Tanzania).
* ``GPS (-58.85, -34.24, 15), ... H 85.80m, ... F.PRY (2.7°, -7.0°, 110.1°), G.PRY (-24.4°, 0.0°,
  110.4°)`` (Phantom 4 Pro / RTK, Mavic Mini): longitude first, ``H`` the height above home, and
  pitch, roll, yaw of the flight controller and of the gimbal, in that order (checked on p4_rtk:
  flying to its left at 13 m/s the second value sits at -23°, a roll). These shapes carry no date.

A position of 0/0 or N/A is no fix: the cue is a gap (``lat``/``lon`` None), never a position. A
file that is no SubRip, a cue cut off mid-way (a ``<font>`` never closed, a position missing where
the file's other cues have one) and a file with no position at all are :class:`SrtError`, naming the
file and the line, so nothing is recorded with a wrong place.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

NUM = r"[-+]?\d+(?:\.\d+)?"
NA = r"[Nn]/[Aa]"


class SrtError(ValueError):
    """A DJI .SRT that cannot be read as telemetry; the message names the file and the line."""


@dataclass(frozen=True)
class DjiCue:
    """What one cue says. ``start``/``end``: seconds into the video; ``date``: the drone's clock as UTC
    seconds (DJI writes no time zone: it is the zone the drone was set to); None where not given."""

    index: int  # the cue's number
    line: int  # the first and last line of the cue's text in the file (1-based)
    last_line: int
    start: float
    end: float
    date: float | None = None
    gps: bool = False  # the cue has a position field: a fix, or none (0/0, N/A: lat and lon None, a gap)
    lat: float | None = None
    lon: float | None = None
    alt_rel: float | None = None  # metres above take-off (home)
    alt_amsl: float | None = None  # metres above mean sea level
    heading: float | None = None  # the drone's yaw, degrees from north
    pitch: float | None = None
    roll: float | None = None
    gimbal_pitch: float | None = None  # -90 straight down
    gimbal_roll: float | None = None
    gimbal_heading: float | None = None


@dataclass(frozen=True)
class Rule:
    """One shape of one field group: ``read`` turns the match into DjiCue fields."""

    name: str
    pattern: re.Pattern
    read: Callable[[re.Match], dict]


def _position(lat: str, lon: str) -> dict:
    if re.fullmatch(NA, lat) or re.fullmatch(NA, lon) or (float(lat) == 0.0 and float(lon) == 0.0):
        return {"gps": True, "lat": None, "lon": None}  # no fix: a gap
    return {"gps": True, "lat": float(lat), "lon": float(lon)}


def _date(m: re.Match) -> dict:
    year, month, day, hour, minute, second = (int(m.group(k)) for k in range(1, 7))
    stamp = dt.datetime(year, month, day, hour, minute, second, tzinfo=dt.UTC).timestamp()
    return {"date": stamp + int(m.group(7) or 0) / 1000 + int(m.group(8) or 0) / 1e6}


def _attitude(prefix: str) -> Callable[[re.Match], dict]:
    def read(m: re.Match) -> dict:
        return {f"{prefix}pitch": float(m.group(1)), f"{prefix}roll": float(m.group(2)),
                f"{prefix}heading": float(m.group(3)) % 360.0}
    return read


def _pry(label: str) -> re.Pattern:
    """``F.PRY (2.7°, -7.0°, 110.1°)``; the degree sign in whatever bytes it arrived as."""
    return re.compile(rf"\b{label}\s*\(\s*({NUM})[^,)]*,\s*({NUM})[^,)]*,\s*({NUM})[^,)]*\)")


RULES: tuple[Rule, ...] = (
    Rule("bracket latitude/longitude", re.compile(rf"\[latitude\s*:\s*({NUM}|{NA})\]\s*"
                                                  rf"\[longt?itude\s*:\s*({NUM}|{NA})\]"),
         lambda m: _position(m.group(1), m.group(2))),
    Rule("GPS(lat, lon, altitude M)", re.compile(rf"\bGPS\s*\(\s*({NUM}|{NA})\s*,\s*({NUM}|{NA})\s*,\s*{NUM}M\s*\)"),
         lambda m: _position(m.group(1), m.group(2))),
    Rule("GPS(lon, lat, satellites)", re.compile(rf"\bGPS\s*\(\s*({NUM}|{NA})\s*,\s*({NUM}|{NA})\s*,\s*\d+\s*\)"),
         lambda m: _position(m.group(2), m.group(1))),
    Rule("rel_alt/abs_alt", re.compile(rf"\[rel_alt\s*:\s*({NUM})\s+abs_alt\s*:\s*({NUM})\]"),
         lambda m: {"alt_rel": float(m.group(1)), "alt_amsl": float(m.group(2))}),
    Rule("altitude", re.compile(rf"\[altitude\s*:\s*({NUM})\]"), lambda m: {"alt_amsl": float(m.group(1))}),
    Rule("BAROMETER", re.compile(rf"\bBAROMETER\s*:\s*({NUM})M?"), lambda m: {"alt_rel": float(m.group(1))}),
    Rule("Hb", re.compile(rf"\bHb\s*:\s*({NUM})"), lambda m: {"alt_rel": float(m.group(1))}),
    Rule("H (height above home)", re.compile(rf"(?:^|,)\s*H\s+({NUM})m\b"), lambda m: {"alt_rel": float(m.group(1))}),
    Rule("date", re.compile(r"\b(\d{4})[-.](\d{1,2})[-.](\d{1,2})\s+(\d{1,2}):(\d{2}):(\d{2})"
                            r"(?:[.,](\d{3})(?:,(\d{3}))?)?\b"), _date),
    Rule("F.PRY", _pry(r"F\.PRY"), _attitude("")),
    Rule("G.PRY", _pry(r"G\.PRY"), _attitude("gimbal_")),
)


@dataclass(frozen=True)
class SrtLog:
    """The cues of one file, in its order, and the names of the rules its text met."""

    path: Path
    cues: tuple[DjiCue, ...]
    shapes: tuple[str, ...]

    @property
    def gaps(self) -> int:
        return sum(1 for c in self.cues if c.lat is None)

    @property
    def notes(self) -> list[str]:
        """What a summary of the file should say beside its numbers."""
        notes = [f"DJI shapes read: {', '.join(self.shapes)}"]
        if self.gaps:
            notes.append(f"{self.gaps} cues without a GPS fix (0/0 or N/A): gaps, no position is made up for them")
        if all(c.alt_rel is None for c in self.cues):
            notes.append("no height above take-off in this shape: frames are placed, their detections are not")
        return notes

    def columns(self) -> dict[str, np.ndarray | None]:
        """The cues as harvest.telemetry.Track's columns, sorted by their time in the video (NaN where
        a cue does not say; a gimbal column only when some cue gives it)."""
        cues = sorted(self.cues, key=lambda c: c.start)

        def col(name: str) -> np.ndarray:
            return np.array([math.nan if getattr(c, name) is None else getattr(c, name) for c in cues], np.float64)

        out: dict[str, np.ndarray | None] = {"time": col("start")}
        for name in ("lat", "lon", "alt_rel", "alt_amsl", "heading", "pitch", "roll", "date"):
            out[name] = col(name)
        for name, key in (("gimbal_pitch", "camera_pitch"), ("gimbal_roll", "camera_roll"),
                          ("gimbal_heading", "camera_heading")):
            values = col(name)
            out[key] = values if np.isfinite(values).any() else None
        return out


def read_cues(text: str, name: str = "<text>") -> SrtLog:
    """Every cue of an .SRT's text; SrtError naming ``name`` and the line when it cannot be used."""
    import srt

    text = text.lstrip("\ufeff").replace("\r\n", "\n").replace("\r", "\n")
    if not text.strip():
        raise SrtError(f"{name}:1: the file is empty: no subtitle cue, no position")
    try:
        subtitles = list(srt.parse(text))
    except srt.SRTParseError as exc:
        line = text.count("\n", 0, exc.expected_start) + 1
        raise SrtError(f"{name}:{line}: not a subtitle cue (a number, then 'HH:MM:SS,mmm --> HH:MM:SS,mmm', then "
                       f"its text): {_first_lines(exc.unmatched_content)!r}; cut off, or not an .SRT") from None
    if not subtitles:
        raise SrtError(f"{name}:1: no subtitle cue in the file")
    cues, shapes, cursor, line = [], set(), 0, 1
    for sub in subtitles:  # the cue's text begins after its time range's line
        arrow = text.find("-->", cursor)
        after = text.find("\n", arrow) + 1 if arrow >= 0 else cursor
        at = max(after, text.find(sub.content, after))
        line += text.count("\n", cursor, at)
        cursor = at
        cue, used = _cue(sub, line, name)
        cues.append(cue)
        shapes |= used
    if not any(c.gps for c in cues):
        raise SrtError(f"{name}:{cues[0].line}: no position in any of its {len(cues)} cues (no latitude/longitude "
                       f"or GPS(..)): this camera wrote none, so its frames cannot be placed")
    for c in cues:
        if not c.gps:
            raise SrtError(f"{name}:{c.last_line}: cue {c.index} ends without a position, "
                           "where the file's other cues have one: cut off or damaged")
    if all(c.lat is None for c in cues):
        raise SrtError(f"{name}:{cues[0].line}: no cue has a GPS fix (every one is 0/0 or N/A)")
    return SrtLog(Path(name), tuple(cues), tuple(r.name for r in RULES if r.name in shapes))


def _cue(sub, line: int, name: str) -> tuple[DjiCue, set[str]]:
    """One cue's text through every rule; a ``<font>`` left open is a cue cut off mid-way."""
    text = sub.content
    last = line + text.count("\n")
    if "<font" in text and "</font>" not in text:
        raise SrtError(f"{name}:{last}: cue {sub.index} is cut off mid-way (its <font> is never closed): "
                       f"{_last_line(text)!r}")
    values: dict = {}
    used = set()
    for rule in RULES:
        m = rule.pattern.search(text)
        if m is None:
            continue
        for key, value in rule.read(m).items():
            values.setdefault(key, value)
        used.add(rule.name)
    known = {f.name for f in fields(DjiCue)}
    cue = DjiCue(index=sub.index, line=line, last_line=last, start=sub.start.total_seconds(),
                 end=sub.end.total_seconds(), **{k: v for k, v in values.items() if k in known})
    return cue, used


def _first_lines(text: str) -> str:
    return " / ".join(text.strip().split("\n")[:2])[:100]


def _last_line(text: str) -> str:
    return text.rstrip().rsplit("\n", 1)[-1][-80:]


def read_srt(path: str | Path) -> SrtLog:
    """A DJI .SRT file's cues (UTF-8, with or without a byte-order mark)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SrtError(f"{path}: cannot read ({exc.strerror or exc})") from None
    log = read_cues(data.decode("utf-8", errors="replace"), str(path))
    return SrtLog(path, log.cues, log.shapes)


def is_srt(path: str | Path) -> bool:
    return Path(path).suffix.lower() == ".srt"


def srt_beside(video: str | Path) -> Path | None:
    """The video's own .SRT: the file beside it with its stem and the suffix .SRT or .srt."""
    video = Path(video)
    try:
        found = sorted(p for p in video.parent.iterdir() if p.stem == video.stem and is_srt(p) and p.is_file())
    except OSError:
        return None
    return found[0] if found else None
