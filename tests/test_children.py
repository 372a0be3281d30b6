"""A SIGTERM to a process that started harvest children leaves none running: bench/loop_real.py
(``make loop``) stopped while its ``harvest train`` child trains on real SeaDronesSee frames, and a
child of a child."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def processes_naming(text: str) -> dict[int, str]:
    """pid -> command line of every process here whose command line holds ``text``."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next(line for line in (entry / "status").read_text().splitlines() if line.startswith("State:"))
        except (OSError, StopIteration):
            continue
        if text in cmdline and "Z" not in state.split()[1]:  # a zombie has ended
            found[int(entry.name)] = cmdline
    return found


def wait_for(condition, seconds: float, what: str):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"no {what} within {seconds} s")


def kill_left(marker: str) -> None:
    """What a failing test left (processes this test started, found by their scratch path)."""
    for pid in processes_naming(marker):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.slow
def test_sigterm_to_make_loop_stops_its_harvest_train_child(realdata, tmp_path):
    work = tmp_path / "loop-work"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, str(ROOT / "bench" / "loop_real.py"), "--epochs", "30", "--seeds", "0",
                             "--limit-frames", "4", "--workdir", str(work), "--out", str(tmp_path / "out.json")],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        trainer = wait_for(lambda: {p: c for p, c in processes_naming(str(work)).items() if " train " in c}, 150,
                           "harvest train child")
        assert proc.poll() is None
        os.kill(proc.pid, signal.SIGTERM)  # the parent only, as `kill PID` or a service manager would
        out, err = proc.communicate(timeout=60)
        assert processes_naming(str(work)) == {}, f"left running: {processes_naming(str(work))} (was {trainer})"
        assert proc.returncode == 130 and "interrupted" in err, out + err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        kill_left(str(work))


def test_a_child_of_a_child_is_stopped_with_it(tmp_path):
    """children.run under children.exit_code: SIGTERM to the parent stops its child's own child too
    (the whole process group), and the parent exits 130."""
    marker = str(tmp_path / "grandchild")
    grandchild = [sys.executable, "-c", "import time; time.sleep(300)", marker]
    child = [sys.executable, "-c", f"import subprocess; subprocess.run({grandchild!r})"]
    script = tmp_path / "parent.py"
    script.write_text("import sys\nfrom harvest import children\n\n"
                      f"sys.exit(children.exit_code(lambda: children.run({child!r}, grace=2).returncode))\n")
    proc = subprocess.Popen([sys.executable, str(script)], cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_for(lambda: processes_naming(marker), 30, "grandchild")
        os.kill(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 130 and "interrupted" in err, out + err
        assert processes_naming(marker) == {}
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        kill_left(marker)


STUCK = """import sys, threading, time
from harvest import children

def stop_that_waits_on_a_thread_that_never_answers():
    threading.Event().wait()

def main():
    try:  # the signal may come as soon as "working" is out
        print("working", flush=True)
        time.sleep(300)
    except KeyboardInterrupt:
        print("stopping", flush=True)
        if sys.argv[1] == "hangs":
            stop_that_waits_on_a_thread_that_never_answers()
        time.sleep(0.2)
        raise

sys.exit(children.exit_code(main))
"""


def run_stopped(tmp_path, how: str, stop_s: float) -> tuple[subprocess.Popen, str, str, float]:
    """The script above, sent SIGTERM once it works; its exit, output and seconds from SIGTERM to its end."""
    script = tmp_path / "stuck.py"
    script.write_text(STUCK)
    proc = subprocess.Popen([sys.executable, str(script), how], cwd=ROOT, text=True, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT), "HARVEST_STOP_S": str(stop_s)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert proc.stdout.readline() == "working\n"
        t0 = time.monotonic()
        os.kill(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        return proc, out, err, time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_a_stop_that_hangs_ends_with_130_after_the_stop_time_and_says_where_it_hung(tmp_path):
    proc, out, err, took = run_stopped(tmp_path, "hangs", 2)
    assert proc.returncode == 130, out + err
    assert "stopping" in out  # printed before the hang, kept
    assert "harvest: still stopping 2 s after the interrupt; ending now" in err, err
    assert "stop_that_waits_on_a_thread_that_never_answers" in err, err  # the stack that hung, named
    assert 2 <= took < 20, took


def test_a_stop_that_ends_in_time_is_not_cut_short_nor_said_to_hang(tmp_path):
    proc, out, err, took = run_stopped(tmp_path, "ends", 5)
    assert proc.returncode == 130 and "interrupted" in err, out + err
    assert "still stopping" not in err and took < 5, (err, took)
