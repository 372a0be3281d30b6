"""What the first page of a server just started would make, made before the server takes its first page.

A Streamlit server runs the page's script only when a browser asks for it, so the first operator of a
``harvest app`` just started used to wait for everything at once: the page's imports (pandas among
them, which Streamlit's component serialisation imports on first use), the mission's log parsed, the
review order fitted or its prior loaded, and the first frame decoded and encoded: 6.1 s at 100,000
frames (bench/review_pace.py, ``first_frame_fresh``), against 1.6 s for a server that had served a
page. :func:`before_serving` does that work in the server's own process, into the very caches the
pages read (app/stores.py's stores, app/frame_media.py's pictures and crops, the order's and the
digests' memos), before Streamlit listens: for a time budget in the server's start, the rest on a
thread while it serves.

It renders nothing and decides nothing: it calls what the Review page calls, with the page's defaults
(the queue of frames to review, all classes), for each mission of the workspace.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass

BUDGET_S = 20.0
"""How long the server's start may wait for the warm-up; what is left is done on a thread, serving."""


@dataclass(frozen=True)
class Warmed:
    mission: str
    frames: int
    seconds: float
    first_frame: str | None  # the id of the first frame of its queue, its picture and crops made


def imports() -> None:
    """The modules the pages import, and pandas (Streamlit's component serialisation imports it when
    the editor first mounts: about 0.5 s on these cores)."""
    import frame_media  # noqa: F401
    import pandas  # noqa: F401
    import stores  # noqa: F401
    import track_strip  # noqa: F401

    import harvest.review  # noqa: F401
    import harvest.viz  # noqa: F401


def warm_mission(name: str, names: list[str]) -> Warmed:
    """Open a mission, order its queue as the Review page does, and make its first frame's picture,
    its boxes' crops and its tracks' strip crops."""
    import frame_media
    import stores

    from harvest import review
    from harvest.classes import load_taxonomy
    from harvest.review.tracks import link_in_background, track_detections, tracks_near

    t0 = time.perf_counter()
    s = stores.store(name)
    view = s.view()
    taxonomy = load_taxonomy(os.environ.get("HARVEST_CLASSES") or None)
    queue = review.review_queue(s, taxonomy, user=None, others=[stores.store(n) for n in names], refit="wait")
    ids = queue.frame_ids
    first = ids[0] if ids else None
    if first is not None:
        queue[0]  # noqa: B018 - its reason and source, made once
        frame = view.frame(first)
        boxes = review.open_boxes(view, first)
        frame_media.frame_image(str(s.root / frame.original))
        frame_media.crops(s, boxes)
        link_in_background(s)
        wanted = {d.track_id for d in boxes if d.track_id}
        near = tracks_near(view, first) if wanted else {}
        frame_media.crops(s, [d for tid in wanted if tid in near for d in track_detections(view, near[tid])])
    return Warmed(name, int(view.counts()["frames"]), time.perf_counter() - t0, first)


def before_serving(budget_s: float = BUDGET_S, say=print) -> list[Warmed]:
    """Warm the workspace's missions for up to ``budget_s`` seconds (the first one always whole), then
    go on with the rest on a daemon thread. A mission that cannot be warmed (a broken log) is said
    and skipped: its page names the problem when it is opened."""
    import stores

    t0 = time.perf_counter()
    imports()
    names = stores.mission_names()
    done: list[Warmed] = []
    for k, name in enumerate(names):
        if k and time.perf_counter() - t0 > budget_s:
            say(f"harvest app: warming {len(names) - k} more missions while serving", flush=True)
            threading.Thread(target=_warm_all, args=(names[k:], names), name="harvest-warmup", daemon=True).start()
            break
        got = _warm_one(name, names, say)
        if got is not None:
            done.append(got)
    if done:
        frames = sum(w.frames for w in done)
        say(f"harvest app: {len(done)} missions ({frames:,} frames) opened, their queues ordered and first frames "
            f"made in {time.perf_counter() - t0:.1f} s", flush=True)
    return done


def _warm_all(names: list[str], every: list[str]) -> None:
    for name in names:
        _warm_one(name, every, lambda *a, **k: print(*a, file=sys.stderr, **k))


def _warm_one(name: str, names: list[str], say) -> Warmed | None:
    from harvest.media import MediaError
    from harvest.review import ReviewError
    from harvest.store import StoreError

    try:
        return warm_mission(name, names)
    except (StoreError, ReviewError, MediaError, OSError, ValueError) as exc:
        say(f"harvest app: mission {name} not warmed ({type(exc).__name__}: {exc}); its pages will say why",
            flush=True)
        return None
