"""Two app servers on one catalogue, in one browser (issue 30): a real PostgreSQL (tests/pg.py), a mission of
real SeaDronesSee frames synced into it, two `harvest app` processes on two ports serving its URL, and
Debian's Chromium with two contexts: ann logs in on server A, bob on server B. What one server does, the
other sees, because both read and write the catalogue and nothing else:

* ann and bob are handed different frames, and ``harvest.claims`` says which is whose;
* ann relabels a box from the keyboard on A (Tab, 2); bob, sent to that frame on B, sees the new class,
  and the catalogue's event names ann;
* a stale edit: both tick one crop in the Gallery, ann rejects it on A, bob's relabel on B is refused
  with ann's name, and the catalogue holds ann's change only;
* a login is the catalogue's: ann, logged in on A, opens B in the same browser (cookies are per host, not
  per port: what a proxy's failover looks like) and is logged in there; she logs out on B, and a copy of
  her cookie kept from before does not log her in on A (the logout is kept in the catalogue);
* no password on either server's command line (``ps``), and both servers' process groups gone after
  SIGTERM (harvest.children.stop_group).

A reverse proxy in front of the two is not part of this test (README "Two app servers behind one proxy").
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from harvest.children import stop_group
from harvest.workspace import open_accounts, open_mission
from tests.helpers import answers
from tests.pg import free_port, processes_of, running
from tests.test_app_browser import CHROMIUM, wait_for
from tests.test_catalogue import record
from tests.test_team_browser import cookie_settled, frame_param, settle, submit

pytest.importorskip("psycopg", reason="the catalogue needs psycopg 3: pip install -e '.[pg]'")

ROOT = Path(__file__).resolve().parent.parent
PASSWORDS = {"ann": "ann's pw on the catalogue", "bob": "bob's pw on the catalogue"}
FRAMES = 3  # 1231x933 each: three frames, so ann, bob and ann again get one each


@pytest.fixture
def catalogue_site(pg_server, realdata, tmp_path, monkeypatch):
    """(catalogue URL, its database's name): one mission ``m1`` of real frames synced into a fresh
    database, an admin and the reviewers ann and bob in its accounts."""
    from harvest.store.pg import sync_mission

    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (make test installs it with apt-get)")
    monkeypatch.setenv("PGPASSFILE", str(pg_server.pgpass))  # the servers inherit it: the only password
    for name in ("PGPASSWORD", "PGSERVICE", "PGSERVICEFILE", "PGHOST", "PGPORT", "PGUSER", "PGDATABASE",
                 "HARVEST_ACCOUNTS", "HARVEST_WORKSPACE", "HARVEST_OUTPUT"):
        monkeypatch.delenv(name, raising=False)
    db = f"two_{os.urandom(3).hex()}"
    url = pg_server.database(db)
    store = record(realdata, tmp_path / "ws" / "missions" / "m1", FRAMES)
    report = sync_mission(store, url, files=tmp_path / "files")
    assert not report.problems and not report.conflicts, report.line()
    accounts = open_accounts(url)
    accounts.add("ada", "admin", "ada's pw")
    for name in ("ann", "bob"):
        accounts.add(name, "reviewer", PASSWORDS[name])
    yield url, db
    reader = _READERS.pop(url, None)
    if reader is not None:
        reader.close()


@contextlib.contextmanager
def two_servers(url: str, cwd: Path):
    """Two `harvest app` processes on one catalogue URL, started at once, each leading its own process
    group; yields ({"A": base URL, "B": ...}, {"A": Popen, ...}) once both answer, stops both with SIGTERM."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs, bases = {}, {}
    try:
        for name in ("A", "B"):
            port = free_port()
            procs[name] = subprocess.Popen(
                [sys.executable, "-m", "harvest.cli", "app", "--workspace", url, "--port", str(port),
                 "--trusted-proxy", "127.0.0.1"], cwd=cwd,
                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
            bases[name] = f"http://127.0.0.1:{port}"
        for name, base in bases.items():
            wait_for(lambda b=base, p=procs[name]: p.poll() is not None or answers(b), timeout=90,
                     what=f"server {name} to start")
            assert procs[name].poll() is None, f"server {name} ended: {procs[name].stdout.read()}"
        yield bases, procs
    finally:  # both at once: each waits for its Streamlit to end
        stopping = [threading.Thread(target=stop_group, args=(proc,)) for proc in procs.values()]
        for t in stopping:
            t.start()
        for t in stopping:
            t.join()


def claims(pg_server, db: str) -> dict[str, str]:
    """The catalogue's claims rows, frame id -> user, read as the server's superuser."""
    return dict(pg_server.superuser_sql("SELECT frame_id, user_name FROM harvest.claims", dbname=db))


_READERS: dict[str, object] = {}


def catalogue_view(url: str):
    """The mission's latest committed state, read by this process (one connection, closed by the test)."""
    if url not in _READERS:
        _READERS[url] = open_mission(url, "m1")
    return _READERS[url].view()


def editor_state(page) -> dict:
    return page.locator("canvas.hv-canvas").evaluate(
        "c => ({frame: c.dataset.frame, state: c.dataset.state, image: c.dataset.image,"
        " painted: Number(c.dataset.painted)})")


def shown_frame(page, frame: str | None = None, after: int | None = None) -> dict:
    """Until the editor shows ``frame`` (any, for None) whole and saved, painted after run ``after``."""
    def ready():
        if not page.locator("canvas.hv-canvas").count():
            return None
        s = editor_state(page)
        return s if (s["image"] == "1" and s["state"] == "saved" and (frame is None or s["frame"] == frame)
                     and (after is None or s["painted"] > after)) else None
    return wait_for(ready, timeout=90, what=f"the editor to show {frame and frame[:8]}")


def _first_ticked(view):
    """The crop a click on the Gallery's first "0.xx · prediction" ticks: of the first class (in the
    taxonomy's order) with open boxes, the lowest-scored prediction."""
    from harvest.classes import load_taxonomy
    from harvest.review import open_boxes
    from harvest.types import Provenance, provenance

    boxes = open_boxes(view)
    cls = next(n for n in load_taxonomy().names if any(d.class_name == n for d in boxes))
    return min((d for d in boxes if d.class_name == cls and provenance(d) == Provenance.PREDICTION),
               key=lambda d: float(d.score))


def test_two_app_servers_on_one_catalogue_in_two_browser_contexts(catalogue_site, pg_server, new_page, tmp_path):
    url, db = catalogue_site
    with two_servers(url, tmp_path) as (bases, procs):
        family = {n: processes_of(proc.pid) for n, proc in procs.items()}
        secret = pg_server.app_password.encode()
        ps = subprocess.run(["ps", "-eww", "-o", "args"], capture_output=True, check=True).stdout  # whole lines
        assert ps.count(b"app/server.py") >= 2 and secret not in ps  # no password on a command line, theirs included
        for name, pids in family.items():
            for pid in pids:
                with contextlib.suppress(FileNotFoundError):
                    assert secret not in Path(f"/proc/{pid}/cmdline").read_bytes(), name
                    assert secret not in Path(f"/proc/{pid}/environ").read_bytes(), name

        pages = {}
        try:  # one Chromium (the session's), a context of its own for each reviewer
            pages.update({who: new_page(viewport={"width": 1500, "height": 1100}) for who in ("ann", "bob")})
            for who, server in (("ann", "A"), ("bob", "B")):  # both servers at work at once: no wait between
                pages[who].goto(f"{bases[server]}/review?mission=m1", wait_until="commit")
            for who in pages:
                pages[who].get_by_role("textbox", name="Name").wait_for(timeout=120_000)
                settle(pages[who])
                submit(pages[who], who, PASSWORDS[who])
            ann, bob = pages["ann"], pages["bob"]
            shown_frame(ann)
            shown_frame(bob)
            cookie_settled(ann)
            cookie_settled(bob)
            fa, fb = shown_frame(ann)["frame"], shown_frame(bob)["frame"]

            # 1. two servers, one catalogue's claims: different frames, each the claimant's
            assert fa != fb
            assert claims(pg_server, db) == {fa: "ann", fb: "bob"}

            # 2. ann relabels a box from the keyboard on A: Tab selects it, 2 makes it a ship
            boxes = sorted((d for d in catalogue_view(url).detections(fa, kind="merged") if d.status != "rejected"),
                           key=lambda d: -float(d.score))
            first = boxes[0]
            assert first.class_name != "ship"  # SeaDronesSee has no ships: 2 is a change
            before = editor_state(ann)["painted"]
            ann.locator("canvas.hv-canvas").focus()
            ann.keyboard.press("Tab")
            ann.locator(".hv-row.hv-selected").wait_for(timeout=10_000)
            assert ann.locator(".hv-row.hv-selected").get_attribute("data-id") == first.det_id
            ann.keyboard.press("2")
            shown_frame(ann, fa, before)
            ann.get_by_text("1. ship · confirmed").wait_for(timeout=30_000)
            view = catalogue_view(url)
            assert view.detection(first.det_id).class_name == "ship"
            last = view.events()[-1]
            assert (last["action"], last["user"], sorted(last["after"])) == ("relabel", "ann", [first.det_id])

            # ann goes on (N: next, no action), which lets go of her claim on that frame
            now = editor_state(ann)["painted"]
            ann.keyboard.press("n")
            fa2 = shown_frame(ann, after=now)["frame"]
            assert fa2 not in (fa, fb)
            wait_for(lambda: claims(pg_server, db) == {fa2: "ann", fb: "bob"}, what="ann's claim to move on")

            # 3. bob, on B, goes to that frame: his page shows ann's class, and the frame is his now
            bob.goto(f"{bases['B']}/review?mission=m1&frame={fa}", wait_until="domcontentloaded")
            shown_frame(bob, fa)
            bob.get_by_text("1. ship · confirmed").wait_for(timeout=30_000)
            assert frame_param(bob) == fa
            assert claims(pg_server, db) == {fa2: "ann", fa: "bob"}

            # 4. a stale edit: both tick the same crop in the Gallery; ann rejects it on A, then bob's
            # relabel on B is refused, naming ann
            for who, server in (("ann", "A"), ("bob", "B")):
                pages[who].goto(f"{bases[server]}/gallery?mission=m1", wait_until="commit")
            for page in pages.values():
                page.get_by_role("button", name="Relabel 0").wait_for(timeout=60_000)
                settle(page)
                page.get_by_text(re.compile(r"^0\.\d\d · prediction$")).first.click()  # the lowest-scored crop
                page.get_by_role("button", name="Relabel 1").wait_for(timeout=60_000)
                settle(page)
            lowest = _first_ticked(catalogue_view(url))
            ann.get_by_role("button", name="Reject 1").click()
            wait_for(lambda: catalogue_view(url).detection(lowest.det_id).status == "rejected", what="ann's reject")
            bob.get_by_role("button", name="Relabel 1").click()
            bob.get_by_text(re.compile("changed by ann")).wait_for(timeout=60_000)

            # 5. a login is the catalogue's: ann's cookie from A logs her in on B, and her logout on B holds on A
            ann.goto(f"{bases['B']}/review?mission=m1", wait_until="domcontentloaded")
            ann.get_by_text("Signed in as").wait_for(timeout=60_000)
            settle(ann, quiet_ms=1000)
            kept = [c for c in ann.context.cookies() if c["name"].startswith("harvest_login_")]
            assert len(kept) == 1  # one cookie for both servers
            ann.get_by_role("button", name="Log out").click(timeout=60_000)
            ann.get_by_role("button", name="Log in").wait_for(timeout=60_000)
            wait_for(lambda: not any(c["name"].startswith("harvest_login_") for c in ann.context.cookies()),
                     timeout=60, what="the logout to delete the cookie")
            ann.context.add_cookies(kept)  # a copy from before the logout (a second tab's, a thief's)
            ann.goto(f"{bases['A']}/review?mission=m1", wait_until="domcontentloaded")
            ann.get_by_role("button", name="Log in").wait_for(timeout=60_000)
            settle(ann, quiet_ms=1000)  # the cookie component has read the cookies and rerun the page
            assert not ann.get_by_text("Signed in as").count() and not ann.locator("canvas.hv-canvas").count()
            (gone,) = pg_server.superuser_sql("SELECT value FROM harvest.settings WHERE key = %s",
                                              ["logged_out:ann"], dbname=db)
            assert float(gone[0]) > 0
        finally:  # closed before their servers stop, so no page calls a stopped server
            for page in pages.values():
                page.context.close()
        family = {n: pids | processes_of(procs[n].pid) for n, pids in family.items()}  # whatever they started since

    view = catalogue_view(url)
    assert view.detection(lowest.det_id).status == "rejected"  # ann's change is what the catalogue holds
    assert [(e["action"], e["user"]) for e in view.events()] == [("relabel", "ann"), ("delete", "ann")]
    assert list(view.events()[-1]["before"]) == [lowest.det_id]
    for name, pids in family.items():  # SIGTERM ended each server and everything it started
        assert procs[name].returncode is not None and not [pid for pid in pids if running(pid)], name
