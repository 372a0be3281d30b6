"""The screenshot of the review page with the learned order's reason (docs/img/review_order.png): 22 real
SeaDronesSee frames recorded with models/harvest-sds.pt at imgsz 320, 20 of them reviewed, the app on
loopback, Chromium through Playwright. Run: .venv/bin/python bench/order_screenshot.py"""
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from harvest import review  # noqa: E402
from harvest.accounts import LOCAL  # noqa: E402
from harvest.children import stop_group  # noqa: E402
from harvest.classes import load_taxonomy  # noqa: E402
from harvest.onboard.options import RecordOptions  # noqa: E402
from harvest.onboard.run import RecordRun, record  # noqa: E402
from harvest.resources import REAL_WEIGHTS  # noqa: E402

TAX = load_taxonomy()
base = Path(tempfile.mkdtemp(prefix="harvest-order-shot-"))
src = base / "frames"
src.mkdir(parents=True)
names = sorted((ROOT.parent / "shared/realdata/seadronessee/val/images").glob("*.jpg"))
for p in names[:3] + names[10::8]:
    shutil.copy(p, src)
store, _ = record(RecordRun(source=str(src), mission_root=base / "ws/missions/flight", model=REAL_WEIGHTS),
                  RecordOptions(imgsz=320, tile=0), TAX)
rows = store.view().digest_rows()
for k, r in enumerate(rows[:20]):
    dets = review.open_boxes(store.view(), r["frame_id"])
    low = [d.det_id for d in dets if d.score < 0.3]
    if low:
        review.apply(store, review.delete, low, user=LOCAL)
    for j in range(k % 3):
        review.apply(store, review.add_box, r["frame_id"], [20 + 50 * j, 20, 60 + 50 * j, 60], 0, TAX, user=LOCAL)
    review.apply(store, review.accept_frame, r["frame_id"], user=LOCAL)
with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
proc = subprocess.Popen([sys.executable, "-m", "harvest.cli", "app", "--workspace", str(base / "ws"),
                         "--port", str(port)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
url = f"http://127.0.0.1:{port}"
try:
    for _ in range(200):
        try:
            with urllib.request.urlopen(f"{url}/_stcore/health", timeout=2) as r:
                if r.status == 200:
                    break
        except OSError:
            time.sleep(0.3)
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path="/usr/bin/chromium", args=["--headless", "--no-sandbox", "--disable-gpu"])
        page = b.new_page(viewport={"width": 1400, "height": 900})
        page.goto(f"{url}/review?mission=flight", wait_until="domcontentloaded")
        page.locator("canvas.hv-canvas").wait_for(state="visible", timeout=90_000)
        page.get_by_text("expected", exact=False).first.wait_for(timeout=60_000)
        time.sleep(3)
        page.screenshot(path=str(ROOT / "docs/img/review_order.png"))
        print(page.get_by_text("expected", exact=False).first.inner_text())
        b.close()
finally:
    stop_group(proc, 10)
    shutil.rmtree(base, ignore_errors=True)
