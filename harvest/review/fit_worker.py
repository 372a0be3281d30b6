"""Work done aside, in a process of its own at the lowest CPU priority: the learned order's background
fits (harvest.review.order.fit_order_in_child).

Why a process: an app server refits its missions' order while it serves (harvest.review.order,
``refit="background"``), and the trees of a fit are CPU work for seconds (1.4 s at 3,000 reviewed
frames on these cores). In a thread they competed with the pages' own work, for the cores and for
the interpreter's lock. 8 reviewer processes on 2 cores, each refitting, took the next queue entry's
p95 from 40 ms to 150-350 ms for the rest of the run (bench/catalog.py, 100,000 frames). A thread of
lower priority made it worse: it held the interpreter's lock while it waited for a core. A child at
``nice 19`` takes only what the serving processes leave: when the machine is busy the order waits a
little longer (a few reviews behind ranks the queue almost alike), and when it is idle it fits at once.

The rows are made in the server (they come from its views and their memos); only the arrays go to
the child, and the fitted model comes back (pickled by multiprocessing's Connection between this process
and its own child; nothing else reads those pipes). One child a server, started at the first call. It ends with its server: at the
server's exit, when its pipe closes, or when it finds its parent gone. Where it cannot answer (it died,
it cannot start), :func:`call` says so (ChildGone) and the caller does the work itself.
"""

from __future__ import annotations

import atexit
import os
import pickle
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection

NICE = 19
_LOCK = threading.Lock()  # one call at a time through the child
_child: subprocess.Popen | None = None
_pipes: tuple[Connection, ...] = ()  # to the child, from it (multiprocessing's framing of pickles)
_registered = False  # its stop at this process's exit
_closing = False  # this process is exiting


class ChildGone(Exception):
    """The child cannot answer: it died, it cannot start, or this process is exiting (``closing``)."""

    def __init__(self, why: str, closing: bool = False):
        super().__init__(why)
        self.closing = closing


def call(module: str, function: str, *args):
    """``module.function(*args)`` in the low-priority child, its answer returned (its exception raised
    here). ChildGone when the child cannot answer; the caller then does the work itself. A function named
    by its module, so that this module serves any caller and imports none of them."""
    with _LOCK:
        try:
            if _closing:  # no child is started after this process's exit began
                raise EOFError("exiting")
            to_child, from_child = _running()
            to_child.send((module, function, args))
            ok, value = from_child.recv()
        except (OSError, EOFError, ValueError, RuntimeError, pickle.UnpicklingError) as exc:
            if _closing:  # the pipes closed under it at the process's exit
                raise ChildGone("this process is exiting", closing=True) from None
            _stop()
            raise ChildGone(f"the low-priority child is gone ({exc})") from None
    if not ok:
        raise value
    return value


def _running() -> tuple[Connection, Connection]:
    """The child's two ends (to it, from it), the child started if it is not running."""
    global _child, _pipes, _registered
    if _child is None or _child.poll() is not None:
        _stop()
        if not _registered:  # RuntimeError at the interpreter's shutdown: no child is started then
            atexit.register(_close)
            _registered = True
        its_stdin, to_child = os.pipe()
        from_child, its_stdout = os.pipe()
        try:  # in this process's group, so that a stop of the group stops it too; it lowers its own priority
            _child = subprocess.Popen([sys.executable, "-m", "harvest.review.fit_worker", str(os.getpid())],
                                      stdin=its_stdin, stdout=its_stdout)
        except OSError:
            os.close(to_child)
            os.close(from_child)
            raise
        finally:
            os.close(its_stdin)
            os.close(its_stdout)
        _pipes = (Connection(to_child, readable=False), Connection(from_child, writable=False))
    return _pipes


def _close() -> None:
    """At this process's exit: the child ends with it."""
    global _closing
    _closing = True
    _stop()


def _stop() -> None:
    """End the child (this process's exit, or a child found broken): its stdin closed, it returns."""
    global _child, _pipes
    child, pipes, _child, _pipes = _child, _pipes, None, ()
    for end in pipes:
        end.close()
    if child is None:
        return
    try:
        child.wait(timeout=2)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()


def _watch_parent(parent: int) -> None:
    """End this child when its parent is gone (a SIGKILL leaves no pipe to close in time)."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(0)


def main(argv: list[str]) -> int:
    """The child: run what comes on stdin, answer on stdout, until stdin closes."""
    import importlib
    import signal

    os.nice(NICE)  # first: its imports too take only what the server leaves
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C at the server's terminal is the server's to handle
    threading.Thread(target=_watch_parent, args=(int(argv[0]),), daemon=True).start()
    from_parent = Connection(os.dup(0), writable=False)
    to_parent = Connection(os.dup(1), readable=False)
    os.dup2(2, 1)  # whatever the work prints goes to stderr, never into the answers
    while True:
        try:
            module, function, args = from_parent.recv()
        except EOFError:
            return 0
        try:
            answer = (True, getattr(importlib.import_module(module), function)(*args))
        except Exception as exc:  # a bug's own exception, raised again in the server
            answer = (False, exc)
        to_parent.send(answer)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
