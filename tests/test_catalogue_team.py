"""A team over the catalogue (harvest.store.pg on a real PostgreSQL, tests/pg.py): accounts and the login
throttle's counts live in it, so two app servers (two ``Accounts``, two throttles) know the same users and
count the same tries, and a restart forgets none; every command that takes a workspace takes its URL.

One catalogue for the module (one database, one synced mission of 12 real SeaDronesSee frames, a few of
them reviewed, with tracks), so the commands compare a catalogue mission with its folder cheaply. Tests
that change accounts use names of their own."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harvest import review
from harvest.accounts import AccountsError, User, acting_user
from harvest.login import LoginThrottle, MemoryCounts
from harvest.review.tracks import assign_tracks
from harvest.store import MissionStore
from harvest.workspace import list_missions, login_throttle, mission_names, open_accounts, open_mission
from tests.test_catalogue import record

pytest.importorskip("psycopg", reason="the catalogue needs psycopg 3: pip install -e '.[pg]'")

ROOT = Path(__file__).resolve().parent.parent
HOSTILE = "o'brien\"; DROP TABLE harvest.accounts; --%s %(x)s"
ANN = User("ann", "admin")


@pytest.fixture(scope="module")
def site(pg_server, realdata, tmp_path_factory):
    """(catalogue URL, the folder workspace its one mission ``m1`` came from), the mission synced once."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PGPASSFILE", str(pg_server.pgpass))
        for name in ("PGPASSWORD", "PGSERVICE", "PGSERVICEFILE", "PGHOST", "PGPORT", "PGUSER", "PGDATABASE",
                     "HARVEST_ACCOUNTS", "HARVEST_WORKSPACE", "HARVEST_OUTPUT"):
            mp.delenv(name, raising=False)
        url = pg_server.database(f"team_{os.urandom(3).hex()}")
        base = tmp_path_factory.mktemp("team")
        store = record(realdata, base / "ws" / "missions" / "m1", 12)
        assign_tracks(store)  # the folder links its tracks; the catalogue takes them with the sync
        view = store.view()
        for frame in view.frames()[:6]:  # reviewed frames: what export and evaluate take
            review.apply(store, review.accept_frame, frame.frame_id, user=ANN)
        harvest("sync", store.root, "--to", url, "--files", base / "files", "--quiet")
        yield url, base / "ws"


def harvest(*args, stdin: str = "", cwd: Path = ROOT, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], input=stdin, capture_output=True,
                          text=True, cwd=cwd, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600)
    if check:
        assert done.returncode == 0, done.stderr
    return done


# --- accounts -------------------------------------------------------------------------------------------------
def test_two_app_servers_know_the_same_accounts_roles_and_cookie_secret(site, pg_server):
    url, _ = site
    one, two = open_accounts(url), open_accounts(url)  # two app servers of one catalogue
    assert one.path is None and "catalogue" in one.where
    one.add("ann", "admin", "correct horse")
    assert two.fresh().verify("ann", "correct horse") == ANN  # a user added on one logs in on the other
    assert two.fresh().verify("ann", "wrong") is None and two.fresh().verify("nobody", "correct horse") is None
    two = two.fresh()
    two.add("bob", "reviewer", "pw")
    stale = one  # has not seen bob: a change re-reads under the lock, so it cannot drop him
    stale.add("cy", "viewer", "pw2")
    assert [(a.name, a.role) for a in open_accounts(url).accounts()] == [("ann", "admin"), ("bob", "reviewer"),
                                                                         ("cy", "viewer")]
    assert one.fresh().cookie_key == two.fresh().cookie_key != ""  # one cookie secret: a login cookie works on both
    assert one.fresh().session_key("bob") == two.fresh().session_key("bob")
    with pytest.raises(AccountsError, match="last admin"):
        two.fresh().set_role("ann", "viewer")
    with pytest.raises(AccountsError, match="exists already"):
        two.fresh().add("bob", "viewer", "x")
    one.fresh().set_role("bob", "admin")
    assert two.fresh().user("bob") == User("bob", "admin")
    key = two.fresh().session_key("cy")
    one.fresh().set_password("cy", "new one")
    assert two.fresh().session_key("cy") != key  # a new password ends the other server's sessions too
    one.fresh().remove("cy")
    assert two.fresh().user("cy") is None
    assert acting_user(open_accounts(url), "bob") == User("bob", "admin")  # the notebook's who-are-you
    with pytest.raises(AccountsError, match="no account 'cy'"):
        acting_user(open_accounts(url), "cy")
    rows = pg_server.superuser_sql("SELECT name, hash FROM harvest.accounts ORDER BY name", dbname=_db(url))
    # the server's rows hold hashes, never a password
    assert [n for n, _ in rows] == ["ann", "bob"]
    assert all(h.startswith("$argon2id$") and "correct horse" not in h for _, h in rows)


def test_fresh_reads_again_only_after_a_change(site):
    url, _ = site
    _admin(url)
    one = open_accounts(url)
    assert one.fresh() is one  # nothing changed: the same object, after one small query
    open_accounts(url).add("dee", "viewer", "pw")  # another server's change
    again = one.fresh()
    assert again is not one and again.user("dee") == User("dee", "viewer")
    assert again.fresh() is again
    again.remove("dee")


def test_a_catalogue_keeps_its_own_accounts_and_refuses_an_accounts_file(site, tmp_path, monkeypatch):
    url, _ = site
    with pytest.raises(AccountsError, match="keeps its own accounts"):
        open_accounts(url, tmp_path / "accounts.json")
    monkeypatch.setenv("HARVEST_ACCOUNTS", str(tmp_path / "accounts.json"))
    with pytest.raises(AccountsError, match="HARVEST_ACCOUNTS"):
        open_accounts(url)
    out = harvest("users", "list", "--workspace", url, "--accounts", tmp_path / "a.json", check=False)
    assert out.returncode == 2 and "keeps its own accounts" in out.stderr


def test_harvest_users_on_the_catalogue_from_a_pipe(site, pg_server):
    url, _ = site
    _admin(url)
    done = harvest("users", "add", "eve", "--role", "reviewer", "--workspace", url, stdin="s3cret pw\n")
    assert "added eve (reviewer) to the catalogue" in done.stdout
    listed = json.loads(harvest("users", "list", "--json", "--workspace", url).stdout)
    assert ("eve", "reviewer") in [(u["name"], u["role"]) for u in listed]
    assert open_accounts(url).verify("eve", "s3cret pw") == User("eve", "reviewer")  # another process sees her
    harvest("users", "passwd", "eve", "--workspace", url, stdin="n3w pw\n")
    assert open_accounts(url).verify("eve", "n3w pw") == User("eve", "reviewer")
    harvest("users", "role", "eve", "viewer", "--workspace", url)
    assert open_accounts(url).user("eve") == User("eve", "viewer")
    again = harvest("users", "add", "eve", "--role", "viewer", "--workspace", url, stdin="x\n", check=False)
    assert again.returncode == 2 and "exists already" in again.stderr
    harvest("users", "remove", "eve", "--workspace", url)
    assert open_accounts(url).user("eve") is None
    empty = pg_server.database(f"empty_{os.urandom(3).hex()}")  # no tables yet: no accounts, the first makes them
    assert "no accounts in the catalogue" in harvest("users", "list", "--workspace", empty).stdout
    harvest("users", "add", "kim", "--role", "admin", "--workspace", empty, stdin="pw\n")
    assert open_accounts(empty).user("kim") == User("kim", "admin")
    assert mission_names(empty) == []  # a catalogue now, with no mission (and no file store: a first sync names it)
    secret = pg_server.app_password
    shown = harvest("users", "list", "--workspace", url.replace("harvest_app@", f"harvest_app:{secret}@"), check=False)
    assert shown.returncode == 2 and "ps" in shown.stderr and secret not in shown.stdout + shown.stderr


def test_hostile_names_are_data_in_accounts_throttle_and_log(site, pg_server):
    url, _ = site
    db = _db(url)
    before = pg_server.superuser_sql("SELECT count(*) FROM pg_tables WHERE schemaname = %s", ["harvest"], dbname=db)
    refused = harvest("users", "add", HOSTILE, "--role", "admin", "--workspace", url, check=False)
    assert refused.returncode == 2 and "not allowed" in refused.stderr
    accounts = open_accounts(url)
    assert accounts.user(HOSTILE) is None and accounts.verify(HOSTILE, HOSTILE) is None
    throttle = login_throttle(url, wait_s=30)
    for _ in range(5):
        assert throttle.begin(HOSTILE, HOSTILE) == 0
        throttle.failed(HOSTILE, HOSTILE)
    assert throttle.wait(HOSTILE, None) > 0 and throttle.wait("nobody-else", HOSTILE) > 0
    assert throttle.wait("nobody-else", "10.9.9.9") == 0
    accounts.log_login(HOSTILE, HOSTILE, "wrong name or password")
    newest = accounts.storage.logins(1)[0]
    assert (newest["account"], newest["address"], newest["outcome"]) == (HOSTILE, HOSTILE, "wrong name or password")
    after = pg_server.superuser_sql("SELECT count(*) FROM pg_tables WHERE schemaname = %s", ["harvest"], dbname=db)
    assert after == before  # nothing was dropped


def test_a_catalogue_from_before_accounts_has_none_and_the_first_add_brings_it_up_to_date(pg_server, site,
                                                                                          monkeypatch):
    from harvest.store.pg import schema
    from harvest.store.pg.url import connect

    old = pg_server.database(f"old_{os.urandom(3).hex()}")
    monkeypatch.setattr(schema, "SCHEMA_VERSION", 1)  # the harvest before accounts made this one
    with connect(old) as conn:
        schema.ensure_schema(conn, "old")
    monkeypatch.undo()
    accounts = open_accounts(old)
    assert not accounts and accounts.fresh() is accounts
    accounts.add("lee", "admin", "pw")
    versions = pg_server.superuser_sql("SELECT version FROM harvest.schema_version ORDER BY 1", dbname=_db(old))
    assert versions == [(v,) for v in range(1, schema.SCHEMA_VERSION + 1)]
    assert open_accounts(old).verify("lee", "pw") == User("lee", "admin")


# --- the login throttle ---------------------------------------------------------------------------------------
def test_the_throttle_s_counts_survive_a_restart_and_are_shared_by_every_server(site):
    url, _ = site
    first = login_throttle(url, wait_s=30)
    for k in range(5):
        assert first.begin("fay", f"10.1.0.{k}") == 0
        first.failed("fay", f"10.1.0.{k}")
    restarted = login_throttle(url, wait_s=30)  # a new process: nothing in its memory
    assert 0 < restarted.wait("fay", "10.1.0.99") <= 30
    assert restarted.begin("fay", "10.1.0.99") > 0
    other = login_throttle(url, wait_s=30)
    started = [(first if k % 2 else other).begin("gus", "10.2.0.1") for k in range(7)]  # at once, on two servers
    assert started == [0] * 5 + [30] * 2
    other.succeeded("gus", "10.2.0.1")  # a right password takes its try back, and forgives the account
    assert first.begin("gus", "10.2.0.2") == 0


@pytest.mark.parametrize("where", ["memory", "catalogue"])
def test_the_time_window_is_the_same_in_memory_and_in_the_catalogue(site, where):
    """harvest.login's rules over either counts: five failures within the window mean a wait, per account
    and per address; failures spread over more than the window never add up to one."""
    from harvest.store.pg.accounts import CatalogueCounts

    url, _ = site
    clock = [1000.0]
    counts = MemoryCounts() if where == "memory" else CatalogueCounts(url)
    throttle = LoginThrottle(wait_s=30, clock=lambda: clock[0], counts=counts)
    who = f"hal-{where}"
    for _ in range(5):
        assert throttle.begin(who, "10.3.0.9") == 0
        throttle.failed(who, "10.3.0.9")
    assert throttle.begin(who, "10.3.0.9") == 30
    assert throttle.wait(who, "10.3.0.7") == 30  # per account, from any address
    assert throttle.wait("ivy", "10.3.0.9") == 30  # and per address, for any account
    assert throttle.wait("ivy", "10.3.0.7") == 0
    clock[0] += 31
    assert throttle.begin(who, "10.3.0.9") == 0
    throttle.succeeded(who, "10.3.0.9")
    for _ in range(4):
        throttle.begin("jo", None)
        throttle.failed("jo", None)
        clock[0] += 20
    throttle.begin("jo", None)
    throttle.failed("jo", None)
    assert throttle.wait("jo", None) == 0


# --- every command that takes a workspace ---------------------------------------------------------------------
def test_queue_and_tracks_of_a_catalogue_mission_are_its_folder_s(site):
    url, ws = site
    assert mission_names(url) == ["m1"] and [m.name for m in list_missions(url)] == ["m1"]
    folder = json.loads(harvest("queue", "--mission", "m1", "--workspace", ws, "--json").stdout)
    catalogue = json.loads(harvest("queue", "--mission", "m1", "--workspace", url, "--json").stdout)
    assert catalogue == folder and len(catalogue) == 6
    tracks = json.loads(harvest("tracks", "--mission", "m1", "--workspace", url, "--json").stdout)
    assert tracks == json.loads(harvest("tracks", "--mission", "m1", "--workspace", ws, "--json").stdout)
    assert tracks and all(t["boxes"] for t in tracks)
    missing = harvest("queue", "--mission", "nope", "--workspace", url, check=False)
    assert missing.returncode == 2 and "no mission 'nope'" in missing.stderr


def test_export_of_a_catalogue_mission_is_its_folder_s_export(site, tmp_path):
    url, ws = site
    harvest("export", "--mission", "m1", "--workspace", ws, "--out", tmp_path / "folder", "--quiet")
    harvest("export", "--mission", "m1", "--workspace", url, "--quiet", cwd=tmp_path)  # default: ./exports/m1
    a, b = tmp_path / "folder", tmp_path / "exports" / "m1"
    files = sorted(str(p.relative_to(a)) for p in a.rglob("*") if p.is_file())
    assert files == sorted(str(p.relative_to(b)) for p in b.rglob("*") if p.is_file())
    assert any(f.startswith("labels/") for f in files) and any(f.startswith("images/") for f in files)
    for name in files:
        if name == "data.yaml":  # its first line is the export's own folder
            assert (a / name).read_text().split("\n", 1)[1] == (b / name).read_text().split("\n", 1)[1]
        elif name != "manifest.json":
            assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ma, mb = (json.loads((d / "manifest.json").read_text()) for d in (a, b))
    mine = ("data_yaml_sha256", "export_hash")  # of data.yaml, which names the export's folder
    assert {k: v for k, v in ma.items() if k not in mine} == {k: v for k, v in mb.items() if k not in mine}


def test_evaluate_of_a_catalogue_mission_is_its_folder_s(site, tmp_path):
    url, ws = site
    model = ROOT / "models" / "harvest-demo.pt"
    for where, out in ((ws, tmp_path / "folder"), (url, tmp_path / "catalogue")):
        harvest("evaluate", "--mission", "m1", "--workspace", where, "--model", model, "--imgsz", "320",
                "--tile", "0", "--out", out, "--quiet")
    a, b = (json.loads((d / "report.json").read_text()) for d in (tmp_path / "folder", tmp_path / "catalogue"))
    assert a["models"] == b["models"] and a["frames"] == b["frames"] == 6


def test_the_notebook_reviews_a_catalogue_mission_as_its_folder_and_its_accounts(site):
    pytest.importorskip("jupyter_bbox_widget")
    from harvest.notebook import gallery, review
    from harvest.review import apply, undo

    url, ws = site
    _admin(url)
    with pytest.raises(AccountsError, match="say who you are"):  # the catalogue has accounts
        review("m1", workspace=url)
    here, there = review("m1", workspace=url, user="ann"), review("m1", workspace=ws)
    assert here.user == ANN and here.queue == there.queue and len(here.queue) == 6
    assert [b["det_id"] for b in here.bbox.bboxes] == [b["det_id"] for b in there.bbox.bboxes]
    first = here.frame_id
    here.accept()  # a review in the catalogue, as ann; the folder it came from does not see it
    assert here.message.value == "" and here.frame_id != first
    assert open_mission(url, "m1").view().frame(first).status == "reviewed"
    assert [e["user"] for e in open_mission(url, "m1").view().events()][-1:] == ["ann"]
    assert MissionStore.open(ws / "missions" / "m1").view().frame(first).status == "pending"
    apply(open_mission(url, "m1"), undo, user=ANN)  # the catalogue as its folder again, for the next tests
    assert open_mission(url, "m1").view().frame(first).status == "pending"
    assert gallery("m1", "swimmer", workspace=url, user="ann").ticks


def test_two_catalogue_missions_link_their_tracks_in_background_at_once(catalogue, realdata, tmp_path, monkeypatch):
    """The missions of a catalogue share its file store as their root: linking one in the background did
    not stop another's from starting (the app's Review and Tracks pages, app/warmup.py)."""
    import threading

    from harvest.review import tracks
    from harvest.store.pg import sync_mission

    for name in ("m1", "m2"):
        report = sync_mission(record(realdata, tmp_path / name / "ws" / "missions" / name, 2), catalogue,
                              files=tmp_path / "files")
        assert not report.problems
    one, two = open_mission(catalogue, "m1"), open_mission(catalogue, "m2")
    assert one.root == two.root
    started, go = [], threading.Event()
    monkeypatch.setattr(tracks, "assign_tracks", lambda store, **_: (started.append(store.name), go.wait(30)))
    try:
        assert tracks.link_in_background(one) and tracks.link_in_background(two)
        assert tracks.link_in_background(one)  # still running: not started twice
        deadline = time.monotonic() + 10
        while len(started) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sorted(started) == ["m1", "m2"]
    finally:
        go.set()
        one.close()
        two.close()


# --- the app ----------------------------------------------------------------------------------------------------
def test_the_app_serves_a_catalogue_and_no_command_line_shows_a_password(site, pg_server, tmp_path):
    url, _ = site
    _admin(url)  # accounts: --address 0.0.0.0 needs them
    secret = pg_server.app_password
    port = _port()
    with_password = url.replace("harvest_app@", f"harvest_app:{secret}@")
    refused = harvest("app", "--workspace", with_password, "--port", port, check=False)
    assert refused.returncode == 2 and secret not in refused.stdout + refused.stderr and not _listening(port)
    child = subprocess.Popen([sys.executable, "-m", "harvest.cli", "app", "--workspace", url, "--port", str(port),
                              "--address", "0.0.0.0"], cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)},
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 90
        while not _listening(port) and child.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _listening(port), child.stdout.read() if child.poll() is not None else "not listening"
        argv = Path(f"/proc/{child.pid}/cmdline").read_bytes()  # the server itself: harvest app exec'd it
        environ = Path(f"/proc/{child.pid}/environ").read_bytes()
        assert b"app/server.py\0run" in argv and secret.encode() not in argv + environ  # it runs Streamlit in-process
        assert f"HARVEST_WORKSPACE={url}".encode() in environ.split(b"\0")
        assert not any(v.startswith(b"HARVEST_ACCOUNTS=") for v in environ.split(b"\0"))
    finally:
        child.terminate()
        out, _ = child.communicate(timeout=30)
    assert "accounts, login required" in out and secret not in out


def test_app_pages_read_the_catalogue_s_missions_and_accounts(site, monkeypatch):
    from streamlit.testing.v1 import AppTest

    url, _ = site
    monkeypatch.setenv("HARVEST_WORKSPACE", url)
    monkeypatch.delenv("HARVEST_ACCOUNTS", raising=False)
    _admin(url)
    if not open_accounts(url).user("vic"):
        open_accounts(url).add("vic", "viewer", "a viewer password")
    at = AppTest.from_file(str(ROOT / "app" / "page_missions.py"), default_timeout=60)
    at.session_state["harvest_user"] = "vic"
    at.session_state["harvest_seen"] = time.time()
    at.session_state["harvest_key"] = open_accounts(url).session_key("vic")
    at.run()
    assert not at.exception, at.exception
    (table,) = at.dataframe
    row = table.value.iloc[0]
    assert (row["mission"], row["frames"], row["reviewed"]) == ("m1", 12, "6 / 12")
    login = AppTest.from_file(str(ROOT / "app" / "main.py"), default_timeout=60).run()
    assert not login.dataframe and [b.label for b in login.button] == ["Log in"]  # the login form, only
    login.text_input(key="login_name").input("vic")
    login.text_input(key="login_password").input("not it")
    login.button[0].click().run()
    assert "Wrong name or password." in [e.value for e in login.error]
    assert open_accounts(url).storage.logins(1)[0]["account"] == "vic"  # the catalogue's login log
    login.text_input(key="login_name").input("vic")
    login.text_input(key="login_password").input("a viewer password")
    login.button[0].click().run()
    assert not login.exception, login.exception
    assert login.session_state["harvest_user"] == "vic"


def _admin(url: str) -> None:
    """The first account, an admin, for a test run alone (the first test of the module makes it)."""
    accounts = open_accounts(url)
    if accounts.user("ann") is None:
        accounts.add("ann", "admin", "correct horse")


def _db(url: str) -> str:
    from psycopg.conninfo import conninfo_to_dict

    return conninfo_to_dict(url)["dbname"]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0

