"""A full disk, for real: a 16 MB tmpfs and 160 real SeaDronesSee frames (28 MB).

* record (the drone's SD card): stops with an error that names the file, exit 2, no traceback; every
  commit made is kept and complete; no file is left that no commit names; once there is room, the
  same command goes on where it stopped.
* ingest (which commits once, at the end): the same error and exit code, nothing committed, its files
  removed, and the rerun imports everything.

The same paths without root (no tmpfs): the writer's file, its commit and its note failing with ENOSPC
after so many writes, and a bug in the writer, which is no disk error and must not be told as one."""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from harvest import background
from harvest.classes import load_taxonomy
from harvest.onboard import recorder as record
from harvest.onboard.recorder import Recorder, RecordOptions, iter_source
from harvest.onboard.sources import RecordError
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, write_frames

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def small_disk(tmp_path):
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("a small tmpfs needs root to mount")
    mnt = tmp_path / "sd"
    mnt.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mnt)], capture_output=True,
                             text=True)
    if mounted.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=True)


def _harvest(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args), "--quiet"], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)


def _record(images: Path, ws: Path, demo_model: Path) -> subprocess.CompletedProcess:
    return _harvest("record", images, "--mission", "m", "--workspace", ws, "--model", demo_model, "--imgsz", 320)


def _complete(store: MissionStore) -> int:
    """Frames in the log, after checking that each has its original and crops and nothing else is there."""
    view = store.view()
    named = {f.original for f in view.frames()} | {d.crop for d in view.detections() if d.crop}
    on_disk = {str(p.relative_to(store.root)) for sub in ("originals", "crops") for p in (store.root / sub).glob("*")}
    assert named <= on_disk, "the log names files that are not there"
    assert on_disk <= named, f"files no commit names: {sorted(on_disk - named)[:3]}"
    return len(view.frames())


def test_a_full_disk_stops_recording_cleanly_and_the_rerun_goes_on(realdata, demo_model, small_disk):
    images = realdata / "seadronessee" / "val" / "images"
    ws = small_disk / "ws"
    full = _record(images, ws, demo_model)
    assert full.returncode == 2, full.stdout + full.stderr
    assert "Traceback" not in full.stderr
    assert "recording stopped:" in full.stderr and "No space left on device" in full.stderr
    assert str(ws / "missions" / "m") in full.stderr  # the file it could not write
    store = MissionStore.open(ws / "missions" / "m")
    kept = _complete(store)
    assert 0 < kept < 160  # the commits made before the disk filled
    subprocess.run(["mount", "-o", "remount,size=96m", str(small_disk)], check=True)
    again = _record(images, ws, demo_model)
    assert again.returncode == 0, again.stdout + again.stderr
    assert f"{160 - kept} frames recorded ({kept} already in the mission)" in again.stdout
    assert _complete(MissionStore.open(ws / "missions" / "m")) == 160


def test_a_full_disk_stops_an_ingest_with_nothing_half_done(realdata, small_disk):
    def ingest():
        return _harvest("ingest", realdata / "seadronessee" / "val", "--mission", "m", "--workspace", ws,
                        "--names", "swimmer,boat,jetski,life_saving_appliances,buoy",
                        "--class-map", "jetski=boat,life_saving_appliances=buoy")

    ws = small_disk / "ws"
    full = ingest()
    assert full.returncode == 2 and "Traceback" not in full.stderr, full.stderr
    assert "ingest stopped:" in full.stderr and "No space left on device" in full.stderr
    assert str(ws / "missions" / "m") in full.stderr
    assert _complete(MissionStore.open(ws / "missions" / "m")) == 0
    subprocess.run(["mount", "-o", "remount,size=96m", str(small_disk)], check=True)
    again = ingest()
    assert again.returncode == 0, again.stdout + again.stderr
    assert "160 frames imported" in again.stdout
    assert _complete(MissionStore.open(ws / "missions" / "m")) == 160


ON_BOARD = RecordOptions(crops="onboard")  # the crops are writes too: a full disk may stop either


def _full_after(n_ok: int, real):
    """``real`` (a write function) that succeeds ``n_ok`` times, then fails as a full disk does."""
    calls = [0]

    def write(*args, **kwargs):
        calls[0] += 1
        if calls[0] > n_ok:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as os.write raises it: no file named
        return real(*args, **kwargs)
    return write


@pytest.mark.parametrize("what", ["file", "note", "commit"])
def test_a_write_that_fails_stops_the_run_with_its_file_named_and_every_commit_complete(what, tmp_path,
                                                                                        monkeypatch):
    write_frames(tmp_path / "frames", 200)
    store = MissionStore.create(tmp_path / "m")
    recorder = Recorder(store, ClusterDetector(), load_taxonomy(), ON_BOARD)
    if what == "file":  # an original or a crop, in the writer thread
        monkeypatch.setattr(background, "atomic_write_bytes", _full_after(300, background.atomic_write_bytes))
    elif what == "note":  # the note of files about to be written (before them, in the writer thread)
        from harvest.store import intents

        monkeypatch.setattr(intents, "open", _full_after(100, open), raising=False)
    else:  # the log itself, at the second commit
        monkeypatch.setattr(record.Recorder, "_commit", _full_after(1, record.Recorder._commit))
    with pytest.raises(RecordError, match=r"recording stopped: .*cannot write \(No space left on device\)\. "
                                          r"The frames committed before it are kept; make room") as stopped:
        recorder.run(iter_source(str(tmp_path / "frames")))
    if what == "file":
        assert str(store.root / "originals") in str(stopped.value) or str(store.root / "crops") in str(stopped.value)
    monkeypatch.undo()
    kept = _complete(MissionStore.open(tmp_path / "m"))
    assert 0 < kept < 200
    again = Recorder(MissionStore.open(tmp_path / "m"), ClusterDetector(), load_taxonomy(), ON_BOARD).run(
        iter_source(str(tmp_path / "frames")))
    assert (again.frames, again.already) == (200 - kept, kept)
    assert _complete(MissionStore.open(tmp_path / "m")) == 200


def test_a_bug_in_the_writer_is_no_disk_error(tmp_path, monkeypatch):
    write_frames(tmp_path / "frames", 5)
    store = MissionStore.create(tmp_path / "m")

    def broken_crop(*args):
        raise ValueError("a crop cut wrong")

    monkeypatch.setattr(record, "crop_jpeg", broken_crop)
    with pytest.raises(ValueError, match="a crop cut wrong"):
        Recorder(store, ClusterDetector(), load_taxonomy(), ON_BOARD).run(iter_source(str(tmp_path / "frames")))
    assert not MissionStore.open(tmp_path / "m").view().frames()  # nothing committed behind the failure
    monkeypatch.undo()  # the bug fixed: the next run removes what the broken one left, and records all
    again = Recorder(MissionStore.open(tmp_path / "m"), ClusterDetector(), load_taxonomy(), ON_BOARD).run(
        iter_source(str(tmp_path / "frames")))
    assert again.frames == 5 and _complete(MissionStore.open(tmp_path / "m")) == 5
