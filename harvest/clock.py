"""The one time format of harvest: UTC ISO 8601 with milliseconds and a ``Z``.

Frame times are joined with telemetry at 10 Hz and more, so every time that harvest writes (a
camera frame's capture time, a video frame's, a file's, an event's) keeps its milliseconds.
"""

from __future__ import annotations

import datetime as dt


def utc_iso(seconds: float | None = None) -> str:
    """``seconds`` since the epoch (default: now) as ``2026-12-13T08:35:45.123Z``."""
    when = dt.datetime.now(dt.UTC) if seconds is None else dt.datetime.fromtimestamp(float(seconds), dt.UTC)
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")
