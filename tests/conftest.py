"""Shared test setup: Ultralytics offline before anything imports it; real data from ../shared."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from harvest.onboard.detect import configure_offline

ROOT = Path(__file__).resolve().parent.parent
REALDATA = ROOT.parent / "shared" / "realdata"

configure_offline(ROOT / ".yolo")

settings.register_profile(
    "ci", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
settings.register_profile("dev", max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci" if os.environ.get("CI") else "dev")


@pytest.fixture(scope="session")
def realdata() -> Path:
    if not REALDATA.is_dir():
        pytest.skip(f"real data not found at {REALDATA}")
    return REALDATA


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory) -> Path:
    """A real YOLO (yolov8n.yaml) trained here for 2 epochs on 24 procedural frames (~10 s on CPU)."""
    from harvest.classes import load_taxonomy
    from harvest.model.train import train_yolo
    from harvest.synth import write_yolo_dataset

    root = tmp_path_factory.mktemp("tiny_model")
    data = write_yolo_dataset(root / "data", load_taxonomy().names, n_train=24, n_val=8, width=160, height=120)
    return train_yolo(data, root / "tiny.pt", epochs=2, imgsz=160, batch=8).weights


@pytest.fixture(scope="session")
def demo_model() -> Path:
    from harvest.model.demo import DEMO_WEIGHTS

    assert DEMO_WEIGHTS.is_file(), "models/harvest-demo.pt is part of the repository (make model rebuilds it)"
    return DEMO_WEIGHTS


@pytest.fixture(scope="session")
def sds_store(realdata, tmp_path_factory):
    """The shared SeaDronesSee ingested once with its labels (160 frames, 956 boxes). Read it only:
    a test that changes a mission ingests its own."""
    from harvest.classes import load_taxonomy
    from harvest.dataset.ingest import ingest
    from harvest.store import MissionStore

    root = tmp_path_factory.mktemp("sds") / "ws" / "missions" / "sds"
    ingest(realdata / "seadronessee" / "val", root, load_taxonomy(),
           names=["swimmer", "boat", "jetski", "life_saving_appliances", "buoy"],
           class_map={"jetski": "boat", "life_saving_appliances": "buoy"})
    return MissionStore.open(root)


@pytest.fixture(scope="session")
def pg_server():
    """A real PostgreSQL server for the session (tests/pg.py), stopped at the end even when tests fail;
    skipped, saying what to install, where there is none."""
    pytest.importorskip("psycopg", reason="the catalogue needs psycopg 3: pip install -e '.[pg]'")
    from tests.pg import INSTALL_HINT, PgServer, find_bin

    bin_dir = find_bin()
    if bin_dir is None:
        pytest.skip(INSTALL_HINT)
    server = PgServer(bin_dir).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def catalogue(pg_server, monkeypatch, request):
    """A fresh database for one test, with an empty schema ``harvest`` owned by the application role
    (no superuser); its URL has no password: clients find it in the server's .pgpass (PGPASSFILE)."""
    import re

    monkeypatch.setenv("PGPASSFILE", str(pg_server.pgpass))
    for name in ("PGPASSWORD", "PGSERVICE", "PGSERVICEFILE", "PGHOST", "PGPORT", "PGUSER", "PGDATABASE"):
        monkeypatch.delenv(name, raising=False)
    name = "t_" + re.sub(r"[^a-z0-9]+", "_", request.node.name.lower())[:40] + "_" + os.urandom(3).hex()
    return pg_server.database(name)


@pytest.fixture(params=["folder", "catalogue"])
def backend(request, tmp_path):
    """The store's backend a test runs on, once each: ``backend(store)`` takes the mission folder the
    test built and gives the store to test: that folder (``folder``), or the same mission synced into a
    fresh database of the test server and opened by ``open_mission(url, name)`` (``catalogue``; skipped
    where there is no PostgreSQL). ``backend.reopen(store)`` is the mission opened anew, as another
    process would; ``backend.opener(store)``, the Python that opens it in another process."""
    from tests.pg import CatalogueBackend, FolderBackend

    if request.param == "folder":
        yield FolderBackend()
        return
    chosen = CatalogueBackend(request.getfixturevalue("catalogue"), tmp_path / "catalogue-files")
    try:
        yield chosen
    finally:
        chosen.close()


CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]


@pytest.fixture(scope="session")
def chromium():
    """One Debian Chromium, driven by Playwright, for every browser test of the session (a launch costs
    seconds on a loaded machine); closed, with its driver, at the end. A test opens pages in contexts of
    its own (own cookies and storage) with ``new_page``. Skipped where Chromium is not installed."""
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (make test installs it with apt-get)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture
def new_page(chromium):
    """``new_page(**context_options)``: a page in a fresh context of the shared Chromium (a browser of
    its own as far as the app can tell: no cookie or storage of another test); closed after the test."""
    contexts = []

    def open_page(**options):
        context = chromium.new_context(**options)
        contexts.append(context)
        return context.new_page()

    yield open_page
    for context in contexts:
        context.close()


@pytest.fixture(scope="session")
def app_server(tmp_path_factory):
    """One `harvest app` without accounts (loopback only) for the browser tests that need no server
    option of their own: ``(workspace, url)``. Each test records its missions under names of its own;
    the server (its process group) is stopped at the end of the session."""
    from tests.test_app_browser import serve

    ws = tmp_path_factory.mktemp("app") / "ws"
    (ws / "missions").mkdir(parents=True)
    with serve(ws) as url:
        yield ws, url
