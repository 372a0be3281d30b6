"""Screenshots of the review page on real SeaDronesSee frames, recorded with the bundled model.

Records the given frames (default: a 1920x1080 video frame with a group of swimmers and a 4K frame
with boats) into a scratch workspace with ``harvest record`` (the bundled real-footage model and
its tile settings), starts ``harvest app`` on loopback in its own process group, and saves one
screenshot per frame with Debian's Chromium (never a downloaded browser).

    .venv/bin/python bench/real_screenshots.py --out docs/img
"""

from __future__ import annotations

import argparse
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IMAGES = ROOT.parent / "shared" / "realdata" / "seadronessee" / "val" / "images"
CHROMIUM = "/usr/bin/chromium"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", nargs="+", default=["13925", "15971"])
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "img")
    a = p.parse_args(argv)
    from playwright.sync_api import sync_playwright

    from harvest import children
    from harvest.store import MissionStore

    a.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="harvest-shots-") as tmp:
        frames = Path(tmp) / "frames"
        frames.mkdir()
        for stem in a.frames:
            shutil.copy(IMAGES / f"{stem}.jpg", frames)
        ws = Path(tmp) / "ws"
        children.run([sys.executable, "-m", "harvest.cli", "record", str(frames), "--mission", "real",
                      "--workspace", str(ws), "--quiet"], capture=False, check=True)
        view = MissionStore.open(ws / "missions" / "real").view()
        by_source = {Path(f.source_names[0]).stem: f.frame_id for f in view.frames()}
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        with children.started([sys.executable, "-m", "harvest.cli", "app", "--workspace", str(ws), "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT):
            url = f"http://127.0.0.1:{port}"
            for _ in range(120):
                try:
                    urllib.request.urlopen(f"{url}/_stcore/health", timeout=1)
                    break
                except OSError:
                    time.sleep(0.5)
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--headless", "--no-sandbox", "--disable-gpu"])
                page = browser.new_page(viewport={"width": 1600, "height": 1100})
                for stem in a.frames:
                    page.goto(f"{url}/review?mission=real&frame={by_source[stem]}", wait_until="domcontentloaded")
                    page.locator("canvas.hv-canvas").wait_for(state="visible", timeout=60_000)
                    page.wait_for_timeout(2500)
                    page.screenshot(path=str(a.out / f"review_{stem}.png"), full_page=True)
                    print(a.out / f"review_{stem}.png")
                browser.close()
    return 0


if __name__ == "__main__":
    from harvest.children import exit_code

    sys.exit(exit_code(main))
