"""A team on one ground station: accounts, roles enforced in the library, attribution, stale edits,
per-user undo, claims, the login throttle, and `harvest users` / `harvest app` refusing what is unsafe.

Missions are real: real SeaDronesSee frames recorded by the real bundled demo model. Roles, stale
edits, undo and claims run on both backends of the store (the ``backend`` fixture: the folder, and the
same mission in the catalogue, where two stores are two database connections).
"""

from __future__ import annotations

import json
import shutil
import socket
import stat
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from harvest import review
from harvest.accounts import LOCAL, AccessDenied, Accounts, AccountsError, User, acting_user, reviewed_by
from harvest.classes import load_taxonomy
from harvest.login import LoginThrottle, client_address
from harvest.onboard.options import RecordOptions
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore, StoreError
from harvest.store.claims import CLAIMS_FILE, claim_first, held_by_others, read_claims, release

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
ALICE, BOB, VIEWER = User("alice", "reviewer"), User("bob", "reviewer"), User("vera", "viewer")


@pytest.fixture(scope="module")
def recorded(realdata, demo_model, tmp_path_factory):
    """Four real frames recorded once by the real demo model; tests copy the mission before changing it."""
    from harvest.onboard.detect import YoloDetector

    frames = tmp_path_factory.mktemp("frames")
    for name in sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))[:4]:
        shutil.copy(name, frames / name.name)
    root = tmp_path_factory.mktemp("rec") / "m"
    store = MissionStore.create(root)
    detector = YoloDetector(demo_model, conf=0.1, imgsz=320)
    recorder = Recorder(store, detector, TAX, RecordOptions(imgsz=320))
    summary = recorder.run(iter_source(str(frames)))
    from harvest.onboard.notes import note_model, note_run

    note_model(store, detector, RecordOptions(imgsz=320))
    note_run(store, detector, RecordOptions(imgsz=320), str(frames), summary)
    assert summary.frames == 4
    return root


@pytest.fixture
def folder(recorded, tmp_path):
    shutil.copytree(recorded, tmp_path / "m")
    return MissionStore.open(tmp_path / "m")


@pytest.fixture
def mission(folder, backend):
    return backend(folder)


def a_box(store):
    view = store.view()
    for frame in view.frames():
        boxes = review.open_boxes(view, frame.frame_id)
        if boxes:
            return view, frame, boxes
    raise AssertionError("the demo model found nothing on these frames")


# --- accounts ----------------------------------------------------------------------------------------

def test_accounts_file_is_private_holds_only_argon2_hashes_and_refuses_what_it_should(tmp_path):
    path = tmp_path / "accounts.json"
    accounts = Accounts.load(path)
    assert not accounts
    with pytest.raises(AccountsError, match="must be an admin"):
        accounts.add("ann", "reviewer", "pw")
    assert accounts.add("ann", "admin", "correct horse") == []
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert "correct horse" not in text and "$argon2id$" in text
    again = Accounts.load(path)
    assert again.verify("ann", "correct horse") == User("ann", "admin")
    assert again.verify("ann", "wrong") is None and again.verify("nobody", "correct horse") is None
    with pytest.raises(AccountsError, match="exists already"):
        again.add("ann", "viewer", "x")
    with pytest.raises(AccountsError, match="empty password"):
        again.add("bea", "viewer", "")
    with pytest.raises(AccountsError, match="not allowed"):
        again.add("../etc", "viewer", "x")
    with pytest.raises(AccountsError, match="last admin"):
        again.remove("ann")
    with pytest.raises(AccountsError, match="last admin"):
        again.set_role("ann", "viewer")
    again.add("bea", "admin", "pw2")
    again.set_role("ann", "viewer")  # now there is another admin
    assert Accounts.load(path).user("ann") == User("ann", "viewer")
    with pytest.raises(AccountsError, match="role 'god'"):
        again.set_role("ann", "god")
    assert Accounts.load(path).user("ann") == User("ann", "viewer")  # nothing written
    key = again.session_key("ann")
    again.set_password("ann", "new one")
    assert again.session_key("ann") != key  # a new password ends the sessions and cookies of the old one
    again.remove("ann")
    again.add("ann", "viewer", "new one")
    assert again.session_key("ann") not in (key, None)


@pytest.mark.parametrize("content", ["{not json", '{"format": "other"}', "", '{"format": "harvest-accounts", '
                                     '"cookie_key": "k", "users": {"x": {"role": "god", "hash": "$argon2id$"}}}'])
def test_a_broken_accounts_file_is_an_error_naming_it_never_no_accounts(tmp_path, content):
    path = tmp_path / "accounts.json"
    path.write_text(content)
    with pytest.raises(AccountsError, match=str(path)):
        Accounts.load(path)


def test_a_notebook_user_is_attribution_and_must_be_an_account_when_there_are_accounts(tmp_path):
    assert acting_user(tmp_path, None) == LOCAL
    assert acting_user(tmp_path, "sam") == User("sam", "admin")
    Accounts.load(tmp_path / "accounts.json").add("ann", "admin", "pw")
    with pytest.raises(AccountsError, match="say who you are"):
        acting_user(tmp_path, None)
    with pytest.raises(AccountsError, match="no account 'sam'"):
        acting_user(tmp_path, "sam")
    assert acting_user(tmp_path, "ann") == User("ann", "admin")


# --- roles, attribution, stale edits, undo ------------------------------------------------------------

def test_a_viewers_relabel_is_refused_by_the_library_and_changes_nothing(mission):
    view, _, boxes = a_box(mission)
    before = [e["event_id"] for e in view.events()]
    with pytest.raises(AccessDenied, match="vera is a viewer"):
        review.apply(mission, review.relabel, boxes[0].det_id, TAX.resolve("ship"), TAX, user=VIEWER)
    after = mission.view()
    assert after.detection(boxes[0].det_id) == boxes[0]
    assert [e["event_id"] for e in after.events()] == before


def test_every_event_names_its_user_and_the_model_and_merge_rule_that_recorded_the_frame(mission, demo_model):
    from harvest.onboard.detect import file_sha256

    view, frame, boxes = a_box(mission)
    review.apply(mission, review.relabel, boxes[0].det_id, TAX.resolve("ship"), TAX, user=ALICE, seen=review.Seen.of([frame.frame_id], boxes))
    review.apply(mission, review.accept_frame, frame.frame_id, user=BOB, seen=review.Seen.of([frame.frame_id], review.open_boxes(mission.view(), frame.frame_id)))
    events = mission.view().events()
    assert [e["user"] for e in events[-2:]] == ["alice", "bob"]
    run = events[-1]["recorded_by"][frame.frame_id]
    assert run == {"sha256": file_sha256(demo_model), "model": demo_model.name,
                   "merge_box": RecordOptions().box_rule}
    assert reviewed_by(events) == {"bob": 1}


def test_an_edit_on_a_box_someone_changed_since_the_page_read_it_is_refused_naming_them(mission):
    view, frame, boxes = a_box(mission)
    target = boxes[0]
    seen_by_bob = review.open_boxes(view, frame.frame_id)  # bob's page, read before alice's change
    review.apply(mission, review.relabel, target.det_id, TAX.resolve("ship"), TAX, user=ALICE, seen=review.Seen.of([frame.frame_id], boxes))
    with pytest.raises(review.StaleEdit, match="changed by alice"):
        review.apply(mission, review.relabel, target.det_id, TAX.resolve("buoy"), TAX, user=BOB, seen=review.Seen.of([frame.frame_id], seen_by_bob))
    assert mission.view().detection(target.det_id).class_name == "ship"  # alice's change, kept
    with pytest.raises(review.StaleEdit):  # accepting the frame would accept what bob never saw
        review.apply(mission, review.accept_frame, frame.frame_id, user=BOB, seen=review.Seen.of([frame.frame_id], seen_by_bob))
    fresh = review.open_boxes(mission.view(), frame.frame_id)
    review.apply(mission, review.relabel, target.det_id, TAX.resolve("buoy"), TAX, user=BOB, seen=review.Seen.of([frame.frame_id], fresh))
    assert mission.view().detection(target.det_id).class_name == "buoy"


def test_an_accept_of_a_frame_not_shown_or_missing_a_shown_box_is_refused(mission):
    view, frame, boxes = a_box(mission)
    others = [f.frame_id for f in view.frames() if f.frame_id != frame.frame_id]
    shown = review.Seen.of([frame.frame_id], boxes)
    with pytest.raises(review.StaleEdit, match="not the one on your page"):  # it left the queue meanwhile
        review.apply(mission, review.accept_frame, others[0], user=ALICE, seen=shown)
    review.apply(mission, review.delete, boxes[0].det_id, user=BOB)  # bob rejects a box alice sees
    with pytest.raises(review.StaleEdit, match="changed by bob"):
        review.apply(mission, review.accept_frame, frame.frame_id, user=ALICE, seen=shown)
    assert mission.view().frame(frame.frame_id).status == "pending"


def test_an_accept_repeated_from_the_same_page_changes_nothing_and_is_no_error(mission):
    view, frame, boxes = a_box(mission)
    shown = review.Seen.of([frame.frame_id], review.open_boxes(view, frame.frame_id))
    review.apply(mission, review.accept_frame, frame.frame_id, user=ALICE, seen=shown)
    events = len(mission.view().events())
    review.apply(mission, review.accept_frame, frame.frame_id, user=ALICE, seen=shown)  # a double click
    assert len(mission.view().events()) == events and mission.view().frame(frame.frame_id).status == "reviewed"
    with pytest.raises(review.StaleEdit, match="changed by alice"):  # bob's page showed them pending
        review.apply(mission, review.accept_frame, frame.frame_id, user=BOB, seen=shown)
    review.apply(mission, review.undo, user=ALICE)
    with pytest.raises(review.StaleEdit):  # undone: accepting again needs the page as it is now
        review.apply(mission, review.accept_frame, frame.frame_id, user=ALICE, seen=review.Seen.of(
            [frame.frame_id], [replace(d, status="accepted") for d in shown.boxes]))
    review.apply(mission, review.accept_frame, frame.frame_id, user=ALICE, seen=shown)
    assert mission.view().frame(frame.frame_id).status == "reviewed"


def test_undo_takes_back_the_users_own_last_action_and_never_overwrites_another(mission):
    view, frame, boxes = a_box(mission)
    first = boxes[0]
    review.apply(mission, review.relabel, first.det_id, TAX.resolve("ship"), TAX, user=ALICE)
    other = next((d for d in review.open_boxes(mission.view()) if d.det_id != first.det_id), None)
    if other is not None:
        review.apply(mission, review.delete, other.det_id, user=BOB)
    review.apply(mission, review.undo, user=ALICE)  # alice's relabel, though bob acted last
    view = mission.view()
    assert view.detection(first.det_id).class_name == first.class_name
    if other is not None:
        assert view.detection(other.det_id).status == "rejected"
    with pytest.raises(review.ReviewError, match="nothing to undo.*by alice"):
        review.apply(mission, review.undo, user=ALICE)
    # bob's change to a box alice changed before: alice's undo would overwrite it
    review.apply(mission, review.relabel, first.det_id, TAX.resolve("buoy"), TAX, user=ALICE)
    review.apply(mission, review.relabel, first.det_id, TAX.resolve("boat"), TAX, user=BOB)
    review.apply(mission, review.undo, user=BOB)
    review.apply(mission, review.relabel, first.det_id, TAX.resolve("swimmer"), TAX, user=BOB)
    with pytest.raises(review.StaleEdit, match="changed by bob"):
        review.apply(mission, review.undo, user=ALICE)
    assert mission.view().detection(first.det_id).class_name == "swimmer"


# --- claims ---------------------------------------------------------------------------------------------

def test_claims_hand_two_reviewers_different_frames_and_expire(mission):
    ids = [f.frame_id for f in mission.view().frames()]
    now = time.time()
    a = claim_first(mission, "alice", ids, now=now)
    b = claim_first(mission, "bob", ids, now=now)
    assert a == ids[0] and b == ids[1]
    assert claim_first(mission, "alice", ids, now=now) == a  # renewed, not moved
    assert held_by_others(read_claims(mission, now), "bob") == {a}
    later = now + 301  # alice stopped working: her lease ran out
    assert claim_first(mission, "bob", [a, *ids], now=later) == a
    assert claim_first(mission, "bob", ids[2:], now=later) == ids[2]  # one claim per reviewer
    assert set(read_claims(mission, later)) == {ids[2]}
    release(mission, "bob")
    assert read_claims(mission) == {}


def test_a_frame_accepted_since_the_queue_was_read_is_not_claimed(mission):
    """Bob's queue was read while Alice held its first frame; she accepts it and takes her next: that
    frame is free again but no longer pending, so Bob's claim passes over it."""
    ids = [f.frame_id for f in mission.view().frames()]
    bobs_queue = list(ids)  # read before Alice's accept
    assert claim_first(mission, "alice", ids, status="pending") == ids[0]
    view = mission.view()
    review.apply(mission, review.accept_frame, ids[0], user=User("alice", "reviewer"),
                 seen=review.Seen.of([ids[0]], review.open_boxes(view, ids[0])))
    assert claim_first(mission, "alice", ids[1:], status="pending") == ids[1]  # lets go of ids[0]
    assert claim_first(mission, "bob", bobs_queue, status="pending") == ids[2]
    assert claim_first(mission, "carol", bobs_queue) == ids[0]  # without a status: every frame, as before


CLAIMER = """
import sys, time
from harvest.store.claims import claim_first
store, ids = OPENER, sys.argv[2:]
while time.time() < float(sys.argv[1]):
    time.sleep(0.005)
print(claim_first(store, WHO, ids))
"""


def test_two_processes_claiming_at_once_get_different_frames(mission, backend):
    ids = [f.frame_id for f in mission.view().frames()]
    start = f"{time.time() + 1.5:.3f}"
    code = CLAIMER.replace("OPENER", backend.opener(mission))
    procs = [subprocess.Popen([sys.executable, "-c", code.replace("WHO", repr(who)), start, *ids],
                              stdout=subprocess.PIPE, text=True, cwd=ROOT) for who in ("alice", "bob")]
    got = [p.communicate(timeout=60)[0].strip() for p in procs]
    assert sorted(got) == sorted(ids[:2])
    assert {c.user for c in read_claims(mission).values()} == {"alice", "bob"}


def test_claims_are_never_doubled_eight_reviewers_fifty_claims_each(mission, backend):
    """Eight reviewers, each on a store of their own (on the catalogue: a connection each), claim at once,
    fifty rounds: in every round each frame went to one reviewer at most, and the claims kept are theirs."""
    ids = [f.frame_id for f in mission.view().frames()] + [f"extra-{k:02d}" for k in range(8)]
    users = [f"r{k}" for k in range(8)]
    stores = [backend.reopen(mission) for _ in users]
    rounds, barrier = 50, threading.Barrier(len(users))
    got: dict[int, list] = {r: [None] * len(users) for r in range(rounds)}
    failed: list[BaseException] = []

    def work(k: int) -> None:
        try:
            for r in range(rounds):
                barrier.wait(timeout=60)
                order = ids[r % len(ids):] + ids[:r % len(ids)]  # a new first candidate every round
                got[r][k] = claim_first(stores[k], users[k], order)
                barrier.wait(timeout=60)
        except BaseException as exc:  # noqa: BLE001 - said by the assertion below
            failed.append(exc)
            barrier.abort()

    threads = [threading.Thread(target=work, args=(k,)) for k in range(len(users))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not failed, failed
    for r, frames in got.items():
        held = [f for f in frames if f is not None]
        assert len(held) == len(set(held)) == len(users), (r, frames)  # 12 candidates: a frame for each
    claims = read_claims(mission)
    assert {fid: c.user for fid, c in claims.items()} == dict(zip(got[rounds - 1], users, strict=True))


def test_an_edit_racing_another_waits_for_it_and_is_refused_naming_its_user(mission, backend):
    """Two stores (two app servers; on the catalogue, two connections) act on one box at once: the second
    waits for the first's commit (its frame is locked while the first acts), then reads its change and is
    refused with StaleEdit naming the first user; the first user's change is kept."""
    view, frame, boxes = a_box(mission)
    target, seen = boxes[0], review.Seen.of([frame.frame_id], boxes)
    inside, go = threading.Event(), threading.Event()
    results: dict[str, object] = {}

    def slow_relabel(tx, *args):
        change = review.relabel(tx, *args)
        inside.set()
        go.wait(30)
        return change

    def act(name, store, action, cls, user):
        try:
            results[name] = review.apply(store, action, target.det_id, TAX.resolve(cls), TAX, user=user, seen=seen)
        except Exception as exc:  # noqa: BLE001 - what the assertions look at
            results[name] = exc

    first = threading.Thread(target=act, args=("alice", mission, slow_relabel, "ship", ALICE))
    second = threading.Thread(target=act, args=("bob", backend.reopen(mission), review.relabel, "buoy", BOB))
    first.start()
    assert inside.wait(30)
    second.start()
    second.join(timeout=1.0)
    assert second.is_alive() and "bob" not in results  # waiting for alice's transaction
    go.set()
    first.join(timeout=60)
    second.join(timeout=60)
    assert isinstance(results["alice"], review.Change), results["alice"]
    assert isinstance(results["bob"], review.StaleEdit) and "changed by alice" in str(results["bob"])
    assert backend.reopen(mission).view().detection(target.det_id).class_name == "ship"


def test_a_broken_claims_file_is_an_error_naming_it(folder):
    (folder.root / CLAIMS_FILE).write_text("{")
    with pytest.raises(StoreError, match=CLAIMS_FILE):
        read_claims(folder)


# --- login rules ------------------------------------------------------------------------------------

def test_five_failures_in_a_minute_mean_a_wait_and_the_right_password_works_after_it():
    clock = [1000.0]
    throttle = LoginThrottle(wait_s=30, clock=lambda: clock[0])
    for _ in range(5):
        assert throttle.begin("ann", "10.0.0.9") == 0
        throttle.failed("ann", "10.0.0.9")
    assert throttle.begin("ann", "10.0.0.9") == 30  # the sixth try is throttled
    assert throttle.wait("ann", "10.0.0.7") == 30  # per account, from any address
    assert throttle.wait("bea", "10.0.0.9") == 30  # and per address, for any account
    assert throttle.wait("bea", "10.0.0.7") == 0
    clock[0] += 31
    assert throttle.begin("ann", "10.0.0.9") == 0
    throttle.succeeded("ann", "10.0.0.9")
    for _ in range(4):  # failures spread over more than a minute never add up to a wait
        throttle.begin("cid", None)
        throttle.failed("cid", None)
        clock[0] += 20
    throttle.begin("cid", None)
    throttle.failed("cid", None)
    assert throttle.wait("cid", None) == 0


def test_tries_being_checked_count_so_parallel_guesses_cannot_pass_the_throttle_together():
    throttle = LoginThrottle(wait_s=30, clock=lambda: 1000.0)
    started = [throttle.begin("ann", f"10.0.0.{k}") for k in range(8)]  # eight at once, none answered yet
    assert started == [0] * 5 + [30] * 3
    throttle.succeeded("ann", "10.0.0.1")  # a right password takes its try back
    assert throttle.begin("ann", "10.0.0.1") == 0


def test_the_app_clock_moves_on_only_by_its_skew_file_and_never_back(tmp_path, monkeypatch):
    """harvest.clock: what the browser tests move a server's sessions and throttle on with."""
    import time

    from harvest import clock

    monkeypatch.delenv(clock.SKEW_FILE_ENV, raising=False)
    assert clock.skew() == 0.0
    skew = tmp_path / "skew"
    monkeypatch.setenv(clock.SKEW_FILE_ENV, str(skew))
    assert clock.skew() == 0.0  # no file yet
    skew.write_text("61.5")
    assert clock.skew() == 61.5 and abs(clock.now() - time.time() - 61.5) < 1
    assert abs(clock.monotonic() - time.monotonic() - 61.5) < 1
    for text in ("-30", "soon", ""):  # never back, and nothing that is no number
        skew.write_text(text)
        assert clock.skew() == 0.0


def test_a_login_log_line_cannot_be_forged_by_the_name(tmp_path):
    from harvest.login import log_login

    log_login(tmp_path / "accounts.json", "ann\n2026-01-01\tadmin\tloopback\tok", None, "wrong name or password")
    lines = (tmp_path / "logins.log").read_text().splitlines()
    assert len(lines) == 1 and lines[0].count("\t") == 3


def test_the_forwarded_address_counts_only_from_a_trusted_proxy():
    trusted = frozenset({"10.0.0.2"})
    assert client_address("10.0.0.2", "203.0.113.5, 10.0.0.2", trusted) == "203.0.113.5"
    assert client_address("198.51.100.4", "203.0.113.5", trusted) == "198.51.100.4"  # anyone can write it
    assert client_address(None, "203.0.113.5", trusted) is None
    assert client_address("10.0.0.2", "not-an-ip", trusted) == "10.0.0.2"


# --- the commands -------------------------------------------------------------------------------------

def harvest(*args, stdin: str = ""):
    return subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], input=stdin, capture_output=True,
                          text=True, cwd=ROOT, timeout=120)


def test_harvest_users_add_list_passwd_role_remove_from_a_pipe(tmp_path):
    ws = tmp_path / "ws"
    assert harvest("users", "add", "ann", "--role", "admin", "--workspace", ws, stdin="s3cret\n").returncode == 0
    assert harvest("users", "add", "bob", "--role", "reviewer", "--workspace", ws, stdin="pw\n").returncode == 0
    out = harvest("users", "list", "--json", "--workspace", ws)
    assert [(u["name"], u["role"]) for u in json.loads(out.stdout)] == [("ann", "admin"), ("bob", "reviewer")]
    assert "s3cret" not in (ws / "accounts.json").read_text() + out.stdout + out.stderr
    assert harvest("users", "passwd", "bob", "--workspace", ws, stdin="new\n").returncode == 0
    assert Accounts.load(ws / "accounts.json").verify("bob", "new") == User("bob", "reviewer")
    refused = harvest("users", "add", "bob", "--role", "viewer", "--workspace", ws, stdin="x\n")
    assert refused.returncode == 2 and "exists already" in refused.stderr
    empty = harvest("users", "add", "cy", "--role", "viewer", "--workspace", ws, stdin="\n")
    assert empty.returncode == 2 and "empty password" in empty.stderr
    last = harvest("users", "role", "ann", "viewer", "--workspace", ws)
    assert last.returncode == 2 and "last admin" in last.stderr
    assert harvest("users", "remove", "bob", "--workspace", ws).returncode == 0
    (ws / "accounts.json").write_text("{")
    broken = harvest("users", "list", "--workspace", ws)
    assert broken.returncode == 2 and "accounts.json" in broken.stderr


def test_harvest_users_add_refuses_a_bad_name_before_asking_for_a_password(tmp_path):
    ws = tmp_path / "ws"
    out = harvest("users", "add", "Bad Name", "--role", "admin", "--workspace", ws)  # nothing on stdin
    assert out.returncode == 2 and "not allowed" in out.stderr
    out = harvest("users", "add", "rita", "--role", "reviewer", "--workspace", ws)
    assert out.returncode == 2 and "must be an admin" in out.stderr
    assert not (ws / "accounts.json").exists()


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_harvest_app_beyond_loopback_without_accounts_exits_2_and_leaves_nothing_listening(tmp_path):
    port = _port()
    out = harvest("app", "--address", "0.0.0.0", "--port", port, "--workspace", tmp_path / "ws")
    assert out.returncode == 2 and "harvest users add" in out.stderr
    assert not _listening(port)
    behind = harvest("app", "--trusted-proxy", "127.0.0.1", "--port", port, "--workspace", tmp_path / "ws")
    assert behind.returncode == 2 and "harvest users add" in behind.stderr  # a proxy's clients are not local
    harvest("users", "add", "ann", "--role", "admin", "--workspace", tmp_path / "ws", stdin="pw\n")
    forever = harvest("app", "--session-hours", "inf", "--port", port, "--workspace", tmp_path / "ws")
    assert forever.returncode == 2 and "--session-hours" in forever.stderr
    assert not _listening(port)


def test_harvest_app_refuses_missing_or_mismatched_tls_files(tmp_path):
    pytest.importorskip("cryptography")
    from tests.helpers_tls import self_signed

    ws = tmp_path / "ws"
    harvest("users", "add", "ann", "--role", "admin", "--workspace", ws, stdin="pw\n")
    cert, key = self_signed(tmp_path / "a")
    _, other_key = self_signed(tmp_path / "b")
    port = _port()
    for extra, why in (([ "--tls-cert", cert], "go together"), (["--tls-cert", cert, "--tls-key", tmp_path / "no.pem"],
                       "no such file"), (["--tls-cert", cert, "--tls-key", other_key], "its private key")):
        out = harvest("app", "--port", port, "--workspace", ws, *extra)
        assert out.returncode == 2 and why in out.stderr, out.stderr
        assert not _listening(port)
