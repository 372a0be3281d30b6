"""The one time format of harvest: UTC ISO 8601 with milliseconds and a ``Z``; the app's clock.

Frame times are joined with telemetry at 10 Hz and more, so every time that harvest writes (a
camera frame's capture time, a video frame's, a file's, an event's) keeps its milliseconds.

:func:`now` and :func:`monotonic` are the clock the app's sessions and login throttle run on: the
system's, moved on by the seconds in the file that ``$HARVEST_CLOCK_SKEW_FILE`` names, where it is set
(tests set it, so a test moves a server's clock on instead of sleeping through a session's time or a
login wait). Only forwards: a session can end sooner that way, never last longer.
"""

from __future__ import annotations

import datetime as dt
import os
import time

SKEW_FILE_ENV = "HARVEST_CLOCK_SKEW_FILE"


def skew() -> float:
    """Seconds the clock is moved on: the number in ``$HARVEST_CLOCK_SKEW_FILE`` (0 where the variable is
    not set, or the file is missing or holds no number; never below 0)."""
    path = os.environ.get(SKEW_FILE_ENV)
    if not path:
        return 0.0
    try:
        with open(path, encoding="utf-8") as fh:
            return max(0.0, float(fh.read().strip() or 0))
    except (OSError, ValueError):
        return 0.0


def now() -> float:
    """Seconds since the epoch, as :func:`time.time`, moved on by :func:`skew`."""
    return time.time() + skew()


def monotonic() -> float:
    """:func:`time.monotonic`, moved on by :func:`skew`."""
    return time.monotonic() + skew()


def utc_iso(seconds: float | None = None) -> str:
    """``seconds`` since the epoch (default: now) as ``2026-12-13T08:35:45.123Z``."""
    when = dt.datetime.now(dt.UTC) if seconds is None else dt.datetime.fromtimestamp(float(seconds), dt.UTC)
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")
