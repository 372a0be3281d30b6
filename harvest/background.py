"""Small thread helpers that let disk and decoding work overlap the model's inference.

On board, the detector runs in native code that releases the GIL; reading, hashing and decoding the
next frames (two at a time), and writing the last frames' originals and crops, can happen meanwhile. Both helpers keep order and hand errors back to the caller instead of losing them.
"""

from __future__ import annotations

import errno
import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeVar

from harvest.atomic import atomic_write_bytes

T = TypeVar("T")
R = TypeVar("R")
_DONE = object()
WAKE_S = 0.5
"""How often the writer looks at its queue without being woken. Ctrl-C or SIGTERM (a KeyboardInterrupt,
harvest.children) can land inside ``Queue.put`` after the item is queued and before the writer is
notified; the writer then slept, the recorder's ``close()`` waited for it, and ``harvest record --live``
hung after SIGTERM instead of exiting 130 (tests/test_live.py's SIGTERM test, once, under load)."""


def prefetch(items: Iterable[T], fn: Callable[[T], R], depth: int = 16, workers: int = 1,
             stop_items: Callable[[], None] | None = None) -> Iterator[R]:
    """``fn(item)`` for each item, in order, computed up to ``depth`` items ahead by ``workers``
    threads; the items are drawn in a background thread too. ``stop_items``: called when the
    consumer stops before the items end (Ctrl-C), so that a thread waiting in ``items`` for one that
    may never come (a live link gone quiet) returns, and is not waited for forever.

    Why more than one worker: on a fast model (OpenVINO --half at imgsz 320 runs a full-HD frame in
    4-5 ms here) decoding the JPEG (about 7 ms) is the bottleneck, and a second decoder keeps up. In
    one process, recording 60 SeaDronesSee frames with two workers and with one, in turn (``bench/
    record.py --sizes --formats pt openvino-half --no-tiled --decode-workers 2 1``): OpenVINO --half
    106 against 92 frames/s at 320 and 41 against 34 at 640; PyTorch, slower, 47 against 51 at 320
    and 12.8 against 12.7 at 640.
    """
    q: queue.Queue = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()
    pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="harvest-decode")

    def work() -> None:
        try:
            for item in items:
                if stop.is_set():
                    return
                q.put((True, pool.submit(fn, item)))
        except BaseException as exc:  # handed to the consumer, raised there
            q.put((False, exc))
        finally:
            q.put((True, _DONE))

    thread = threading.Thread(target=work, name="harvest-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            ok, value = q.get()
            if not ok:
                raise value
            if value is _DONE:
                return
            yield value.result()
    finally:
        stop.set()
        if stop_items is not None and thread.is_alive():
            stop_items()
        while thread.is_alive():  # unblock a producer waiting on a full queue
            try:
                q.get_nowait()
            except queue.Empty:
                thread.join(timeout=0.05)
        pool.shutdown(wait=True, cancel_futures=True)


class WriteError(OSError):
    """A file or a commit of the writer could not be written (a full disk, most often); the message
    names the file, and says what to do about it."""

    def __init__(self, message: str, errno: int | None = None, filename: str | None = None):
        super().__init__(message)
        self.errno, self.filename = errno, filename

    def __str__(self) -> str:  # the message as given (OSError's own would print "[Errno 28] None: ...")
        return str(self.args[0])

    @classmethod
    def of(cls, exc: OSError, path: Path | str | None = None) -> WriteError:
        """An OS error of writing as one line, naming the file the error names (harvest's own writes
        name the file they meant: atomic.naming), else ``path``."""
        name = exc.filename if exc.filename is not None else path
        where = f"{name}: cannot write" if name is not None else "cannot write"
        failed = cls(f"{where} ({exc.strerror or exc})", exc.errno, None if name is None else str(name))
        failed.__cause__ = exc
        return failed

    def advice(self) -> str:
        """What the user does next: a full disk wants room, anything else wants its cause fixed."""
        if self.errno in (errno.ENOSPC, errno.EDQUOT):
            return "make room, then run the same command again"
        return "fix that, then run the same command again"


class BackgroundWriter:
    """Writes files atomically (no fsync: the caller syncs once before committing) in a thread,
    and runs jobs queued between them in order, so a log commit follows the files it names.

    After the first failure nothing more runs: a commit queued behind a file that could not be
    written would name a file that is not there. Every later call raises that failure again."""

    def __init__(self, depth: int = 256):
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._failed: BaseException | None = None  # a WriteError, or a bug's own exception, unchanged
        self._thread = threading.Thread(target=self._work, name="harvest-writer", daemon=True)
        self._thread.start()

    def write(self, path: Path, data: bytes | Callable[[], bytes]) -> None:
        """Queue ``data`` (or a function that makes it, run in the thread) for ``path``."""
        self._raise()
        self._q.put((path, data))

    def call(self, job: Callable[[], object]) -> None:
        """Queue a job to run after every file queued before it (the log commit that names them)."""
        self._raise()
        self._q.put((None, job))

    def flush(self) -> None:
        """Wait until every queued file is written; raise the first error, if any."""
        self._q.join()
        self._raise()

    def close(self) -> None:
        self._q.join()
        self._q.put(None)
        self._thread.join()
        self._raise()

    def _raise(self) -> None:
        if self._failed is not None:
            raise self._failed

    def _work(self) -> None:
        while True:
            try:  # a timeout, so that an item whose put lost its wake-up is still taken: see WAKE_S
                job = self._q.get(timeout=WAKE_S)
            except queue.Empty:
                continue
            try:
                if job is None:
                    return
                if self._failed is not None:
                    continue  # drained, never run: see the class docstring
                path, data = job
                if path is None:
                    data()
                else:
                    atomic_write_bytes(path, data() if callable(data) else data, fsync=False)
            except OSError as exc:  # a commit's files name themselves (harvest.atomic)
                self._failed = WriteError.of(exc, path)
            except BaseException as exc:  # a bug, not the disk: handed back as it is
                self._failed = exc
            finally:
                self._q.task_done()
