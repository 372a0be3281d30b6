"""Benchmark: the operator's wait on the review page, in a real browser (issue 22).

A mission of 100,000 frames whose queue starts with the real 4K and 1080p SeaDronesSee frames
(../shared/realdata, their labels as the model's boxes); the other frames share one picture and come
after them in the queue. `harvest app` serves it (already running, the mission opened once, as a
team's server is); Debian's Chromium, driven by Playwright, times each action from the key press
twice: to the change **painted** on the canvas (this page paints it at once from what the browser
holds, marked "saving") and to it painted as **committed** (the mark gone: the run after the commit
answered; a page without the mark paints only what is committed, so there both are one time):

* **accept and next**: Enter until the next frame is painted;
* **relabel**: key 2 on the selected box until the canvas says it is a ship;
* **undo**: U until the canvas shows the class again;
* **relabel a track** (issue 28): Shift+2 on the selected box until the canvas says it is a ship (the
  whole track of the North Sea video's frames, linked by harvest.review.tracks when the mission is
  built, relabelled in one action), once its strip is painted; then U takes it back (timed as
  ``undo_track``). The page before tracks has no such key: only "after" has these rows;
* **first frame**: a new page until its frame is painted (from the navigation's start; committed:
  until the whole picture replaced the small first one), on the running server (warm) and on a
  ``harvest app`` started afresh for each page (``first_frame_fresh``: the server's first page, in a
  browser context of its own, its HTTP cache empty: a new user on a server just started); with
  ``--first-only`` also ``first_frame_restarted``: a server started afresh for each page on the port the
  browser visited before, its HTTP cache kept (an operator's browser on a server restarted since).

``--first-only``: the first frame alone, both servers running and their opens taken in turn (one
page of each, then again; the fresh starts too), so that a slower minute of a shared machine weighs on
both alike. The next key waits for the commit. "Before" is commit ea9be4f (the page before this change, keys
and fragment already), run from a git worktree in the same run on a copy of the same mission; the
floor is an empty Streamlit page's round trip (a button and a counter). Median and 95th percentile
over ``--actions`` of each (at least 50). Targets: accept and next, and a relabel, median < 150 ms
and p95 < 400 ms; first frame < 1.5 s. The mission is built once and kept under the temporary folder
(harvest-bench-pace-cache/).

    make bench
    .venv/bin/python bench/review_pace.py --actions 50 --frames 100000
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from harvest.children import stop_group  # noqa: E402
from harvest.media import sha256_bytes  # noqa: E402
from harvest.store import MissionStore  # noqa: E402
from harvest.synth import labelled_scene  # noqa: E402
from harvest.types import Detection, Frame, Kind  # noqa: E402
from tests.helpers import answers  # noqa: E402

BASE = "ea9be4f"
CHROMIUM = "/usr/bin/chromium"
SDS = ROOT.parent / "shared" / "realdata" / "seadronessee" / "val"
NAMES = {0: ("swimmer", 3), 1: ("boat", 0), 2: ("boat", 0), 3: ("buoy", 2), 4: ("buoy", 2)}
RESULTS = ROOT / "bench" / "results"
VIDEO_GROUP = "northsea-z30"
"""The group of the North Sea video's frames (NorthSea_Sat_Z30_DJI003, 13925-14025.jpg): one sequence."""

# in the page: the time of each key press or click, and a check on every animation frame
PROBE = r"""
(() => {
  const deep = (sel, root = document, out = []) => {
    out.push(...root.querySelectorAll(sel));
    for (const el of root.querySelectorAll("*")) if (el.shadowRoot) deep(sel, el.shadowRoot, out);
    return out;
  };
  const canvas = () => deep("canvas.hv-canvas").filter((c) => c.isConnected && c.width > 0).pop() || null;
  const frameParam = () => new URLSearchParams(location.search).get("frame");
  const imageDrawn = (c) => {  // the old canvas has no dataset: its frame's pixels must be there
    if (c.dataset.image !== undefined) return c.dataset.image === "1" || c.dataset.image === "preview";
    const ctx = c.getContext("2d");
    let drawn = 0;
    for (const fx of [0.2, 0.5, 0.8]) for (const fy of [0.2, 0.5, 0.8])
      if (ctx.getImageData(Math.floor(c.width * fx), Math.floor(c.height * fy), 1, 1).data[3] > 0) drawn++;
    return drawn >= 8;
  };
  // t1: the change painted (this page paints first and marks it "saving"); t2: painted as committed
  // (the mark gone, a run after the key); a page without the mark paints only what is committed
  window.__pace = { t0: null, t1: null, t2: null, check: null, done: null };
  const mark = () => { if (window.__pace.check && window.__pace.t0 === null) window.__pace.t0 = performance.now(); };
  window.addEventListener("keydown", mark, true);
  window.addEventListener("mousedown", mark, true);
  const tick = () => {
    const p = window.__pace;
    try {
      if (p.check && p.t1 === null && p.check()) p.t1 = performance.now();
      if (p.done && p.t1 !== null && p.t2 === null && p.done()) p.t2 = performance.now();
    } catch (e) {}
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
  window.__arm = (kind, arg) => {
    const c0 = canvas(), f0 = frameParam(), painted0 = c0 ? Number(c0.dataset.painted || 0) : 0;
    const saved = (c) => c.dataset.state === undefined || c.dataset.state === "saved";
    const ran = (c) => c.dataset.painted === undefined || Number(c.dataset.painted) > painted0;
    const checks = {
      first: () => { const c = canvas(); return c && imageDrawn(c); },
      next: () => {
        const c = canvas();
        if (!c || !imageDrawn(c)) return false;
        if (c.dataset.frame !== undefined) return c.dataset.frame !== arg;
        return c !== c0 && frameParam() !== f0;
      },
      label: () => {
        const c = canvas();
        const info = deep(".hv-info").pop();
        return c && info && new RegExp("selected: (\\d+\\. )?" + arg + "\\b").test(info.textContent);
      },
      text: () => document.body.innerText.includes(arg),
    };
    const dones = {
      first: () => { const c = canvas(); return c && (c.dataset.image === undefined || c.dataset.image === "1"); },
      next: () => { const c = canvas(); return c && checks.next() && saved(c) && ran(c); },
      label: () => { const c = canvas(); return c && checks.label() && saved(c) && ran(c); },
      text: () => true,
    };
    window.__pace = { ...window.__pace, t0: kind === "first" ? 0 : null, t1: null, t2: null, check: checks[kind],
                      done: dones[kind] };
  };
  window.__arm("first");
})();
"""

EMPTY_PAGE = """
import streamlit as st
st.session_state.setdefault("n", 0)
if st.button("go"):
    st.session_state["n"] += 1
st.write(f"count {st.session_state['n']}")
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def build(root: Path, n: int) -> list[str]:
    """The mission: the real 4K and 1080p frames first in the queue (their boxes low-scored), then
    filler frames sharing one picture (nothing flagged). Returns the real frames' ids."""
    import numpy as np
    from PIL import Image

    store = MissionStore.create(root)
    picture = store.root / "originals" / "shared.jpg"
    labelled_scene(["boat", "swimmer"], 640, 480, seed=1).image.save(picture, quality=90)
    reals = sorted((p for p in (SDS / "images").glob("*.jpg") if Image.open(p).size in ((3840, 2160), (1920, 1080))),
                   key=lambda p: p.name)
    fours = [p for p in reals if Image.open(p).size[0] == 3840]
    hds = [p for p in reals if p not in fours]
    order = []  # a 4K frame every 11th, so both kinds come along all through the timed actions
    while fours or hds:
        order += [fours.pop(0)] if fours and len(order) % 11 == 0 else [hds.pop(0) if hds else fours.pop(0)]
    real_ids = []
    with store.transaction() as tx:
        for k, path in enumerate(order):
            data = path.read_bytes()
            fid = sha256_bytes(data)
            (store.root / "originals" / f"{fid}.jpg").write_bytes(data)
            w, h = Image.open(path).size
            group = VIDEO_GROUP if path.stem.isdigit() and 13925 <= int(path.stem) <= 14025 else None
            tx.add_frame(Frame(frame_id=fid, original=f"originals/{fid}.jpg", source_names=(path.name,), width=w, height=h,
                               group=group))
            rows = np.loadtxt(SDS / "labels" / f"{path.stem}.txt", ndmin=2)
            dets = []
            for j, (c, cx, cy, bw, bh) in enumerate(rows):
                name, cid = NAMES[int(c)]
                raw = Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=((cx - bw / 2) * w, (cy - bh / 2) * h,
                                (cx + bw / 2) * w, (cy + bh / 2) * h), class_id=cid, class_name=name,
                                score=0.1 + 0.001 * k + 0.05 * j, kind=Kind.RAW)
                dets += [raw, Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=raw.box, class_id=cid,
                                        class_name=name, score=raw.score, kind=Kind.MERGED, members=(raw.det_id,),
                                        class_scores={name: raw.score})]
            tx.add_detections(dets)
            real_ids.append(fid)
    for start in range(0, n - len(order), 5_000):
        with store.transaction() as tx:
            for k in range(start, min(n - len(order), start + 5_000)):
                fid = f"{k:064x}"
                tx.add_frame(Frame(frame_id=fid, original="originals/shared.jpg", source_names=(f"f{k}.jpg",),
                                   width=640, height=480))
                raw = Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=(100.0, 100.0, 200.0, 160.0), class_id=0,
                                class_name="boat", score=0.7, kind=Kind.RAW)
                tx.add_detections([raw, Detection(det_id=str(uuid.uuid4()), frame_id=fid, box=raw.box, class_id=0,
                                                  class_name="boat", score=0.7, kind=Kind.MERGED, members=(raw.det_id,),
                                                  class_scores={"boat": 0.7})])
    from harvest.review.tracks import assign_tracks

    assign_tracks(store)  # the North Sea video's frames: one sequence, its boxes linked into tracks
    return real_ids


def start(cmd: list[str], cwd: Path, port: int | None = None) -> tuple[subprocess.Popen, str]:
    port = port or free_port()
    env = {**os.environ, "PYTHONPATH": str(cwd)}
    proc = subprocess.Popen([*cmd, "--port" if "harvest.cli" in cmd else "--server.port", str(port)], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while not answers(url):
        if time.monotonic() > deadline or proc.poll() is not None:
            stop_group(proc, 10)
            raise RuntimeError(f"{cmd} did not start")
        time.sleep(0.3)
    return proc, url


def timed(page, kind: str, arg, act) -> tuple[float, float]:
    """(seconds to the change painted, seconds to it painted as committed)."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    page.evaluate("([k, a]) => window.__arm(k, a)", [kind, arg])
    act()
    try:
        page.wait_for_function("window.__pace.t2 !== null", timeout=120_000, polling=20)
    except PlaywrightTimeout:
        seen = page.locator("canvas.hv-canvas").last.evaluate(
            "c => { const r = c.closest('.hv-root'); return {...c.dataset, info: r.querySelector('.hv-info').textContent,"
            " message: r.querySelector('.hv-message').textContent, busy: r.querySelector('.hv-busy').textContent} }")
        raise RuntimeError(f"{kind} {arg!r}: never painted as committed; the editor shows {seen}") from None
    t0, t1, t2 = page.evaluate("[window.__pace.t0, window.__pace.t1, window.__pace.t2]")
    return (t1 - t0) / 1000, (t2 - t0) / 1000


def stats(xs: list[float]) -> dict:
    xs = sorted(xs)
    return {"n": len(xs), "median_ms": 1000 * statistics.median(xs),
            "p95_ms": 1000 * xs[min(len(xs) - 1, round(0.95 * (len(xs) - 1)))]}


def new_page(context, url: str, path: str):
    page = context.new_page()
    page.add_init_script(PROBE)
    t = time.monotonic()
    page.goto(url + path, wait_until="commit")
    page.wait_for_function("window.__pace && window.__pace.t2 !== null", timeout=180_000, polling=20)
    t1, t2 = page.evaluate("[window.__pace.t1, window.__pace.t2]")
    return page, (t1 / 1000, t2 / 1000), time.monotonic() - t


def review_run(browser, url: str, store: MissionStore, actions: int, opens: int) -> dict:
    """The timed actions on one server, from the keyboard: each is timed to its change painted and to
    it painted as committed, and the next key waits for the commit (an operator's next look). Pages
    open in one browser context, so after the first its HTTP cache holds Streamlit's scripts, as an
    operator's browser does."""
    context = browser.new_context(viewport={"width": 1500, "height": 1000})
    try:
        return _review_run(context, url, store, actions, opens)
    finally:  # closed, so its pages do not call this stopped server beside the next run
        context.close()


def _review_run(browser, url: str, store: MissionStore, actions: int, opens: int) -> dict:
    out = {k: [] for k in ("accept_next", "relabel", "undo", "relabel_track", "undo_track", "first_frame")}
    done = {k: [] for k in out}
    warm, _, _ = new_page(browser, url, "/review?mission=pace")  # the server opens the mission once
    warm.wait_for_timeout(2000)
    warm.close()
    for _ in range(opens):
        page, (first, whole), _ = new_page(browser, url, "/review?mission=pace")
        out["first_frame"].append(first)
        done["first_frame"].append(whole)
        page.close()
    failures: list[str] = []
    page = None
    for k in range(actions):
        if page is None:  # at the start, and after an action that never came back as committed
            page, _, _ = new_page(browser, url, "/review?mission=pace")
            page.wait_for_timeout(2000)
            canvas = page.locator("canvas.hv-canvas").last
        fid = canvas.evaluate("c => c.dataset.frame")
        box = sorted((d for d in MissionStore(store.root).view().detections(fid, kind="merged")
                      if d.status != "rejected"), key=lambda d: -float(d.score))[0]
        canvas.focus()
        page.keyboard.press("Tab")  # selects the first box, in the browser alone
        steps = [("relabel", "label", "ship", "2"), ("undo", "label", box.class_name, "u")]
        if box.track_id and _strip_ready(page):  # the selected box's track, its strip painted (this page's)
            steps += [("relabel_track", "label", "ship", "Shift+Digit2"), ("undo_track", "label", box.class_name, "u")]
        try:
            for key, kind, arg, press in (*steps, ("accept_next", "next", fid, "Enter")):
                painted, committed = timed(page, kind, arg, lambda p=press, pg=page: pg.keyboard.press(p))
                out[key].append(painted)
                done[key].append(committed)
                page.wait_for_timeout(150 if key != "accept_next" else 300)  # an operator looks before the next key
        except RuntimeError as exc:  # counted and said; the run goes on from a new page
            failures.append(str(exc))
            print(f"\n  failed: {exc}", flush=True)
            page.close()
            page = None
            if len(failures) >= 5:
                break
        print(f"  {k + 1}/{actions}", end="\r", flush=True)
    if page is not None:
        page.close()
    return {"painted": {k: stats(v) for k, v in out.items() if v},
            "committed": {k: stats(v) for k, v in done.items() if v}, "failures": failures}


def _strip_ready(page, timeout_s: float = 30.0) -> bool:
    """Whether the selected box's track strip is painted whole (a track key acts only then); False on
    a page without strips (the commit before tracks). The editor lives in a shadow root: Playwright's
    locator looks inside it."""
    strip = page.locator('[data-testid="hv-strip"]')
    if strip.count() == 0:
        return False
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if strip.last.get_attribute("data-ready") == "1":
            return True
        page.wait_for_timeout(100)
    return False


def fresh_open(browser, tree: Path, ws: Path) -> tuple[float, float]:
    """The first frame (painted, committed: seconds) of the first page a freshly started ``harvest app``
    serves, in a browser context of its own (its HTTP cache empty)."""
    proc, url = start([sys.executable, "-m", "harvest.cli", "app", "--workspace", str(ws)], tree)
    context = browser.new_context(viewport={"width": 1500, "height": 1000})
    try:
        page, times, _ = new_page(context, url, "/review?mission=pace")
        page.close()
        return times
    finally:
        context.close()
        stop_group(proc, 10)


def fresh_runs(browser, tree: Path, ws: Path, opens: int) -> dict:
    """:func:`fresh_open` ``opens`` times."""
    first, whole = zip(*(fresh_open(browser, tree, ws) for _ in range(opens)), strict=True)
    return {"painted": stats(list(first)), "committed": stats(list(whole))}


def first_frames_side_by_side(browser, servers: dict[str, tuple[Path, Path]], opens: int, fresh: int) -> dict:
    """The first frame on each server (name -> (tree, workspace)), their opens taken in turn, one of each
    and again, so that a slower minute of this shared machine weighs on every server alike: warm (every
    server started and one page served first) ``opens`` times, then on a server started afresh for each
    page ``fresh`` times. (run name -> {"painted", "committed"} -> {"first_frame", "first_frame_fresh"})."""
    got = {name: {"first_frame": ([], []), "first_frame_fresh": ([], [])} for name in servers}
    running = {}
    try:
        for name, (tree, ws) in servers.items():
            running[name] = start([sys.executable, "-m", "harvest.cli", "app", "--workspace", str(ws)], tree)
        contexts = {name: browser.new_context(viewport={"width": 1500, "height": 1000}) for name in servers}
        for name, (_, url) in running.items():
            warm, _, _ = new_page(contexts[name], url, "/review?mission=pace")
            warm.wait_for_timeout(2000)
            warm.close()
        for _ in range(opens):
            for name, (_, url) in running.items():
                page, (t1, t2), _ = new_page(contexts[name], url, "/review?mission=pace")
                got[name]["first_frame"][0].append(t1)
                got[name]["first_frame"][1].append(t2)
                page.close()
        for context in contexts.values():
            context.close()
    finally:
        for proc, _ in running.values():
            stop_group(proc, 10)
    for _ in range(fresh):
        for name, (tree, ws) in servers.items():
            t1, t2 = fresh_open(browser, tree, ws)
            got[name]["first_frame_fresh"][0].append(t1)
            got[name]["first_frame_fresh"][1].append(t2)
    for name, times in restarted_side_by_side(browser, servers, fresh).items():
        got[name]["first_frame_restarted"] = times
    return {name: {how: {key: stats(v[k]) for key, v in runs.items()} for k, how in enumerate(("painted", "committed"))}
            for name, runs in got.items()}


def restarted_side_by_side(browser, servers: dict[str, tuple[Path, Path]], opens: int) -> dict:
    """The first frame on a ``harvest app`` started afresh for each page, on the port the browser has
    visited before, its HTTP cache kept (Streamlit's scripts in it): an operator's browser on the server
    restarted since their last visit. A first visit to each fills the cache; ``opens`` are timed, the
    servers in turn. (name -> (painted, committed) seconds)."""
    ports = {name: free_port() for name in servers}
    contexts = {name: browser.new_context(viewport={"width": 1500, "height": 1000}) for name in servers}
    got = {name: ([], []) for name in servers}
    try:
        for k in range(opens + 1):
            for name, (tree, ws) in servers.items():
                proc, url = start([sys.executable, "-m", "harvest.cli", "app", "--workspace", str(ws)], tree,
                                  ports[name])
                try:
                    page, (t1, t2), _ = new_page(contexts[name], url, "/review?mission=pace")
                    page.close()
                finally:
                    stop_group(proc, 10)
                if k:
                    got[name][0].append(t1)
                    got[name][1].append(t2)
    finally:
        for context in contexts.values():
            context.close()
    return got


def floor_run(browser, tmp: Path, clicks: int, opens: int) -> dict:
    """An empty Streamlit page: its round trip (a click until its text changes) and its first paint
    after the page opens (the text shown, from the navigation's start)."""
    script = tmp / "empty_page.py"
    script.write_text(EMPTY_PAGE)
    proc, url = start([sys.executable, "-m", "streamlit", "run", str(script), "--server.headless", "true",
                       "--browser.gatherUsageStats", "false"], tmp)
    context = None
    try:
        context = browser.new_context(viewport={"width": 1500, "height": 1000})
        opened = []
        for k in range(opens + 1):  # the first open fills the browser's cache; the others are timed
            page = context.new_page()
            page.goto(url, wait_until="commit")
            page.wait_for_function("document.body && document.body.innerText.includes('count 0')", polling=20,
                                   timeout=60_000)
            if k:
                opened.append(page.evaluate("performance.now()") / 1000)
            page.close()
        page = context.new_page()
        page.add_init_script(PROBE)
        page.goto(url, wait_until="domcontentloaded")
        page.get_by_text("count 0").wait_for(timeout=60_000)
        times = []
        for k in range(clicks):
            times.append(timed(page, "text", f"count {k + 1}", lambda: page.get_by_role("button", name="go").click())[0])
            page.wait_for_timeout(100)
        return {**stats(times), "first_paint": stats(opened), "first_paint_fresh": fresh_floor(browser, script, tmp, opens)}
    finally:  # its page closed first: left open, it would keep calling its stopped server beside the next runs
        if context is not None:
            context.close()
        stop_group(proc, 10)


def fresh_floor(browser, script: Path, tmp: Path, opens: int) -> dict:
    """The empty page's first paint on a Streamlit server just started, in a browser context of its own
    (its HTTP cache empty): the floor of ``first_frame_fresh``."""
    opened = []
    for _ in range(max(3, opens // 2)):
        proc, url = start([sys.executable, "-m", "streamlit", "run", str(script), "--server.headless", "true",
                           "--browser.gatherUsageStats", "false"], tmp)
        context = browser.new_context(viewport={"width": 1500, "height": 1000})
        try:
            page = context.new_page()
            page.goto(url, wait_until="commit")
            page.wait_for_function("document.body && document.body.innerText.includes('count 0')", polling=20,
                                   timeout=60_000)
            opened.append(page.evaluate("performance.now()") / 1000)
            page.close()
        finally:
            context.close()
            stop_group(proc, 10)
    return stats(opened)


def main(argv=None) -> int:
    from playwright.sync_api import sync_playwright

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--actions", type=int, default=50, help="timed actions of each kind (at least 50 for the report)")
    ap.add_argument("--opens", type=int, default=10, help="page opens timed for the first frame")
    ap.add_argument("--base", default=BASE, help="the commit 'before' runs from")
    ap.add_argument("--first-only", action="store_true",
                    help="the first frame alone, the servers' opens in turn (no actions)")
    ap.add_argument("--out", type=Path, default=RESULTS / "review_pace.json")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="harvest-bench-pace-") as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.perf_counter()
        cached = built(args.frames)
        for name in ("now", "before"):  # each server reviews a copy of its own
            shutil.copytree(cached, tmp / name)
        print(f"the {args.frames:,}-frame mission ({cached}) copied twice in {time.perf_counter() - t0:.0f} s",
              flush=True)
        old_tree = tmp / "old-tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(old_tree), args.base], cwd=ROOT, check=True,
                       capture_output=True)
        results = {"frames": args.frames, "actions": args.actions, "base": args.base, "cores": os.cpu_count(),
                   "load_before": os.getloadavg()[0]}
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=[
                    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"])
                results["floor"] = floor_run(browser, tmp, max(30, args.actions // 2), args.opens)
                print(f"floor (an empty Streamlit page): {results['floor']}", flush=True)
                if args.first_only:
                    results.update(first_frames_side_by_side(
                        browser, {"after": (ROOT, tmp / "now"), "before": (old_tree, tmp / "before")}, args.opens,
                        max(3, args.opens // 2)))
                    print(json.dumps({k: results[k] for k in ("after", "before")}), flush=True)
                for name, tree in () if args.first_only else (("after", ROOT), ("before", old_tree)):
                    ws = tmp / ("now" if name == "after" else "before")
                    proc, url = start([sys.executable, "-m", "harvest.cli", "app", "--workspace", str(ws)], tree)
                    try:
                        results[name] = review_run(browser, url, MissionStore(ws / "missions" / "pace"),
                                                   args.actions, args.opens)
                    finally:
                        stop_group(proc, 10)
                    fresh = fresh_runs(browser, tree, ws, max(3, args.opens // 2))
                    for how in ("painted", "committed"):
                        results[name][how]["first_frame_fresh"] = fresh[how]
                    print(f"{name}: {json.dumps(results[name])}", flush=True)
                browser.close()
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old_tree)], cwd=ROOT, capture_output=True)
    results["load_after"] = os.getloadavg()[0]
    print(table(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    return 0


def table(results: dict) -> str:
    """The README's table: each action painted and committed, before and after."""
    def cell(run: dict, how: str, key: str) -> str:
        got = run[how][key]
        return f"{got['median_ms']:,.0f} / {got['p95_ms']:,.0f}"

    lines = ["| action (median / p95 ms) | before: painted = committed | after: painted | after: committed | target |",
             "|---|---|---|---|---|"]
    for key, name, target in (("accept_next", "accept and next", "< 150 / < 400"), ("relabel", "relabel", "< 150 / < 400"),
                              ("undo", "undo", "-"), ("relabel_track", "relabel a whole track", "< 150 / < 400"),
                              ("undo_track", "undo the track's relabel", "-"),
                              ("first_frame", "first frame, warm server (committed: the whole picture)", "< 1,500"),
                              ("first_frame_fresh", "first frame, server just started, empty browser cache",
                               "< 1,500"),
                              ("first_frame_restarted", "first frame, server just started, the browser's cache from "
                               "an earlier visit", "< 1,500")):
        b, a = results["before"], results["after"]
        if key not in a["painted"]:
            continue
        before = cell(b, "painted", key) if key in b["painted"] else "(no such key)"
        lines.append(f"| {name} | {before} | {cell(a, 'painted', key)} | {cell(a, 'committed', key)} | {target} |")
    f = results["floor"]
    lines.append(f"| an empty Streamlit page's round trip (the floor) | {f['median_ms']:,.0f} / {f['p95_ms']:,.0f} | | | |")
    g = f["first_paint"]
    lines.append(f"| an empty Streamlit page's first paint (the floor of the first frame) | {g['median_ms']:,.0f} / "
                 f"{g['p95_ms']:,.0f} | | | |")
    g = f.get("first_paint_fresh")
    if g:
        lines.append(f"| an empty Streamlit page's first paint, server just started, empty browser cache (the floor of "
                     f"the fresh first frame) | {g['median_ms']:,.0f} / {g['p95_ms']:,.0f} | | | |")
    return "\n".join(lines)


def built(frames: int) -> Path:
    """The bench's workspace with its mission of ``frames`` frames, built once and kept under the
    temporary folder (named by this build's code and the frames), so a second run starts in seconds."""
    import hashlib
    import inspect

    tag = hashlib.sha256((inspect.getsource(build) + str(frames)).encode()).hexdigest()[:12]
    cache = Path(tempfile.gettempdir()) / "harvest-bench-pace-cache" / f"{frames}-{tag}"
    if not (cache / "complete").exists():
        t0 = time.perf_counter()
        shutil.rmtree(cache, ignore_errors=True)
        part = cache.with_name(cache.name + f".part{os.getpid()}")
        shutil.rmtree(part, ignore_errors=True)
        build(part / "missions" / "pace", frames)
        (part / "complete").write_text("")
        part.rename(cache)
        print(f"built a {frames:,}-frame mission in {time.perf_counter() - t0:.0f} s", flush=True)
    return cache


if __name__ == "__main__":
    sys.exit(main())
