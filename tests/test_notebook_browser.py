"""The review widget in a real JupyterLab, in Debian's Chromium: the example notebook runs, the
bbox widget and the gallery render, and the notebook's correction is in the store. A screenshot
goes to tests/artifacts/notebook_<front end>.png. Both front ends: JupyterLab and Notebook 7."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from harvest.store import MissionStore
from tests.helpers import stop_process_group

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def jupyter(tmp_path_factory):
    """One Jupyter server for both front ends (JupyterLab's: Notebook 7, which needs JupyterLab, serves its
    pages from it as an extension), stopped with its kernels at the end of the module: ``(its root folder,
    its url, the workspace its kernels write)``. A start costs seconds on a loaded machine."""
    pytest.importorskip("jupyterlab")
    root = tmp_path_factory.mktemp("jupyter")
    port = free_port()
    env = {**os.environ, "HARVEST_WORKSPACE": str(root / "ws"), "JUPYTER_CONFIG_DIR": str(root / "cfg"),
           "JUPYTER_DATA_DIR": str(root / "data"), "JUPYTER_RUNTIME_DIR": str(root / "rt")}
    lab = subprocess.Popen(
        [sys.executable, "-m", "jupyterlab", "--no-browser", "--allow-root", f"--port={port}",
         "--ServerApp.ip=127.0.0.1", "--ServerApp.token=", "--ServerApp.password=", f"--ServerApp.root_dir={root}",
         "--LabApp.news_url=", "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, cwd=root, start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/api/status", timeout=2)
                break
            except OSError:
                time.sleep(0.2)
        yield root, f"http://127.0.0.1:{port}", root / "ws"
    finally:
        stop_process_group(lab)


@pytest.mark.parametrize(("module", "path"), [("jupyterlab", "lab/tree"), ("notebook", "notebooks")],
                         ids=["JupyterLab", "Notebook"])
def test_review_notebook_in_a_real_front_end(jupyter, new_page, module, path):
    pytest.importorskip(module)
    root, url, ws = jupyter
    shutil.rmtree(ws, ignore_errors=True)  # what the other front end's run wrote: this run starts from nothing
    (root / module).mkdir()
    shutil.copy(ROOT / "notebooks" / "review.ipynb", root / module / "review.ipynb")
    page = new_page(viewport={"width": 1400, "height": 1100})  # a page of the shared Chromium (conftest.chromium)
    page.goto(f"{url}/{path}/{module}/review.ipynb")
    page.wait_for_selector(".jp-Notebook", timeout=90_000)
    page.wait_for_selector(".jp-Notebook-ExecutionIndicator, .jp-KernelStatus", timeout=90_000)
    page.wait_for_timeout(3000)
    page.get_by_role("menuitem", name="Run").click()
    page.get_by_text("Run All Cells", exact=True).click()
    # the bbox widget's class buttons, and the gallery's buttons, rendered by the front end
    page.get_by_text("drowning_person", exact=False).first.wait_for(timeout=180_000)
    page.get_by_role("button", name="relabel ticked").wait_for(timeout=180_000)
    # the last cell writes the evaluation report: then every cell has run (JupyterLab renders only
    # the cells in view, so the page itself cannot tell)
    report = ws / "evaluations" / "notebook-demo" / "report.md"
    deadline = time.monotonic() + 240
    while not report.is_file() and time.monotonic() < deadline:
        time.sleep(0.2)
    (ROOT / "tests" / "artifacts").mkdir(exist_ok=True)
    page.wait_for_timeout(1000)
    page.screenshot(path=str(ROOT / "tests" / "artifacts" / f"notebook_{module}.png"))
    assert report.is_file(), "the notebook did not run to its last cell"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        log = ws / "missions" / "notebook-demo" / "log.json"
        if log.is_file():
            view = MissionStore.open(log.parent).view()
            if any(e["action"] == "relabel" for e in view.events()):
                break
        time.sleep(0.2)
    view = MissionStore.open(ws / "missions" / "notebook-demo").view()
    relabel = next(e for e in view.events() if e["action"] == "relabel")
    (det_id,) = relabel["after"]
    assert view.detection(det_id).class_name == "drowning_person"
