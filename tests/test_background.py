"""The recorder's thread helpers: prefetch (order, errors and an early stop, with two workers) and the
background writer (a failed file stops every job behind it, so no commit names a missing file)."""

from __future__ import annotations

import threading
import time

import pytest

from harvest.background import BackgroundWriter, WriteError, prefetch


def test_results_come_in_input_order_though_two_workers_finish_out_of_order():
    def slow_first(k: int) -> int:
        time.sleep(0.02 if k % 2 == 0 else 0.0)  # even items finish after the odd ones behind them
        return k * k

    assert list(prefetch(range(20), slow_first, depth=4, workers=2)) == [k * k for k in range(20)]


def test_two_workers_run_at_once():
    running, peak, lock = [0], [0], threading.Lock()

    def work(k: int) -> int:
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.02)
        with lock:
            running[0] -= 1
        return k

    assert list(prefetch(range(8), work, depth=4, workers=2)) == list(range(8))
    assert peak[0] == 2


def test_an_error_in_the_work_or_in_the_items_reaches_the_consumer_after_the_results_before_it():
    def work(k: int) -> int:
        if k == 3:
            raise ValueError("frame 3 is broken")
        return k

    got = []
    with pytest.raises(ValueError, match="frame 3"):
        for v in prefetch(range(6), work, workers=2):
            got.append(v)
    assert got == [0, 1, 2]

    def items():
        yield from range(3)
        raise OSError("the camera went away")

    got = []
    with pytest.raises(OSError, match="camera"):
        for v in prefetch(items(), lambda k: k, workers=2):
            got.append(v)
    assert got == [0, 1, 2]


def test_stopping_early_stops_drawing_items():
    drawn = []

    def items():
        for k in range(10_000):
            drawn.append(k)
            yield k

    gen = prefetch(items(), lambda k: k, depth=4, workers=2)
    assert [next(gen) for _ in range(3)] == [0, 1, 2]
    gen.close()
    time.sleep(0.05)
    settled = len(drawn)
    time.sleep(0.05)
    assert len(drawn) == settled < 20  # bounded by the depth, and no more drawn after the close


def test_closing_while_both_workers_are_busy_waits_for_them_and_returns():
    """Ctrl-C in the recorder closes the prefetch while frames are being decoded: the close must
    neither hang nor leave a worker running behind it."""
    started, finished = threading.Event(), []

    def slow(k: int) -> int:
        started.set()
        time.sleep(0.1)
        finished.append(k)
        return k

    gen = prefetch(range(100), slow, depth=4, workers=2)
    assert next(gen) == 0
    t0 = time.perf_counter()
    gen.close()
    assert time.perf_counter() - t0 < 2.0
    settled = len(finished)
    time.sleep(0.3)
    assert len(finished) == settled <= 8  # the in-flight ones finished, nothing new started
    assert not [t for t in threading.enumerate() if t.name.startswith("harvest-decode")]


def test_after_a_failed_write_no_later_job_runs_and_every_call_names_the_file(tmp_path):
    (tmp_path / "not-a-folder").write_text("a file where a folder should be")
    writer = BackgroundWriter()
    committed, gate = [], threading.Event()
    writer.call(gate.wait)  # everything below is queued before anything runs
    writer.write(tmp_path / "first.jpg", b"ok")
    writer.call(lambda: committed.append("first"))
    writer.write(tmp_path / "not-a-folder" / "second.jpg", b"lost")  # fails: its folder is a file
    writer.write(tmp_path / "third.jpg", b"after")
    writer.call(lambda: committed.append("second and third"))  # would name second.jpg: must not run
    gate.set()
    with pytest.raises(WriteError, match=r"not-a-folder/second\.jpg: cannot write") as first:
        writer.flush()
    assert committed == ["first"] and (tmp_path / "first.jpg").read_bytes() == b"ok"
    assert not (tmp_path / "third.jpg").exists()
    for again in (lambda: writer.write(tmp_path / "fourth.jpg", b"x"), lambda: writer.call(lambda: None),
                  writer.close):
        with pytest.raises(WriteError, match="second.jpg") as err:
            again()
        assert err.value.errno == first.value.errno
    assert not (tmp_path / "fourth.jpg").exists() and committed == ["first"]


def test_an_item_whose_put_lost_its_wake_up_is_written_and_close_returns(tmp_path):
    """What a KeyboardInterrupt (Ctrl-C, or SIGTERM through harvest.children) leaves when it lands in
    ``Queue.put`` between queueing the item and notifying the writer: the item queued and counted, the
    writer asleep. The writer still takes it, and close() returns instead of waiting forever."""
    writer = BackgroundWriter()
    time.sleep(0.05)  # the writer is waiting for its first item
    q = writer._q
    with q.mutex:  # Queue.put up to its notify, not the notify
        q._put((tmp_path / "late.bin", b"late"))
        q.unfinished_tasks += 1
    closing = threading.Thread(target=writer.close, daemon=True)
    closing.start()
    closing.join(timeout=10)
    assert not closing.is_alive(), "close() waited for a writer that was never woken"
    assert (tmp_path / "late.bin").read_bytes() == b"late"
