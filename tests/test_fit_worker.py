"""The learned order's background fit grown in a child at the lowest priority (harvest.review.order's
fit_order_in_child through harvest.review.fit_worker): the same model as a fit here, a child that ends with
its parent (an exit, a SIGKILL), and a child gone meanwhile answered by a fit here."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from harvest.review import fit_worker
from harvest.review.order import ACTIONS, FEATURES, fit_order, fit_order_in_child

ROOT = Path(__file__).resolve().parent.parent


def rows(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, len(FEATURES)))
    y = rng.poisson(np.exp(0.5 * x[:, :1]), size=(n, len(ACTIONS))).astype(np.float64)
    return x, y


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_the_child_grows_the_model_a_fit_here_grows_at_the_lowest_priority():
    x, y = rows()
    before = fit_order(x, y)  # a token of this process's: the child's own count would start again at 1
    there = fit_order_in_child(x, y)
    child = fit_worker._child
    assert child is not None and child.poll() is None
    assert os.getpriority(os.PRIO_PROCESS, child.pid) == fit_worker.NICE
    here = fit_order(x, y)
    probe = rows(50, seed=1)[0]
    assert np.allclose(there.predict(probe), here.predict(probe))
    assert before.token < there.token < here.token and there.reviewed == here.reviewed == len(x)


def test_a_child_gone_meanwhile_is_answered_by_a_fit_here_and_the_next_fit_starts_another():
    x, y = rows()
    fit_order_in_child(x, y)
    first = fit_worker._child
    first.kill()
    first.wait()
    model = fit_order_in_child(x, y)  # the fit here
    assert np.allclose(model.predict(x[:5]), fit_order(x, y).predict(x[:5]))
    fit_order_in_child(x, y)
    assert fit_worker._child is not None and fit_worker._child.pid != first.pid and fit_worker._child.poll() is None


PARENT = """import sys, time
import numpy as np
from harvest.review import fit_worker
from harvest.review.order import ACTIONS, FEATURES, fit_order_in_child
rng = np.random.default_rng(0)
x = rng.normal(size=(100, len(FEATURES)))
fit_order_in_child(x, rng.poisson(1.0, size=(100, len(ACTIONS))).astype(float))
print(fit_worker._child.pid, flush=True)
if sys.argv[1] == "waits":
    time.sleep(300)
"""


def test_the_child_ends_with_its_parent_whether_it_exits_or_is_killed(tmp_path):
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    for how in ("exits", "waits"):
        parent = subprocess.Popen([sys.executable, str(script), how], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                                  env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True)
        try:
            child = int(parent.stdout.readline())
            assert alive(child)
            if how == "waits":
                os.kill(parent.pid, signal.SIGKILL)  # no exit handler runs: the child finds its parent gone
            parent.wait(timeout=60)
            deadline = time.monotonic() + 10
            while alive(child) and time.monotonic() < deadline:
                time.sleep(0.1)
            assert not alive(child), how
        finally:
            if parent.poll() is None:
                parent.kill()
                parent.wait()
            with contextlib.suppress(ProcessLookupError):
                os.killpg(parent.pid, signal.SIGKILL)  # whatever a failure left in its group
