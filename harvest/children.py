"""Child processes that end with the process that started them.

A SIGTERM (a service manager's stop, ``kill``, ``timeout``) ends a Python process at once by default:
no ``finally`` runs, and a child it started (``harvest train`` under ``make loop``) goes on training
with no parent. Every harvest entry point that may have a child runs inside :func:`interrupts`, which
turns SIGTERM and SIGHUP (a closed terminal) into the KeyboardInterrupt that Ctrl-C raises, and
starts children through :func:`run` or :func:`started`: each child leads a process group of its own,
so that when its parent is interrupted (or fails) the whole group is stopped, SIGTERM first and
SIGKILL after a grace period, grandchildren included. A harvest child treats that SIGTERM as Ctrl-C
and keeps what it had done. Children of libraries (Ultralytics' ``subprocess.run`` of an exporter)
are stopped by ``subprocess.run`` itself once the interrupt is an exception. Only SIGKILL of the
parent, which nothing can catch, still leaves a child behind.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

GRACE_S = 10.0
"""How long a child has to end after SIGTERM before it gets SIGKILL."""

STOP_S = float(os.environ.get("HARVEST_STOP_S") or 30.0)
"""How long an interrupted command has to stop (its children GRACE_S, its last commit) before it ends
at once with 130, saying so and where each of its threads was. A stop that hangs (a thread waiting on
one that will never answer) would otherwise keep a recorder running after a service manager's stop
until SIGKILL, with no word of why; this way it ends, and says where it hung. Every commit made before
is kept: each write is atomic. ``HARVEST_STOP_S`` changes it (the tests' short one)."""

_SIGNALS = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)
_stopping = threading.Event()


def _interrupt(signum, frame) -> None:
    _watch_the_stop()
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _watch_the_stop() -> None:
    """From the first interrupt on, the process has STOP_S to end. A Python thread ends it with 130 and
    the threads' stacks; faulthandler's own thread, which needs no interpreter, ends it 5 s later (with 1)
    if even that cannot run: a hang in the interpreter's own exit."""
    if _stopping.is_set():
        return
    _stopping.set()
    threading.Thread(target=_end_after, args=(STOP_S,), name="harvest-stop-watch", daemon=True).start()
    faulthandler.dump_traceback_later(STOP_S + 5.0, exit=True)


def _end_after(seconds: float) -> None:
    time.sleep(seconds)
    try:
        sys.stderr.write(f"harvest: still stopping {seconds:.0f} s after the interrupt; ending now (every commit "
                         "made is kept). Where each thread was:\n")
        sys.stderr.flush()
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stdout.flush()
    finally:
        os._exit(130)


@contextmanager
def interrupts() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise KeyboardInterrupt as Ctrl-C does, so ``finally``
    blocks run and children are stopped; the handlers before are back after it. From the first of
    them (Ctrl-C too) the process has STOP_S to end. Outside the main thread (where Python allows no
    handler) it changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {sig: signal.signal(sig, _interrupt) for sig in _SIGNALS}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def exit_code(main: Callable[[], int]) -> int:
    """A script's ``main()`` under :func:`interrupts`: Ctrl-C, SIGTERM or SIGHUP end it with 130 and
    'interrupted' on stderr, once its ``finally`` blocks have stopped its children."""
    import sys

    try:
        with interrupts():
            return main()
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def run(cmd: Sequence[str], *, cwd=None, capture: bool = True, env=None, check: bool = False,
        grace: float = GRACE_S) -> subprocess.CompletedProcess:
    """``subprocess.run`` for a child that must not outlive this process: it leads its own process
    group, and if the wait ends in an exception (Ctrl-C, SIGTERM under :func:`interrupts`, an error)
    the group is stopped before the exception goes on. ``capture``: text stdout and stderr."""
    pipe = subprocess.PIPE if capture else None
    with started(cmd, cwd=cwd, env=env, stdout=pipe, stderr=pipe, text=True, grace=grace) as proc:
        out, err = proc.communicate()
    done = subprocess.CompletedProcess(list(cmd), proc.returncode, out, err)
    if check:
        done.check_returncode()
    return done


@contextmanager
def started(cmd: Sequence[str], *, grace: float = GRACE_S, **popen) -> Iterator[subprocess.Popen]:
    """A child (a server, a long job) running while the block runs, leading its own process group;
    the group is stopped when the block ends, however it ends."""
    proc = subprocess.Popen(list(cmd), start_new_session=True, **popen)
    try:
        yield proc
    finally:
        stop_group(proc, grace)


def stop_group(proc: subprocess.Popen, grace: float = GRACE_S) -> None:
    """Stop a child started in its own session and everything it started: SIGTERM to its group, then
    SIGKILL to what is left after ``grace`` seconds (at once on a second Ctrl-C). The child is reaped."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):  # nothing is left in the group
            break
        try:
            if _group_ended(proc, grace):
                break
        except KeyboardInterrupt:  # impatience: no more grace
            continue
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _group_ended(proc: subprocess.Popen, seconds: float) -> bool:
    """Whether the child and every process of its group end within ``seconds``."""
    end = time.monotonic() + seconds
    while True:
        if proc.poll() is not None:
            try:
                os.killpg(proc.pid, 0)
            except (ProcessLookupError, PermissionError):
                return True
        if time.monotonic() > end:
            return False
        time.sleep(0.05)
