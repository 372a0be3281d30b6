"""An installed wheel runs without the source tree: taxonomy, demo model, the review queue with the bundled
model's prior, and app come with it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
                            "-q", "-w", str(tmp / "dist")], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    (wheel,) = (tmp / "dist").glob("uav_harvest-*.whl")
    inst = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                           str(tmp / "site"), str(wheel)], capture_output=True, text=True)
    assert inst.returncode == 0, inst.stderr
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("YOLO_CONFIG_DIR", "HARVEST_WORKSPACE")}
    env.update(PYTHONPATH=str(tmp / "site"), HOME=str(elsewhere), XDG_CACHE_HOME=str(elsewhere / "cache"))
    return tmp / "site", elsewhere, env


def run(installed, *args):
    site, elsewhere, env = installed
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=elsewhere, env=env)


def test_the_installed_package_is_the_wheel_not_the_source_tree(installed):
    out = run(installed, "-c", "import harvest, harvest.classes as c, harvest.model.demo as d; "
                               "print(harvest.__file__); print(c.DEFAULT_CLASSES_FILE); print(d.DEMO_WEIGHTS)")
    assert out.returncode == 0, out.stderr
    site = str(installed[0])
    lines = out.stdout.split()
    assert all(line.startswith(site) for line in lines), lines
    assert Path(lines[2]).is_file() and (Path(site) / "harvest" / "_app" / "main.py").is_file()


def test_classes_and_the_merge_demo_run_from_another_folder(installed):
    out = run(installed, "-m", "harvest.cli", "classes")
    assert out.returncode == 0, out.stderr
    assert "swimmer" in out.stdout and "protected" in out.stdout
    out = run(installed, "-m", "harvest.cli", "demo", "--merge-scene")
    assert out.returncode == 0, out.stderr
    assert (installed[1] / "datasets" / "demo" / "merge_demo.png").is_file()


def test_the_bundled_model_records_from_the_wheel(installed, tmp_path):
    from tests.helpers import write_frames

    write_frames(tmp_path / "frames", 2)
    out = run(installed, "-m", "harvest.cli", "record", str(tmp_path / "frames"), "--workspace",
              str(tmp_path / "ws"), "--mission", "flight", "--quiet")
    assert out.returncode == 0, out.stderr
    assert "2 frames recorded" in out.stdout
    assert (installed[1] / "cache" / "harvest" / "yolo").is_dir()  # Ultralytics settings outside the package
    # the mission's review queue comes from the installed package too, in the bundled model's prior
    out = run(installed, "-m", "harvest.cli", "queue", "--mission", "flight", "--workspace", str(tmp_path / "ws"), "--json")
    assert out.returncode == 0, out.stderr
    items = json.loads(out.stdout)
    assert len(items) == 2 and all(i["reason"].startswith("learned order (prior of harvest-sds.pt) · ") for i in items)
