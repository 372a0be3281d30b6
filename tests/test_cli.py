"""The `harvest` command as a user runs it: a real subprocess, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from harvest.demo import DEMO_LAYOUT

ROOT = Path(__file__).resolve().parent.parent


def harvest(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd or ROOT
    )


def test_help_lists_the_subcommands_that_exist():
    import re

    out = harvest("--help")
    assert out.returncode == 0
    listed = set(re.findall(r"^ {4}(\w+) {2,}", out.stdout, flags=re.M))  # the subcommand table's rows
    assert {"demo", "merge", "record", "ingest", "missions", "export", "train", "evaluate", "app", "classes",
            "telemetry"} <= listed
    assert harvest().returncode == 2  # no command: help and a usage exit code


def test_demo_writes_a_png_with_red_raw_and_green_merged_boxes(tmp_path):
    target = tmp_path / "demo.png"
    out = harvest("demo", "--merge-scene", "--out", target)
    assert out.returncode == 0, out.stderr
    assert str(target) in out.stdout
    raw = sum(row[-1] for row in DEMO_LAYOUT)
    assert f"{raw} raw -> {len(DEMO_LAYOUT)} merged boxes" in out.stdout  # one box per object
    img = np.asarray(Image.open(target).convert("RGB")).reshape(-1, 3).astype(int)
    red = ((img[:, 0] > 200) & (img[:, 1] < 70) & (img[:, 2] < 70)).sum()
    green = ((img[:, 1] > 200) & (img[:, 0] < 70) & (img[:, 2] < 100)).sum()
    assert red > 500 and green > 500


def test_demo_rejects_a_threshold_outside_the_unit_interval(tmp_path):
    out = harvest("demo", "--merge-scene", "--out", tmp_path / "x.png", "--merge-threshold", "1.5")
    assert out.returncode == 2 and "must be in (0, 1]" in out.stderr


def test_merge_command_merges_files_and_reports_bad_ones_without_stopping(tmp_path):
    preds = tmp_path / "preds"
    preds.mkdir()
    # three boxes on one boat (one a ship), one swimmer inside the boat's box, one buoy elsewhere
    (preds / "frame1.txt").write_text(
        "0 0.300 0.300 0.200 0.100 0.61\n"
        "1 0.301 0.300 0.198 0.101 0.42\n"
        "0 0.300 0.301 0.200 0.099 0.15\n"
        "3 0.380 0.280 0.020 0.020 0.33\n"
        "2 0.800 0.800 0.020 0.020 0.50\n"
    )
    (preds / "frame2.txt").write_text("0 0.5 0.5 0.1 0.1 0.9\n0 1.7 0.5 0.1 0.1 0.9\n")
    (preds / "frame3.txt").write_text("0 0.5 0.5 0.1 0.1\n")  # no confidence column
    out_dir = tmp_path / "merged"
    out = harvest("merge", preds, "--out", out_dir, "--quiet")
    assert out.returncode == 0, out.stderr
    assert "frame2.txt: line 2: coordinates 1.7" in out.stderr
    assert "frame3.txt: no confidence column" in out.stderr
    assert "merged 1 file(s): 5 raw -> 3 merged boxes (2 skipped)" in out.stdout
    lines = (out_dir / "frame1.txt").read_text().splitlines()
    assert sorted(line.split()[0] for line in lines) == ["0", "2", "3"]  # the swimmer survives
    assert not (out_dir / "frame2.txt").exists()
    strict = harvest("merge", preds, "--out", tmp_path / "strict", "--quiet", "--strict")
    assert strict.returncode == 2
    nothing = harvest("merge", preds / "frame3.txt", "--out", tmp_path / "none", "--quiet")
    assert nothing.returncode == 2


def test_classes_json_lists_the_taxonomy():
    out = harvest("classes", "--json")
    assert out.returncode == 0
    data = json.loads(out.stdout)
    assert [c["name"] for c in data if c["protected"]] == ["swimmer", "drowning_person"]


def test_a_broken_classes_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "classes.yaml"
    bad.write_text("classes: 3\n")
    out = harvest("--classes", bad, "classes")
    assert out.returncode == 2
    assert "classes.yaml: expected a non-empty 'classes:' list" in out.stderr


def test_demo_merge_scene_writes_into_the_workspace_it_is_given(tmp_path):
    out = harvest("demo", "--merge-scene", "--workspace", tmp_path / "ws", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "ws" / "demo" / "merge_demo.png").is_file()
    assert not (tmp_path / "datasets").exists()
