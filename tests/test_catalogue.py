"""The catalogue (harvest.store.pg) on a real PostgreSQL server (tests/pg.py), filled by `harvest sync`
from missions recorded from the shared SeaDronesSee's real frames by a stand-in that fires each frame's
ground-truth boxes (tests.helpers.LabelDetector): real pixels, real originals, known boxes.

Shown here: a first sync makes the schema and a second sends nothing; a changed mission sends only what
changed; a sync killed with SIGKILL mid-run and run again loses nothing and duplicates nothing;
conflicting reviews from two stations are reported with both names and neither is lost; hostile names
are data, in a sync and in a review on the catalogue; the password is never on a command line; a newer
catalogue is refused; a catalogue mission reads back through the store's contract as its folder does
(records, counts, the review queue); a review in the catalogue and a later sync of a folder that never
saw it meet by the stale rule; a view after a review reads again only the blocks it changed.

The review rules on the catalogue (every action and its undo, stale edits between two connections,
claims never doubled) are tests/test_review.py's, test_team.py's, test_tracks.py's and test_store.py's,
run on both backends by the ``backend`` fixture."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from harvest import review
from harvest.accounts import User
from harvest.classes import ClassInfo, Taxonomy, load_taxonomy
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore, StoreError
from harvest.store.claims import claim_first, read_claims
from harvest.store.pg.schema import MIGRATIONS
from harvest.types import Detection, FrameStatus, Kind
from harvest.workspace import open_mission
from tests.helpers import LabelDetector

pytest.importorskip("psycopg", reason="the catalogue needs psycopg 3: pip install -e '.[pg]'")

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
ANN, RITA = User("ann", "reviewer"), User("rita", "reviewer")
HOSTILE = "o'brien\"; DROP TABLE harvest.frames; --%s %(x)s"


def record(realdata: Path, root: Path, count: int, *, copies: int = 1, name: str | None = None) -> MissionStore:
    """A mission of ``count`` real frames, each also ``copies - 1`` more times with other bytes (a JPEG
    comment after the start marker: the same pixels and boxes, another sha256, so another frame)."""
    src = realdata / "seadronessee" / "val"
    folder = root.parent / f"{root.name}-frames"
    folder.mkdir(parents=True)
    names = sorted(p.name for p in (src / "images").iterdir())[:count]
    label_of = {}
    for n in names:
        data = (src / "images" / n).read_bytes()
        for k in range(copies):
            out = n if k == 0 else f"c{k}_{n}"
            note = b"copy %03d" % k
            body = data if k == 0 else data[:2] + b"\xff\xfe" + (len(note) + 2).to_bytes(2, "big") + note + data[2:]
            (folder / out).write_bytes(body)
            label_of[out] = src / "labels" / (n.rsplit(".", 1)[0] + ".txt")
    store = MissionStore.create(root, **({"name": name} if name else {}))
    Recorder(store, LabelDetector([label_of[n] for n in sorted(label_of)]), TAX).run(iter_source(str(folder)))
    return store


@pytest.fixture(scope="module")
def small(realdata, tmp_path_factory) -> MissionStore:
    """40 real frames; copy it (:func:`station`) before changing it."""
    return record(realdata, tmp_path_factory.mktemp("small") / "ws" / "missions" / "m1", 40)


def station(mission: MissionStore, tmp_path: Path, label: str) -> MissionStore:
    """The mission as another ground station holds it: a copy of its folder somewhere else."""
    root = tmp_path / label / "missions" / mission.root.name
    shutil.copytree(mission.root, root)
    return MissionStore.open(root)


def harvest(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "harvest.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=600)
    if check:
        assert done.returncode == 0, done.stderr
    return done


def sync(store: MissionStore, url: str, files: Path | None = None, *extra: str, check: bool = True) -> dict:
    done = harvest("sync", str(store.root), "--to", url, *(["--files", str(files)] if files else []), "--json",
                   "--quiet", *extra, check=check)
    return json.loads(done.stdout) if done.returncode == 0 else {"rc": done.returncode, "stderr": done.stderr}


def dbname(url: str) -> str:
    from psycopg.conninfo import conninfo_to_dict

    return conninfo_to_dict(url)["dbname"]


def as_docs(dets) -> dict[str, dict]:
    return {d.det_id: d.to_doc() for d in dets}


def merged_box(store: MissionStore, n: int = 0, cls: str = "swimmer") -> Detection:
    return [d for d in store.view().detections() if d.kind == Kind.MERGED and d.class_name == cls][n]


def same_mission(folder: MissionStore, catalogue) -> None:
    """The catalogue's mission reads back as its folder: records, counts, digests, events."""
    a, b = folder.view(), catalogue.view()
    assert [f.to_doc() for f in b.frames()] == [f.to_doc() for f in a.frames()]
    assert as_docs(b.detections()) == as_docs(a.detections())
    assert b.counts() == a.counts()
    assert b.digest_rows() == a.digest_rows()
    assert [e["event_id"] for e in b.events()] == [e["event_id"] for e in a.events()]


# --- the first sync, and the next ones ---------------------------------------------------------------------
def test_first_sync_makes_the_catalogue_and_a_second_sends_nothing(small, catalogue, tmp_path):
    folder = station(small, tmp_path, "a")
    files = tmp_path / "files"
    refused = sync(folder, catalogue, check=False)
    assert refused["rc"] == 2 and "--files DIR" in refused["stderr"]  # a first sync says what to add

    first = sync(folder, catalogue, files)
    counts = folder.view().counts()
    assert first["new_mission"] and (first["frames"], first["originals"]) == (40, 40)
    assert first["detections"] == counts["raw"] + counts["merged"]
    again = sync(folder, catalogue)  # --files is remembered
    assert again["up_to_date"] and again["sent"] == 0

    pg = open_mission(catalogue, "m1")
    same_mission(folder, pg)
    for frame in pg.view().frames():  # every original arrived whole, under its sha256
        assert hashlib.sha256((pg.root / frame.original).read_bytes()).hexdigest() == frame.frame_id
    ours, theirs = review.review_queue(folder, TAX), review.review_queue(pg, TAX)
    assert list(theirs.frame_ids) == list(ours.frame_ids) and len(ours.frame_ids) == 40
    assert [i.reason for i in theirs] == [i.reason for i in ours]
    with pytest.raises(StoreError, match="recorded into a mission folder"), pg.transaction() as tx:
        tx.add_frame(pg.view().frames()[0])  # frames come from a folder: reviews are what the catalogue takes

    box = merged_box(folder, 3)  # one review: the next sync sends it and its box, nothing else
    review.apply(folder, review.relabel, box.det_id, TAX.resolve("boat"), TAX, user=ANN)
    review.apply(folder, review.accept_frame, box.frame_id, user=ANN)
    third = sync(folder, catalogue)
    assert (third["events"], third["frames"], third["originals"]) == (2, 1, 0)
    assert third["detections"] <= len(folder.view().detections(box.frame_id))
    assert third["blocks_read"] == 2  # the changed block of frames and the journal block
    same_mission(folder, pg)
    assert pg.view().detection(box.det_id).class_name == "boat"
    assert pg.view().frame(box.frame_id).status == FrameStatus.REVIEWED
    rows = harvest("missions", "--workspace", catalogue, "--json").stdout
    assert [(r["mission"], r["frames"], r["reviewed"], r["reviewers"]) for r in json.loads(rows)] == [
        ("m1", 40, 1, {"ann": 1})]


def test_a_sync_killed_mid_run_loses_nothing_and_duplicates_nothing(realdata, catalogue, pg_server, tmp_path):
    folder = record(realdata, tmp_path / "ws" / "missions" / "big", 160, copies=2)  # 320 frames: two blocks
    box = merged_box(folder)
    review.apply(folder, review.relabel, box.det_id, TAX.resolve("boat"), TAX, user=ANN)
    files = tmp_path / "files"
    child = subprocess.Popen(
        [sys.executable, "-m", "harvest.cli", "sync", str(folder.root), "--to", catalogue, "--files", str(files),
         "--batch", "8"], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        for line in child.stderr:
            if line.startswith("sync: "):  # a batch was committed: mid-run
                break
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=60)
    assert child.returncode == -signal.SIGKILL
    db = dbname(catalogue)
    taken = pg_server.superuser_sql("SELECT count(*) FROM harvest.frames", dbname=db)[0][0]
    assert 8 <= taken < 320  # killed halfway
    leftover = list((files / ".incoming").iterdir())

    rerun = sync(folder, catalogue)
    assert rerun["frames"] == 320 - taken and rerun["events"] == 0  # the events went first, and stayed
    count = pg_server.superuser_sql(
        "SELECT (SELECT count(*) FROM harvest.frames), (SELECT count(*) FROM harvest.detections), "
        "(SELECT count(*) FROM harvest.events), (SELECT count(*) FROM harvest.originals)", dbname=db)[0]
    view = folder.view()
    assert count == (320, len(view.detections()), 1, 320)
    assert len(list((files / "originals").iterdir())) == 320
    assert not any(p.exists() for p in leftover)  # the killed run's half-copied files went
    same_mission(folder, open_mission(catalogue, "big"))
    assert sync(folder, catalogue)["up_to_date"]


# --- two stations ---------------------------------------------------------------------------------------------
def test_conflicting_reviews_are_reported_with_both_names_and_neither_is_lost(small, catalogue, tmp_path):
    a, b = station(small, tmp_path, "a"), station(small, tmp_path, "b")  # one mission on two ground stations
    boxes: dict[str, list[Detection]] = {}
    for d in a.view().detections(kind=Kind.MERGED):
        boxes.setdefault(d.frame_id, []).append(d)
    busy = [fid for fid, ds in boxes.items() if len(ds) >= 2 and ds[0].class_name == "swimmer"]
    box, (gone, stays), other = boxes[busy[0]][0], boxes[busy[1]][:2], boxes[busy[2]][0]
    both_accept = busy[3]
    review.apply(a, review.relabel, box.det_id, TAX.resolve("boat"), TAX, user=ANN)
    review.apply(a, review.delete, gone.det_id, user=ANN)
    review.apply(a, review.accept_frame, both_accept, user=ANN)
    sync(a, catalogue, tmp_path / "files")

    review.apply(b, review.relabel, box.det_id, TAX.resolve("buoy"), TAX, user=RITA)  # rita never saw ann's
    review.apply(b, review.accept_frame, gone.frame_id, user=RITA)  # accepts the box ann deleted
    review.apply(b, review.delete, other.det_id, user=RITA)  # nobody else touched this one
    review.apply(b, review.accept_frame, both_accept, user=RITA)  # the same outcome as ann's: no conflict
    done = harvest("sync", str(b.root), "--to", catalogue)
    conflicts = sorted(line for line in done.stderr.splitlines() if line.startswith("conflict:"))
    assert len(conflicts) == 2, done.stderr
    (relabelled,) = [c for c in conflicts if box.det_id[:8] in c]
    (deleted,) = [c for c in conflicts if gone.det_id[:8] in c]
    assert "rita (relabel at" in relabelled and "and ann (relabel at" in relabelled
    assert "rita (accept at" in deleted and "and ann (delete at" in deleted
    assert all("the catalogue keeps ann's, and rita's edit is kept beside it" in c for c in conflicts)

    view = open_mission(catalogue, "m1").view()
    assert view.detection(box.det_id).class_name == "boat"  # the catalogue's stays...
    kept = {c["record_id"]: c for c in view.conflicts()}  # ...and rita's is kept beside it, with both names
    assert set(kept) == {box.det_id, gone.det_id}
    assert (kept[box.det_id]["user_name"], kept[box.det_id]["current_user_name"]) == ("rita", "ann")
    assert kept[box.det_id]["wanted"]["class_name"] == "buoy" and kept[box.det_id]["current"]["class_name"] == "boat"
    assert kept[box.det_id]["seen"]["class_name"] == "swimmer"
    assert (kept[gone.det_id]["wanted"]["status"], kept[gone.det_id]["current"]["status"]) == ("accepted", "rejected")
    # a refused accept is refused whole: its frame and its other boxes stay as the catalogue had them
    assert view.frame(gone.frame_id).status == FrameStatus.PENDING
    assert view.detection(stays.det_id).status == "pending"
    assert view.detection(other.det_id).status == "rejected"  # her other reviews went in
    assert view.frame(both_accept).status == FrameStatus.REVIEWED
    users = sorted(e["user"] for e in view.events())
    assert users == ["ann", "ann", "ann", "rita", "rita"]  # her refused ones are no part of the state

    again = harvest("sync", str(b.root), "--to", catalogue)
    assert "conflict:" not in again.stderr and "2 reviews from this folder wait" in again.stdout
    assert sync(a, catalogue)["up_to_date"]
    assert open_mission(catalogue, "m1").view().detection(box.det_id).class_name == "boat"


# --- what may reach the server, and what may not -----------------------------------------------------------
def test_hostile_names_go_through_as_data(realdata, catalogue, pg_server, tmp_path):
    folder = record(realdata, tmp_path / "ws" / "missions" / "m", 3, name=HOSTILE)
    frame = folder.view().frames()[0]
    with folder.transaction() as tx:
        tx.add_detections([Detection(str(uuid.uuid4()), frame.frame_id, (10, 10, 60, 60), 0, HOSTILE, 1.0,
                                     Kind.HUMAN.value, "accepted")])
    review.apply(folder, review.delete, merged_box(folder, cls="boat").det_id, user=User(HOSTILE, "reviewer"))
    sync(folder, catalogue, tmp_path / "files")
    view = open_mission(catalogue, HOSTILE).view()
    assert view.name == HOSTILE and view.mission["name"] == HOSTILE
    assert view.counts()["by_class"][HOSTILE] == 1
    assert [e["user"] for e in view.events()] == [HOSTILE]
    same_mission(folder, open_mission(catalogue, HOSTILE))
    db = dbname(catalogue)
    tables = pg_server.superuser_sql("SELECT count(*) FROM pg_tables WHERE schemaname = %s", ["harvest"], dbname=db)
    made = 1 + sum(s.lstrip().startswith("CREATE TABLE") for m in MIGRATIONS.values() for s in m)  # +schema_version
    assert tables[0][0] == made  # nothing was dropped
    rows = json.loads(harvest("missions", "--workspace", catalogue, "--json").stdout)
    assert [r["mission"] for r in rows] == [HOSTILE]


def test_the_password_is_never_on_a_command_line(small, catalogue, pg_server, tmp_path):
    folder = station(small, tmp_path, "a")
    secret = pg_server.app_password
    with_password = catalogue.replace("harvest_app@", f"harvest_app:{secret}@")
    refused = sync(folder, with_password, tmp_path / "files", check=False)
    assert refused["rc"] == 2 and "ps" in refused["stderr"] and "pgpass" in refused["stderr"]
    assert secret not in refused["stderr"]
    listed = harvest("missions", "--workspace", with_password, check=False)
    assert listed.returncode == 2 and secret not in listed.stderr + listed.stdout
    db = dbname(catalogue)
    assert pg_server.superuser_sql("SELECT to_regclass('harvest.schema_version')", dbname=db) == [(None,)]

    child = subprocess.Popen([sys.executable, "-m", "harvest.cli", "sync", str(folder.root), "--to", catalogue,
                              "--files", str(tmp_path / "files")], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        argv = environ = b""
        while not argv and child.poll() is None:  # empty for the instant of the exec
            argv = Path(f"/proc/{child.pid}/cmdline").read_bytes()
            environ = Path(f"/proc/{child.pid}/environ").read_bytes()
        argv = argv.split(b"\0")
    finally:
        out, err = child.communicate(timeout=300)
    assert b"sync" in argv and catalogue.encode() in argv  # what ps shows: the URL, without a password
    assert secret.encode() not in b" ".join(argv) and secret.encode() not in environ
    assert child.returncode == 0, err
    assert "(new)" in out and secret not in out + err


def test_a_catalogue_of_a_newer_harvest_is_refused(small, catalogue, pg_server, tmp_path):
    folder = station(small, tmp_path, "a")
    sync(folder, catalogue, tmp_path / "files")
    db = dbname(catalogue)
    pg_server.superuser_sql("INSERT INTO harvest.schema_version (version, by_harvest) VALUES (99, 'a newer one')",
                            dbname=db)
    review.apply(folder, review.delete, merged_box(folder).det_id, user=ANN)
    refused = sync(folder, catalogue, check=False)
    assert refused["rc"] == 2 and "schema version 99" in refused["stderr"] and "upgrade harvest" in refused["stderr"]
    with pytest.raises(StoreError, match="schema version 99.*newer harvest"):
        open_mission(catalogue, "m1")
    assert pg_server.superuser_sql("SELECT count(*) FROM harvest.events", dbname=db) == [(0,)]  # nothing written


def test_the_role_owns_only_harvest_s_schema_and_the_uri_passes_through(small, catalogue, pg_server, tmp_path):
    folder = station(small, tmp_path, "a")
    db = dbname(catalogue)
    sync(folder, catalogue + "&sslmode=disable&application_name=station-a", tmp_path / "files")
    assert pg_server.superuser_sql("SELECT rolsuper, rolcreatedb, rolcreaterole FROM pg_roles WHERE rolname = %s",
                                   ["harvest_app"]) == [(False, False, False)]
    owners = pg_server.superuser_sql("SELECT DISTINCT tableowner FROM pg_tables WHERE schemaname = %s", ["harvest"],
                                     dbname=db)
    assert owners == [("harvest_app",)]
    tcp = pg_server.tcp_url(db)  # the same catalogue over TCP, the password from .pgpass
    required = sync(folder, tcp + "?sslmode=require", check=False)  # sslmode reaches libpq: this server has no TLS
    assert required["rc"] == 2 and "SSL" in required["stderr"]
    assert sync(folder, tcp + "?sslmode=disable")["up_to_date"]  # another URL, the same catalogue: nothing new
    assert open_mission(tcp, "m1").view().counts() == folder.view().counts()


def test_a_database_without_harvest_s_schema_says_who_must_make_it(small, pg_server, catalogue, tmp_path):
    url = pg_server.database(f"noschema_{os.urandom(3).hex()}", schema=False)
    refused = sync(station(small, tmp_path, "a"), url, tmp_path / "files", check=False)
    assert refused["rc"] == 2 and "CREATE SCHEMA harvest AUTHORIZATION harvest_app" in refused["stderr"]


def test_the_test_server_stops_whole_and_leaves_nothing(pg_server):
    from tests.pg import PgServer, processes_of, running

    server = PgServer(pg_server.bin).start()
    try:
        family, base = processes_of(server.proc.pid), server.base
        assert len(family) >= 3  # the postmaster and its background processes
        server.proc.send_signal(signal.SIGSTOP)  # a server that will not hear pg_ctl: the fallback has to act
        server.stop(wait_s=2)
    finally:
        server.stop()
    assert not [p for p in family if running(p)]
    assert not base.exists()


def test_a_damaged_original_is_not_sent_and_the_next_sync_takes_it_once_mended(small, catalogue, tmp_path):
    folder = station(small, tmp_path, "a")
    frame = folder.view().frames()[7]
    path = folder.root / frame.original
    good = path.read_bytes()
    path.write_bytes(good[:-100] + bytes(100))  # a card that lost its last bytes
    damaged = sync(folder, catalogue, tmp_path / "files", check=False)
    assert damaged["rc"] == 2 and "damaged" in damaged["stderr"] and frame.frame_id[:12] in damaged["stderr"]
    view = open_mission(catalogue, "m1").view()
    assert view.counts()["frames"] == 39 and not view.has_frame(frame.frame_id)  # the others went in
    assert not (tmp_path / "files" / frame.original).exists()
    path.write_bytes(good)
    mended = sync(folder, catalogue)
    assert (mended["frames"], mended["originals"]) == (1, 1)
    same_mission(folder, open_mission(catalogue, "m1"))


def test_events_are_append_only_and_open_mission_names_what_is_there(small, catalogue, tmp_path):
    import psycopg

    folder = station(small, tmp_path, "a")
    review.apply(folder, review.delete, merged_box(folder).det_id, user=ANN)
    sync(folder, catalogue, tmp_path / "files")
    with psycopg.connect(catalogue) as conn, pytest.raises(psycopg.errors.RaiseException, match="append-only"):
        conn.execute("UPDATE harvest.events SET user_name = %s", ["mallory"])
    assert isinstance(open_mission(tmp_path / "a", "m1"), MissionStore)  # a folder workspace: the folder's store
    with pytest.raises(StoreError, match=r"no mission 'm2' in the catalogue .*it has: m1"):
        open_mission(catalogue, "m2")
    refused = harvest("ingest", str(folder.root), "--workspace", catalogue, check=False)  # it writes a folder
    assert refused.returncode == 2 and "is a catalogue" in refused.stderr


def test_three_stations_syncing_one_mission_at_once_meet_in_one_state(small, catalogue, tmp_path):
    a, b, c = (station(small, tmp_path, s) for s in "abc")
    gone_a, gone_b = merged_box(a, 1), merged_box(b, 2)
    review.apply(a, review.delete, gone_a.det_id, user=ANN)
    review.apply(b, review.delete, gone_b.det_id, user=RITA)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    runs = [subprocess.Popen([sys.executable, "-m", "harvest.cli", "sync", str(s.root), "--to", catalogue, "--files",
                              str(tmp_path / "files"), "--batch", "4", "--quiet"], cwd=ROOT, env=env, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE) for s in (a, b, c, a)]
    for run in runs:  # the same folder twice at once: the second waits for the first, then has nothing to do
        out, err = run.communicate(timeout=300)
        assert run.returncode == 0, err
    view = open_mission(catalogue, "m1").view()
    assert view.counts()["frames"] == 40 and len(view.detections()) == len(small.view().detections())
    assert view.detection(gone_a.det_id).status == view.detection(gone_b.det_id).status == "rejected"
    assert sorted(e["user"] for e in view.events()) == ["ann", "rita"]
    for s in (a, b, c):
        assert sync(s, catalogue)["conflicts"] == []


# --- reviews in the catalogue ------------------------------------------------------------------------------
def seen(store, frame_id: str) -> review.Seen:
    """What a page shows of a frame: its open boxes as they are now."""
    return review.Seen.of([frame_id], review.open_boxes(store.view(), frame_id))


def test_a_review_in_the_catalogue_and_a_later_sync_of_a_folder_that_never_saw_it(small, catalogue, tmp_path):
    folder = station(small, tmp_path, "a")
    sync(folder, catalogue, tmp_path / "files")
    pg = open_mission(catalogue, "m1")
    by_frame = {}
    for d in folder.view().detections(kind=Kind.MERGED):
        if d.class_name == "swimmer":
            by_frame.setdefault(d.frame_id, d)
    box, other, accepted = list(by_frame.values())[:2] + [list(by_frame)[2]]  # swimmers, on three frames
    review.apply(pg, review.relabel, box.det_id, TAX.resolve("boat"), TAX, user=ANN, seen=seen(pg, box.frame_id))
    review.apply(pg, review.accept_frame, accepted, user=ANN, seen=seen(pg, accepted))
    assert open_mission(catalogue, "m1").view().detection(box.det_id).class_name == "boat"  # another connection

    with pg.transaction() as tx:  # what the catalogue notes of its mission itself (its tracks' linking does)
        tx.update_mission(tracks={"frames": 40, "by": "the catalogue"})
    review.apply(folder, review.relabel, box.det_id, TAX.resolve("buoy"), TAX, user=RITA)  # she never saw ann's
    review.apply(folder, review.delete, other.det_id, user=RITA)  # nobody else touched this one
    done = harvest("sync", str(folder.root), "--to", catalogue)
    conflicts = [line for line in done.stderr.splitlines() if line.startswith("conflict:")]
    assert len(conflicts) == 1 and box.det_id[:8] in conflicts[0], done.stderr
    assert "rita (relabel at" in conflicts[0] and "and ann (relabel at" in conflicts[0]
    view = pg.view()  # the sync raised the version: this store's view is read again
    assert view.detection(box.det_id).class_name == "boat" and view.detection(other.det_id).status == "rejected"
    assert view.frame(accepted).status == FrameStatus.REVIEWED  # the folder's older record did not undo it
    assert view.mission["tracks"] == {"frames": 40, "by": "the catalogue"}  # the folder's record kept it
    assert view.mission["name"] == folder.view().mission["name"]
    (kept,) = view.conflicts()
    assert (kept["user_name"], kept["current_user_name"], kept["wanted"]["class_name"]) == ("rita", "ann", "buoy")
    assert [e["user"] for e in view.events()] == ["ann", "ann", "rita"]
    assert "conflict:" not in harvest("sync", str(folder.root), "--to", catalogue).stderr

    review.apply(pg, review.undo, user=ANN)  # ann's accept, then her relabel: as recorded again
    review.apply(pg, review.undo, user=ANN)
    view = pg.view()
    assert view.frame(accepted).status == FrameStatus.PENDING
    assert view.detection(box.det_id) == box
    assert [e.get("undone_by") is not None for e in view.events()] == [True, True, False, False, False]
    with pytest.raises(review.ReviewError, match="nothing to undo.*by ann"):
        review.apply(pg, review.undo, user=ANN)


def test_hostile_names_go_through_a_review_in_the_catalogue(realdata, catalogue, pg_server, tmp_path):
    folder = record(realdata, tmp_path / "ws" / "missions" / "m", 3, name=HOSTILE)
    sync(folder, catalogue, tmp_path / "files")
    pg = open_mission(catalogue, HOSTILE)
    hostile = Taxonomy(tuple(ClassInfo(c.id, HOSTILE if c.name == "buoy" else c.name, c.colour) for c in TAX.classes))
    someone = User(HOSTILE, "reviewer")
    box = merged_box(folder, 0, cls="boat")
    review.apply(pg, review.relabel, box.det_id, hostile.resolve(HOSTILE), hostile, user=someone,
                 seen=seen(pg, box.frame_id))
    review.apply(pg, review.add_box, box.frame_id, [5, 5, 50, 50], hostile.resolve(HOSTILE), hostile, user=someone)
    assert claim_first(pg, someone.name, [box.frame_id]) == box.frame_id
    view = open_mission(catalogue, HOSTILE).view()
    assert view.detection(box.det_id).class_name == HOSTILE and view.counts()["by_class"][HOSTILE] == 2
    assert [e["user"] for e in view.events()] == [someone.name] * 2
    assert read_claims(pg)[box.frame_id].user == someone.name
    review.apply(pg, review.undo, user=someone)
    review.apply(pg, review.undo, user=someone)
    assert open_mission(catalogue, HOSTILE).view().detection(box.det_id) == box
    tables = pg_server.superuser_sql("SELECT count(*) FROM pg_tables WHERE schemaname = %s", ["harvest"],
                                     dbname=dbname(catalogue))
    made = 1 + sum(s.lstrip().startswith("CREATE TABLE") for m in MIGRATIONS.values() for s in m)  # +schema_version
    assert tables[0][0] == made  # nothing was dropped


def test_a_view_after_a_review_reads_again_only_the_blocks_it_changed(small, catalogue, tmp_path, monkeypatch):
    import harvest.store.pg.view as pg_view

    monkeypatch.setattr(pg_view, "SEGMENT_FRAMES", 8)  # 40 frames: five blocks
    folder = station(small, tmp_path, "a")
    sync(folder, catalogue, tmp_path / "files")
    pg = open_mission(catalogue, "m1")
    before = pg.view().digests()
    box = merged_box(folder, 0)
    review.apply(pg, review.delete, box.det_id, user=ANN, seen=seen(pg, box.frame_id))
    after = pg.view().digests()
    fresh = open_mission(catalogue, "m1").view().digests()  # read whole
    assert [d.rows for d in after] == [d.rows for d in fresh]
    changed = [k for k, (a, b) in enumerate(zip(before, after, strict=True)) if a is not b]
    assert len(changed) == 1 and box.frame_id in after[changed[0]].by_frame  # the others, memos and all, kept
    assert box.det_id not in after[changed[0]].by_frame[box.frame_id]["open"]
    review.apply(folder, review.accept_frame, folder.view().frames()[-1].frame_id, user=RITA)
    sync(folder, catalogue)  # a sync's change, the same way
    assert [d.rows for d in pg.view().digests()] == [d.rows for d in open_mission(catalogue, "m1").view().digests()]
