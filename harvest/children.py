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

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

GRACE_S = 10.0
"""How long a child has to end after SIGTERM before it gets SIGKILL."""

_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextmanager
def interrupts() -> Iterator[None]:
    """Within the block, SIGTERM and SIGHUP raise KeyboardInterrupt as Ctrl-C does, so ``finally``
    blocks run and children are stopped; the handlers before are back after it. Outside the main
    thread (where Python allows no handler) it changes nothing."""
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
