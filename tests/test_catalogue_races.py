"""Two reviewers' actions on the same frames at the same moment, in a real PostgreSQL (tests/pg.py): two
PgMission stores (two app servers), each in a thread of its own, touching two frames in opposite orders.

* With the actions' own rules (harvest.review.footprint) every frame an action reads is locked at once in
  frame-id order, so no deadlock happens at all: each transaction runs once, and both commit.
* An action without such a rule, which locks as it reads, is made to deadlock for real (each holds one
  frame and waits for the other's); the database rolls one back, harvest.review.apply runs it again
  (harvest.store.retry) and it commits, or, when the winner changed the very boxes it acts on, its
  stale-edit check on the new state refuses it naming the winner. The user never sees "try again", and
  the events are exactly the commits.
"""

from __future__ import annotations

import threading
import time

import pytest

from harvest import review
from harvest.accounts import User
from harvest.classes import load_taxonomy
from harvest.store.pg import sync_mission
from harvest.store.pg.url import connect
from harvest.workspace import open_mission
from tests.test_catalogue import dbname, record

pytest.importorskip("psycopg", reason="the catalogue needs psycopg 3: pip install -e '.[pg]'")

TAX = load_taxonomy()
ANN, BOB = User("ann", "reviewer"), User("bob", "reviewer")


@pytest.fixture
def two_servers(realdata, catalogue, tmp_path):
    """(store of ann's server, store of bob's, frame A, frame B): the same mission opened twice, and two
    frames with two open boxes each, A before B in frame-id order (the order the catalogue locks in)."""
    folder = record(realdata, tmp_path / "ws" / "missions" / "m1", 8)  # the first six have one box each
    report = sync_mission(folder, catalogue, files=tmp_path / "files")
    assert not report.problems and not report.conflicts, report.line()
    stores = [open_mission(catalogue, "m1") for _ in range(2)]
    view = stores[0].view()
    frames = sorted(f.frame_id for f in view.frames() if len(review.open_boxes(view, f.frame_id)) >= 2)[:2]
    assert len(frames) == 2, "these frames have too few boxes for the test"
    yield (*stores, *frames)
    for store in stores:
        store.close()


def shown(store, frames) -> review.Seen:
    """What a page of both frames shows: their open boxes as they are now."""
    view = store.view()
    return review.Seen.of(frames, [d for f in frames for d in review.open_boxes(view, f)])


def counting(store, monkeypatch) -> list[int]:
    """The transactions the store begins, one list item each (a retry is a second)."""
    begun: list[int] = []
    opened = store.transaction

    def transaction():
        begun.append(1)
        return opened()

    monkeypatch.setattr(store, "transaction", transaction)
    return begun


def at_once(*calls) -> list[object]:
    """Each call in a thread of its own, started together; what each returned or raised."""
    results: list[object] = [None] * len(calls)

    def run(k, call):
        try:
            results[k] = call()
        except Exception as exc:  # noqa: BLE001 - what the assertions look at
            results[k] = exc

    threads = [threading.Thread(target=run, args=(k, c)) for k, c in enumerate(calls)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not any(t.is_alive() for t in threads)
    return results


def waiting_for_locks(url: str, n: int) -> None:
    """Until ``n`` sessions of the catalogue wait for a row lock."""
    with connect(url) as conn:
        end = time.monotonic() + 30
        while conn.execute("SELECT count(*) FROM pg_stat_activity WHERE datname = current_database() "
                           "AND wait_event_type = 'Lock'").fetchone()[0] < n:
            assert time.monotonic() < end, f"{n} transactions never came to wait for the frames' locks"
            time.sleep(0.02)


def test_opposite_order_bulk_relabels_lock_in_one_order_and_both_commit_without_a_retry(
        two_servers, catalogue, monkeypatch):
    ann_store, bob_store, a, b = two_servers
    view = ann_store.view()
    (a1, a2), (b1, b2) = (review.open_boxes(view, f)[:2] for f in (a, b))
    seen = shown(ann_store, [a, b])
    ann_begun, bob_begun = counting(ann_store, monkeypatch), counting(bob_store, monkeypatch)
    with connect(catalogue) as blocker:  # both frames held, so the two actions start as one
        with blocker.transaction():
            blocker.execute("SELECT frame_id FROM harvest.frames WHERE frame_id = ANY(%s) ORDER BY frame_id "
                            "FOR UPDATE", [[a, b]])
            results_box: list[list[object]] = []
            runner = threading.Thread(target=lambda: results_box.append(at_once(
                lambda: review.apply(ann_store, review.relabel, [a1.det_id, b1.det_id], TAX.resolve("boat"), TAX,
                                     user=ANN, seen=seen),  # A, then B
                lambda: review.apply(bob_store, review.relabel, [b2.det_id, a2.det_id], TAX.resolve("buoy"), TAX,
                                     user=BOB, seen=seen))))  # B, then A
            runner.start()
            waiting_for_locks(catalogue, 2)
        runner.join(timeout=120)
    (results,) = results_box
    assert all(isinstance(r, review.Change) for r in results), results
    assert (len(ann_begun), len(bob_begun)) == (1, 1)  # no deadlock, so no retry: each ran once
    now = open_mission(catalogue, "m1").view()
    assert {d: now.detection(d).class_name for d in (a1.det_id, b1.det_id, a2.det_id, b2.det_id)} == {
        a1.det_id: "boat", b1.det_id: "boat", a2.det_id: "buoy", b2.det_id: "buoy"}
    assert sorted(e["user"] for e in now.events()) == ["ann", "bob"]  # one event a commit


def crossing(first: str, second: str, barrier: threading.Barrier, bulk):
    """An action of a caller's own (no footprint rule, so it locks as it reads): it reads box ``first``
    (its frame's row locked), waits until the other thread holds its own first frame (on its first try
    only), then does ``bulk`` (relabel or delete) on both boxes: the second frame's lock is the other's."""
    tries: list[int] = []

    def action(tx, *args):
        tx.detection(first)
        tries.append(1)
        if len(tries) == 1:
            barrier.wait(timeout=30)
        return bulk(tx, [first, second], *args)

    return action, tries


@pytest.mark.parametrize("same_boxes", [False, True], ids=["other-boxes", "same-boxes"])
def test_a_real_deadlock_is_run_again_and_never_overwrites_the_winner(two_servers, catalogue, same_boxes):
    ann_store, bob_store, a, b = two_servers
    view = ann_store.view()
    (a1, a2), (b1, b2) = (review.open_boxes(view, f)[:2] for f in (a, b))
    seen = shown(ann_store, [a, b])
    barrier = threading.Barrier(2)
    ann_action, ann_tries = crossing(a1.det_id, b1.det_id, barrier, review.relabel)
    bob_action, bob_tries = (crossing(b1.det_id, a1.det_id, barrier, review.delete) if same_boxes else
                             crossing(b2.det_id, a2.det_id, barrier, review.relabel))
    bob_args = () if same_boxes else (TAX.resolve("buoy"), TAX)
    results = at_once(
        lambda: review.apply(ann_store, ann_action, TAX.resolve("boat"), TAX, user=ANN, seen=seen),
        lambda: review.apply(bob_store, bob_action, *bob_args, user=BOB, seen=seen))
    assert not [r for r in results if isinstance(r, Exception) and not isinstance(r, review.StaleEdit)], results
    assert sorted((len(ann_tries), len(bob_tries))) == [1, 2]  # the database broke the deadlock: one ran again
    now = open_mission(catalogue, "m1").view()
    events = now.events()
    committed = [user.name for user, r in zip((ANN, BOB), results, strict=True) if isinstance(r, review.Change)]
    assert sorted(e["user"] for e in events) == sorted(committed)  # one event a commit, none for a refusal
    if not same_boxes:  # both commit, each on its own boxes
        assert committed == ["ann", "bob"]
        assert [now.detection(d).class_name for d in (a1.det_id, b1.det_id, a2.det_id, b2.det_id)] == [
            "boat", "boat", "buoy", "buoy"]
        return
    # the same two boxes: the winner's change stands; the one run again saw it and was refused, naming them
    (winner,) = committed
    (refused,) = [r for r in results if isinstance(r, review.StaleEdit)]
    assert f"changed by {winner}" in str(refused)
    boxes = [now.detection(d) for d in (a1.det_id, b1.det_id)]
    if winner == "ann":
        assert [d.class_name for d in boxes] == ["boat", "boat"] and {d.status for d in boxes} != {"rejected"}
    else:
        assert [d.status for d in boxes] == ["rejected", "rejected"] and [d.class_name for d in boxes] == [
            a1.class_name, b1.class_name]


def test_a_race_lost_on_every_try_is_the_error_saying_how_many_tries(two_servers, pg_server, catalogue):
    """A transaction that loses a real deadlock each time gives up after its tries: the error names the
    mission and the tries, and nothing of it was written. Its opponent, another session of the server,
    holds frame B and then asks for A, which the transaction holds while it asks for B; the opponent's
    deadlock_timeout is long, so the database always picks the transaction as the one to roll back."""
    import psycopg

    from harvest.store.retry import WriteConflict, retried

    ann_store, _, a, b = two_servers
    holds_b, holds_a = threading.Barrier(2, timeout=30), threading.Barrier(2, timeout=30)
    tries = 2

    def opponent():
        with psycopg.connect(**pg_server._superuser(dbname(catalogue)), autocommit=True) as conn:
            conn.execute("SET deadlock_timeout = '60s'")
            for _ in range(tries):
                with conn.transaction():
                    conn.execute("SELECT 1 FROM harvest.frames WHERE frame_id = %s FOR UPDATE", [b])
                    holds_b.wait()
                    holds_a.wait()
                    conn.execute("SELECT 1 FROM harvest.frames WHERE frame_id = %s FOR UPDATE", [a])

    def body(tx):
        holds_b.wait()
        tx.set_frame_fields(a, note="never kept")  # locks A
        holds_a.wait()
        tx.set_frame_fields(b, note="never kept")  # B is the opponent's, and it waits for A

    other = threading.Thread(target=opponent)
    other.start()
    try:
        with pytest.raises(WriteConflict, match=rf"mission 'm1'.*changed nothing.*tried {tries} times"):
            retried(ann_store, body, attempts=tries)
    finally:
        other.join(timeout=60)
    assert not other.is_alive()
    assert all("note" not in ann_store.view().frame(f).to_doc() for f in (a, b))
