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


SDS_NAMES = "swimmer,boat,jetski,life_saving_appliances,buoy"


def _summary_lines(stdout: str) -> list[str]:
    """The summary's skip lines, in the order printed."""
    return [line.strip() for line in stdout.splitlines() if line.startswith("  skip: ") or line.startswith("  and ")]


def test_ingest_names_each_skipped_input_with_its_reason(realdata, tmp_path):
    """A labelled folder of a real SeaDronesSee frame, a link to /etc/passwd and a frame whose label
    file holds `nan`: the summary says why each of the two was skipped, not only "2 skipped"."""
    import shutil

    sds = realdata / "seadronessee" / "val"
    good, other = sorted((sds / "labels").glob("*.txt"))[:2]
    src = tmp_path / "flight"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    shutil.copy(sds / "images" / f"{good.stem}.jpg", src / "images")
    shutil.copy(good, src / "labels")
    shutil.copy(sds / "images" / f"{other.stem}.jpg", src / "images")
    (src / "labels" / other.name).write_text("nan\n")
    (src / "images" / "passwd.jpg").symlink_to("/etc/passwd")
    ws = tmp_path / "ws"
    out = harvest("ingest", src, "--mission", "m", "--workspace", ws, "--quiet", "--names", SDS_NAMES)
    assert out.returncode == 0, out.stderr
    assert "1 frames imported" in out.stdout and "2 skipped" in out.stdout
    assert sorted(_summary_lines(out.stdout)) == sorted([
        f"skip: {src / 'images' / 'passwd.jpg'}: a link to /etc/passwd, outside {src}: not followed",
        f"skip: {src / 'images' / other.stem}.jpg: {src / 'labels' / other.name}: line 1: expected 'class cx cy w h "
        "[conf]' or a polygon 'class x1 y1 x2 y2 x3 y3 ... [conf]', got 1 fields",
    ])
    listed = json.loads(harvest("missions", "--json", "--workspace", ws).stdout)
    assert {s["source"] for s in listed[0]["skipped_inputs"]} == {str(src / "images" / "passwd.jpg"),
                                                                 str(src / "images" / f"{other.stem}.jpg")}


def test_ingest_names_five_skipped_inputs_and_counts_the_rest(realdata, tmp_path):
    """Seven links out of the folder beside a real frame: five reasons, then where the other two are."""
    import shutil

    sds = realdata / "seadronessee" / "val"
    label = sorted((sds / "labels").glob("*.txt"))[0]
    src = tmp_path / "flight"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    shutil.copy(sds / "images" / f"{label.stem}.jpg", src / "images")
    shutil.copy(label, src / "labels")
    links = [src / "images" / f"link{k}.jpg" for k in range(7)]
    for link in links:
        link.symlink_to("/etc/passwd")
    ws = tmp_path / "ws"
    out = harvest("ingest", src, "--mission", "m", "--workspace", ws, "--quiet", "--names", SDS_NAMES)
    assert out.returncode == 0, out.stderr
    *reasons, more = _summary_lines(out.stdout)
    expected = {f"skip: {link}: a link to /etc/passwd, outside {src}: not followed" for link in links}
    assert len(reasons) == len(set(reasons)) == 5 and set(reasons) <= expected
    assert more == f"and 2 more: harvest missions --json --workspace {ws}"
    listed = json.loads(harvest("missions", "--json", "--workspace", ws).stdout)
    assert {s["source"] for s in listed[0]["skipped_inputs"]} == {str(link) for link in links}


def test_record_names_five_skipped_inputs_and_counts_the_rest(demo_model, tmp_path):
    """Six inputs harvest record cannot use beside two good frames (the demo model, whole frames)."""
    from tests.helpers import write_frames

    src = tmp_path / "flight"
    good = write_frames(src, 2)
    data = good[0].read_bytes()
    bad = {"a-empty.jpg": "empty file", "b-notes.jpg": "not an image", "c-truncated.jpg": "truncated",
           "d-empty.jpg": "empty file", "e-notes.jpg": "not an image", "f-notes.png": "not an image"}
    for name in bad:
        path = src / name
        if "empty" in name:
            path.write_bytes(b"")
        elif "truncated" in name:
            path.write_bytes(data[: len(data) // 2])
        else:
            path.write_text("this is not a picture\n")
    ws = tmp_path / "ws"
    out = harvest("record", src, "--mission", "m", "--workspace", ws, "--quiet", "--model", demo_model,
                  "--imgsz", "160", "--tile", "0")
    assert out.returncode == 0, out.stderr
    assert "2 frames recorded" in out.stdout and "6 skipped" in out.stdout
    *reasons, more = _summary_lines(out.stdout)
    assert len(reasons) == 5 and more == f"and 1 more: harvest missions --json --workspace {ws}"
    named = {}
    for line in reasons:
        path, reason = line.removeprefix("skip: ").split(": ", 1)
        named[Path(path).name] = reason
    assert len(named) == 5 and set(named) <= set(bad)
    for name, reason in named.items():
        assert bad[name] in reason, (name, reason)
