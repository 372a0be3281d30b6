"""A team in real browsers: `harvest app` with accounts on loopback, Chromium contexts driven by
Playwright, the store read from disk by this process as another process would.

One server serves the first four tests (a start and its first page run cost seconds a test); each test has a
mission of its own in its workspace, and the throttle test an account of its own. The session test
needs a server with a 60 s session, so it starts its own. Pages are contexts of the session's one
Chromium (conftest.chromium); the two reviewers, each in a thread, drive a Chromium of their own.

* two reviewers review 10 frames of one mission at the same time: no frame twice, no edit lost, every
  event names its user;
* both change the same box: the second is refused with the first reviewer's name;
* a client that has not logged in gets the login form and nothing else, and no image leaves through
  Streamlit's media route;
* six wrong passwords: the sixth is throttled, the right one works after the wait;
* a session ends after its time without activity, and the cookie with it.

The waits (the throttle's, the session's) pass on the servers' clocks, which the tests move on
(tests.helpers.ServerClock, harvest.clock) instead of sleeping through them.
"""

from __future__ import annotations

import re
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from harvest.accounts import Accounts
from harvest.classes import load_taxonomy
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, ServerClock, write_frames
from tests.test_app_browser import CHROMIUM, serve, wait_for

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
PASSWORDS = {"ann": "ann-pw", "rita": "rita-pw", "rob": "rob-pw", "tess": "tess-pw"}
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]


LOGIN_WAIT = 60.0  # seconds on the server's clock, which the throttle test moves on past it


def _accounts(ws: Path) -> None:
    accounts = Accounts.load(ws / "accounts.json")
    accounts.add("ann", "admin", PASSWORDS["ann"])
    for name in ("rita", "rob", "tess"):
        accounts.add(name, "reviewer", PASSWORDS[name])


@pytest.fixture(scope="module")
def server_clock(tmp_path_factory) -> ServerClock:
    return ServerClock(tmp_path_factory.mktemp("team_clock") / "skew")


@pytest.fixture(scope="module")
def server(tmp_path_factory, server_clock):
    """One `harvest app` (in its own process group, killed with it) for the tests of this module that
    need no server option of their own; its workspace has the accounts and no mission yet; its clock
    is ``server_clock``."""
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (make test installs it with apt-get)")
    ws = tmp_path_factory.mktemp("team") / "ws"
    _accounts(ws)
    with serve(ws, "--login-wait", str(LOGIN_WAIT), env=server_clock.env) as url:
        yield ws, url


@pytest.fixture
def team(server, tmp_path):
    """The shared server, and a maker of missions in its workspace: ``mission(name, n)`` records ``n``
    frames (ClusterDetector's boxes) into a mission of that name, one name per test."""
    ws, url = server

    def mission(name: str, n: int) -> MissionStore:
        write_frames(tmp_path / "frames", n)
        store = MissionStore.create(ws / "missions" / name)
        Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "frames")))
        return store

    return ws, url, mission


def settle(page, quiet_ms: int = 600, timeout: float = 120) -> None:
    """Until the script has stopped running and no element is stale, for ``quiet_ms`` in a row: a click
    or a keystroke before that can land on an element a rerun is about to replace (the login cookie's
    component reruns the page once after it loads)."""
    script = ("!document.querySelector('[data-stale=\"true\"]')"
              " && !document.querySelector('[data-testid=\"stStatusWidgetRunningIcon\"]')")
    deadline = time.monotonic() + timeout
    quiet_since = None
    while time.monotonic() < deadline:
        if page.evaluate(script):
            quiet_since = quiet_since or time.monotonic()
            if time.monotonic() - quiet_since >= quiet_ms / 1000:
                return
        else:
            quiet_since = None
        page.wait_for_timeout(100)
    raise AssertionError("the page did not settle")


def log_in(page, url: str, name: str, password: str, path: str) -> None:
    page.goto(url + path, wait_until="domcontentloaded")
    page.get_by_role("textbox", name="Name").wait_for(timeout=120_000)
    settle(page)
    submit(page, name, password)


def cookie_settled(page) -> None:
    """Until the login cookie's component has set the cookie (it reruns the page once then) and the
    page has settled: a click before that can land on an element the rerun replaces."""
    wait_for(lambda: any(c["name"].startswith("harvest_login_") for c in page.context.cookies()), timeout=60,
             what="the login cookie")
    settle(page, quiet_ms=1000)


def submit(page, name: str, password: str) -> None:
    """Fill the login form on the page and send it (the form empties itself once sent)."""
    page.get_by_role("textbox", name="Name").fill(name)
    page.get_by_role("textbox", name="Password").fill(password)
    page.get_by_role("button", name="Log in").click()


def frame_param(page) -> str | None:
    """The frame the editor is showing (its canvas says; the URL follows a moment later)."""
    return page.evaluate("(document.querySelector('canvas.hv-canvas') || {dataset: {}}).dataset.frame"
                         " || new URLSearchParams(location.search).get('frame')")


def review_all(url: str, path: str, name: str, done: list, errors: list) -> None:
    """One reviewer in a browser of their own: accept frames until their queue is empty."""
    from playwright.sync_api import sync_playwright

    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            page = browser.new_page(viewport={"width": 1300, "height": 900})
            log_in(page, url, name, PASSWORDS[name], path)
            for _ in range(15):
                state = wait_for(lambda: ("empty" if page.get_by_text(re.compile(
                    "Nothing left in this queue|with another reviewer")).count() else None)
                    or (frame_param(page) if page.locator("canvas.hv-canvas").count() else None),
                    timeout=60, what=f"{name}'s next frame")
                if state == "empty":
                    break
                settle(page)
                if page.get_by_text("Nothing left in this queue").count():
                    break  # the last frame went while the page settled (the canvas was read a moment before)
                if frame_param(page) != state or not page.get_by_role("button", name="Accept frame").count():
                    continue  # a run meanwhile moved on (the other reviewer claimed the rest): look again
                done.append(state)
                page.get_by_role("button", name="Accept frame").click()
                wait_for(lambda s=state: frame_param(page) != s or page.get_by_text(re.compile(  # or the rest is
                    "Nothing left in this queue|with another reviewer")).count(),  # the other reviewer's
                    timeout=120, what=f"{name}'s accept of {state[:8]}")
            browser.close()
    except Exception as exc:  # noqa: BLE001 - reported by the test thread
        errors.append(f"{name}: {exc!r}")


def test_two_reviewers_at_once_never_review_one_frame_twice_and_every_event_names_them(team):
    ws, url, mission = team
    store = mission("flight2", 10)
    done = {"rita": [], "rob": []}
    errors: list[str] = []
    threads = [threading.Thread(target=review_all, args=(url, "/review?mission=flight2", n, done[n], errors))
               for n in done]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=400)
    assert not errors, errors
    view = MissionStore(store.root).view()
    accepts = [e for e in view.events() if e["action"] == "accept"]
    by_user = {n: {e["frame_id"] for e in accepts if e["user"] == n} for n in ("rita", "rob")}
    assert by_user["rita"] and by_user["rob"], by_user  # both worked
    assert not by_user["rita"] & by_user["rob"]  # no frame reviewed by both
    assert len(accepts) == 10 and {e["user"] for e in view.events()} <= {"rita", "rob"}
    assert all(f.status == "reviewed" for f in view.frames())  # no edit lost
    assert done["rita"] and done["rob"]  # both were shown frames (apply refuses an accept of a frame not shown)


def test_the_second_change_to_one_box_is_refused_naming_the_first_reviewer(team, new_page):
    ws, url, mission = team
    store = mission("flight3", 3)
    pages = {}
    for name in ("rita", "rob"):
        page = new_page(viewport={"width": 1300, "height": 900})
        log_in(page, url, name, PASSWORDS[name], "/gallery?mission=flight3")
        page.get_by_role("button", name="Relabel 0").wait_for(timeout=60_000)
        cookie_settled(page)
        page.get_by_text(re.compile(r"^0\.\d\d · prediction$")).first.click()  # tick the lowest-scored crop
        page.get_by_role("button", name="Relabel 1").wait_for(timeout=60_000)
        settle(page)
        pages[name] = page
    lowest = min((d for d in store.view().detections(kind="merged") if d.class_name == "boat"),
                 key=lambda d: float(d.score))
    pages["rita"].get_by_role("button", name="Reject 1").click()
    wait_for(lambda: MissionStore(store.root).view().detection(lowest.det_id).status == "rejected",
             what="rita's reject")
    pages["rob"].get_by_role("button", name="Relabel 1").click()
    pages["rob"].get_by_text(re.compile("changed by rita")).wait_for(timeout=60_000)
    view = MissionStore(store.root).view()
    assert view.detection(lowest.det_id).status == "rejected"  # rita's change is what the store holds
    assert [(e["action"], e["user"], list(e["before"])) for e in view.events()] == [
        ("delete", "rita", [lowest.det_id])]


def test_without_login_nothing_of_the_workspace_reaches_the_browser_and_media_urls_serve_no_image(team, new_page):
    ws, url, mission = team
    mission("flight1", 3)
    secrets = [b"data:image"]  # every mission of the shared workspace: its name and its frames
    for root in sorted(p for p in (ws / "missions").iterdir() if p.is_dir()):
        secrets += [root.name.encode()] + [f.frame_id.encode() for f in MissionStore(root).view().frames()]
    received: dict[str, list[bytes]] = {"anonymous": [], "rita": []}

    def listen(page, who):
        page.on("websocket", lambda ws_: ws_.on("framereceived", lambda payload: received[who].append(
            payload if isinstance(payload, bytes) else payload.encode())))

    rita = new_page()
    listen(rita, "rita")
    log_in(rita, url, "rita", PASSWORDS["rita"], "/gallery?mission=flight1")
    rita.get_by_role("button", name="Relabel 0").wait_for(timeout=60_000)
    assert b"data:image" in b"".join(received["rita"])  # crops travel inside the page
    anonymous = new_page()
    listen(anonymous, "anonymous")
    for path in ("/review?mission=flight1", "/gallery?mission=flight1", "/map?mission=flight1", "/"):
        anonymous.goto(url + path, wait_until="domcontentloaded")
        anonymous.get_by_role("button", name="Log in").wait_for(timeout=60_000)
        anonymous.wait_for_timeout(500)
        html = anonymous.content().encode()
        for secret in secrets:
            assert secret not in html, (path, secret)
    seen = b"".join(received["anonymous"])
    assert seen  # the login form itself did arrive over the websocket
    for secret in secrets:
        assert secret not in seen, secret
    media = set(re.findall(rb"/media/[0-9a-f]{20,}\.\w+", b"".join(received["rita"])))
    for m in media:  # whatever media URL a logged-in session got, it is no image without its session
        try:
            with urllib.request.urlopen(url + m.decode(), timeout=5) as r:
                assert not r.headers.get("Content-Type", "").startswith("image/"), m
        except urllib.error.HTTPError:
            pass


def test_six_wrong_passwords_throttle_the_sixth_and_the_right_one_works_after_the_wait(team, server_clock, new_page):
    """Tries sent from one page, one after another as a person retypes them; each failed or throttled
    one is a line in the log, which says when the server has handled it."""
    ws, url, _ = team
    log_file = ws / "logins.log"
    start = len(log_file.read_text().splitlines()) if log_file.exists() else 0

    def new_lines() -> list[str]:
        return log_file.read_text().splitlines()[start:] if log_file.exists() else []

    page = new_page()
    page.goto(url + "/", wait_until="domcontentloaded")
    page.get_by_role("textbox", name="Name").wait_for(timeout=120_000)
    settle(page)
    for attempt in range(6):
        submit(page, "tess", "wrong")
        wait_for(lambda n=attempt + 1: len(new_lines()) == n, timeout=60, what=f"try {attempt + 1} in the log")
        expected = "Too many failed logins" if attempt == 5 else "Wrong name or password"
        page.get_by_text(expected).wait_for(timeout=60_000)
        settle(page)
    submit(page, "tess", PASSWORDS["tess"])  # still inside the wait: refused unchecked
    wait_for(lambda: len(new_lines()) == 7, timeout=60, what="the right password's throttled try in the log")
    settle(page)
    page.get_by_text("Too many failed logins").wait_for(timeout=60_000)
    assert not page.get_by_text("Signed in as").count()
    server_clock.advance(LOGIN_WAIT + 0.5)  # the wait, which began with the fifth try, is over
    submit(page, "tess", PASSWORDS["tess"])
    page.get_by_text("Signed in as").wait_for(timeout=60_000)
    log = new_lines()
    assert len(log) == 7 and all("\ttess\t" in line for line in log) and "throttled" in log[-1], log
    assert "throttled" in log[-2] and not any("throttled" in line for line in log[:5])
    assert PASSWORDS["tess"] not in "".join(log) and "wrong" not in "".join(line.split("\t")[1] for line in log)


def test_a_reload_keeps_the_login_until_the_session_runs_out_and_logout_ends_it(new_page, tmp_path):
    ws = tmp_path / "ws"
    _accounts(ws)
    clock = ServerClock(tmp_path / "skew")
    with serve(ws, "--session-hours", str(60 / 3600), env=clock.env) as url:  # a 60 s session
        page = new_page()
        log_in(page, url, "ann", PASSWORDS["ann"], "/")
        page.get_by_text("Signed in as").wait_for(timeout=60_000)
        cookie_settled(page)
        page.reload(wait_until="domcontentloaded")
        page.get_by_text("Signed in as").wait_for(timeout=60_000)  # the cookie logged us back in
        clock.advance(61)  # a minute without activity, on the server's clock
        page.reload(wait_until="domcontentloaded")
        page.get_by_role("button", name="Log in").wait_for(timeout=60_000)  # ran out with the session
        log_in(page, url, "ann", PASSWORDS["ann"], "/")
        page.get_by_role("button", name="Log out").click(timeout=60_000)
        page.get_by_role("button", name="Log in").wait_for(timeout=60_000)
        page.reload(wait_until="domcontentloaded")
        page.get_by_role("button", name="Log in").wait_for(timeout=60_000)
