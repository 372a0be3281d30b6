"""harvest export: a YOLO dataset from reviewed frames, checked by Ultralytics' own loader; the tests that
read or review a mission run on both backends of the store (the ``backend`` fixture: the folder, and the
same mission in the catalogue)."""

from __future__ import annotations

import errno
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from harvest import review
from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.dataset.export import ExportError, ExportOptions, export_dataset
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, write_frames

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
SDS = dict(names=["swimmer", "boat", "jetski", "life_saving_appliances", "buoy"],
           class_map={"jetski": "boat", "life_saving_appliances": "buoy"})


@pytest.fixture
def recorded(tmp_path):
    write_frames(tmp_path / "frames", 6)
    store = MissionStore.create(tmp_path / "ws" / "missions" / "m1")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "frames")))
    return store


@pytest.fixture
def mission(recorded, backend):
    """The recorded mission on the backend under test."""
    return backend(recorded)


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_only_reviewed_frames_by_default_and_pseudo_labels_on_request(mission, tmp_path):
    recorded = mission
    frames = [f.frame_id for f in recorded.view().frames()]
    for fid in frames[:2]:
        review.apply(recorded, review.accept_frame, fid, user=LOCAL)
    lone = next(d for d in recorded.view().detections(frames[0], kind="merged") if len(d.members) == 1)
    review.apply(recorded, review.delete, lone.det_id, user=LOCAL)
    s = export_dataset([recorded], tmp_path / "e1", TAX)
    assert sum(s.images.values()) == 2 and s.boxes == 3 and s.pseudo == 0  # the rejected box is out
    manifest = json.loads((tmp_path / "e1" / "manifest.json").read_text())
    assert {f["frame_id"] for f in manifest["files"]} == set(frames[:2])
    assert all(not f["pseudo_labels"] for f in manifest["files"])
    s2 = export_dataset([recorded], tmp_path / "e2", TAX, ExportOptions(include_unreviewed=True))
    assert sum(s2.images.values()) == 6 and s2.pseudo == 4
    data = __import__("yaml").safe_load((tmp_path / "e2" / "data.yaml").read_text())
    assert data["path"] == str((tmp_path / "e2").absolute()) and data["names"] == dict(enumerate(TAX.names))
    assert not list((tmp_path / "e2").rglob("*.cache"))


def test_same_input_gives_byte_identical_output_and_force_is_needed_to_replace(recorded, tmp_path):
    # folder only: the same folder twice (a catalogue's export is compared with its folder's, file for
    # file, in tests/test_catalogue_team.py)
    opts = ExportOptions(include_unreviewed=True)
    export_dataset([recorded], tmp_path / "a", TAX, opts)
    with pytest.raises(ExportError, match="--force"):
        export_dataset([recorded], tmp_path / "a", TAX, opts)
    first = tree(tmp_path / "a")
    export_dataset([recorded], tmp_path / "a", TAX, ExportOptions(include_unreviewed=True, force=True))
    assert tree(tmp_path / "a") == first


def test_a_write_error_mid_export_leaves_the_old_export_intact_and_no_half_folder(recorded, tmp_path, monkeypatch):
    # folder only: about the export's own files on disk, whichever store they come from
    import harvest.dataset.export as ex

    opts = ExportOptions(include_unreviewed=True, force=True)
    export_dataset([recorded], tmp_path / "e", TAX, opts)
    before = tree(tmp_path / "e")
    calls = {"n": 0}
    real = ex.atomic_write_bytes

    def full_disk(path, data, **kw):
        calls["n"] += 1
        if calls["n"] == 4:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, data, **kw)

    monkeypatch.setattr(ex, "atomic_write_bytes", full_disk)
    with pytest.raises(OSError, match="No space left"):
        export_dataset([recorded], tmp_path / "e", TAX, opts)
    assert tree(tmp_path / "e") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e", "frames", "ws"]  # no temp folder left


def test_empty_selection_and_unknown_classes_are_clear_errors(mission, tmp_path):
    recorded = mission
    with pytest.raises(ExportError, match="none is reviewed"):
        export_dataset([recorded], tmp_path / "x", TAX)
    fid = recorded.view().frames()[0].frame_id
    review.apply(recorded, review.accept_frame, fid, user=LOCAL)
    with recorded.transaction() as tx:  # a class that the taxonomy does not know (an old log, say)
        det = tx.detections(fid, kind="merged")[0]
        tx.apply_change(review.Change("test", (fid,), put=(replace(det, class_name="jetski"),),
                                      event={"event_id": "t", "action": "test", "frame_ids": [fid]}))
    with pytest.raises(ExportError, match="classes not in the taxonomy.*jetski"):
        export_dataset([recorded], tmp_path / "x", TAX)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ExportError, match="no missions"):
        export_dataset([], tmp_path / "x", TAX)


def test_near_identical_consecutive_frames_stay_on_one_side(sds_store, backend, tmp_path):
    """SeaDronesSee's 101 consecutive video frames must not straddle train and val."""
    sds_store = backend(sds_store)  # the shared mission, read only (a catalogue's copy syncs in 0.6 s)
    export_dataset([sds_store], tmp_path / "sds", TAX, ExportOptions(val=0.3))
    manifest = json.loads((tmp_path / "sds" / "manifest.json").read_text())
    view = sds_store.view()
    split_of = {f["frame_id"]: f["split"] for f in manifest["files"]}
    ordered = [(int(Path(f.source_names[0]).stem), split_of[f.frame_id]) for f in view.frames()]
    ordered.sort()
    video = [s for n, s in ordered if 13925 <= n <= 14100]  # one continuous DJI video
    changes = sum(a != b for a, b in zip(video, video[1:], strict=False))
    assert len(video) > 50 and changes <= 2, changes
    assert {"train", "val"} <= set(split_of.values())


def test_ultralytics_own_dataset_check_and_dataloader_accept_the_export(sds_store, tmp_path):
    # folder only: Ultralytics' loader (seconds) judges the files, which are the same from a catalogue
    # (tests/test_catalogue_team.py compares them)
    from harvest.onboard.detect import import_ultralytics

    import_ultralytics()
    from ultralytics.cfg import get_cfg
    from ultralytics.data import build_yolo_dataset
    from ultralytics.data.utils import check_det_dataset

    export_dataset([sds_store], tmp_path / "sds", TAX)
    data = check_det_dataset(str(tmp_path / "sds" / "data.yaml"))
    assert data["nc"] == len(TAX) and data["names"] == dict(enumerate(TAX.names))
    cfg = get_cfg(overrides={"imgsz": 160, "cache": False, "rect": False})
    total_labels = 0
    for split in ("train", "val"):
        ds = build_yolo_dataset(cfg, data[split], batch=4, data=data, mode="val", stride=32)
        labels = ds.get_labels()
        assert len(labels) == len(list((tmp_path / "sds" / "images" / split).iterdir()))
        total_labels += sum(len(lb["cls"]) for lb in labels)
        assert ds[0]["img"].shape[0] == 3
    assert total_labels == 956  # zero corrupt or missing labels


def test_export_cli(recorded, tmp_path):
    # folder only: `harvest export --workspace URL` of a catalogue mission is tests/test_catalogue_team.py's
    out = subprocess.run([sys.executable, "-m", "harvest.cli", "export", "--mission", "m1", "--workspace",
                          str(tmp_path / "ws"), "--include-unreviewed", "--quiet"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "ws" / "exports" / "m1" / "data.yaml").is_file()
    again = subprocess.run([sys.executable, "-m", "harvest.cli", "export", "--mission", "m1", "--workspace",
                            str(tmp_path / "ws"), "--include-unreviewed", "--quiet"],
                           capture_output=True, text=True, cwd=ROOT)
    assert again.returncode == 2 and "--force" in again.stderr


def test_train_and_evaluate_refuse_a_weights_file_that_is_not_a_model(recorded, tmp_path):
    # folder only: about the weights file, refused before any mission is read
    export_dataset([recorded], tmp_path / "e", TAX, ExportOptions(include_unreviewed=True))
    fake = tmp_path / "broken.pt"
    fake.write_bytes(b"PK\x03\x04 this is not a checkpoint")
    cli = [sys.executable, "-m", "harvest.cli"]
    out = subprocess.run([*cli, "train", tmp_path / "e", "--model", fake, "--epochs", "1", "--quiet",
                          "--out-dir", tmp_path / "models"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and f"{fake}: not a YOLO model" in out.stderr
    assert not (tmp_path / "models").exists()
    out = subprocess.run([*cli, "evaluate", "--model", fake, "--mission", "m1", "--workspace", tmp_path / "ws",
                          "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and f"{fake}: not a YOLO model" in out.stderr
    out = subprocess.run([*cli, "train", tmp_path / "nowhere", "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and "no data.yaml" in out.stderr


def test_a_one_frame_export_still_has_a_train_split_the_trainer_can_read(mission, tmp_path):
    recorded = mission
    fid = recorded.view().frames()[0].frame_id
    review.apply(recorded, review.accept_frame, fid, user=LOCAL)
    s = export_dataset([recorded], tmp_path / "one", TAX)
    assert s.images == {"train": 1}
    data = __import__("yaml").safe_load((tmp_path / "one" / "data.yaml").read_text())
    assert (tmp_path / "one" / data["train"]).is_dir() and (tmp_path / "one" / data["val"]).is_dir()


def test_a_frame_in_several_missions_is_exported_once_and_differing_labels_are_listed(realdata, tmp_path, backend):
    """The same six real frames ingested into two missions (one reviewer moved a box in the second) and
    recorded unreviewed into a third: each frame is exported once, never in two splits, from the first
    mission listed, and a reviewed copy beats pseudo-labels whatever the order."""
    from harvest.dataset.ingest import ingest

    src = tmp_path / "src"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    sds = realdata / "seadronessee" / "val"
    for label in sorted((sds / "labels").glob("*.txt"))[:6]:
        (src / "labels" / label.name).write_bytes(label.read_bytes())
        (src / "images" / f"{label.stem}.jpg").write_bytes((sds / "images" / f"{label.stem}.jpg").read_bytes())
    ws = tmp_path / "ws" / "missions"
    for name in ("first", "second"):
        ingest(src, ws / name, TAX, **SDS)
    second = MissionStore.open(ws / "second")
    moved = second.view().detections(kind="human")[0]
    review.apply(second, review.move, moved.det_id, [v + 5 for v in moved.box], user=LOCAL)
    unreviewed = MissionStore.create(ws / "unreviewed")
    Recorder(unreviewed, ClusterDetector(), TAX).run(iter_source(str(src / "images")))
    stores = {n: backend(MissionStore.open(ws / n)) for n in ("first", "second", "unreviewed")}  # one catalogue

    summary = export_dataset([stores["first"], stores["second"]], tmp_path / "a", TAX)
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert sum(summary.images.values()) == 6 and (summary.duplicates, summary.conflicts) == (6, 1)
    assert len({f["frame_id"] for f in manifest["files"]}) == 6 == len(manifest["files"])
    assert {f["mission"] for f in manifest["files"]} == {"first"}
    differ = [d for d in manifest["duplicates"] if d["labels_differ"]]
    assert differ == [{"frame_id": moved.frame_id, "kept": "first", "left_out": "second", "labels_differ": True}]
    assert "6 frames also in another mission exported once" in summary.line()

    swapped = export_dataset([stores["second"], stores["first"]], tmp_path / "b", TAX)
    files = json.loads((tmp_path / "b" / "manifest.json").read_text())["files"]
    assert {f["mission"] for f in files} == {"second"} and swapped.conflicts == 1
    assert moved.det_id in {d for f in files for d in f["detections"]}  # the second reviewer's box

    options = ExportOptions(include_unreviewed=True)
    mixed = export_dataset([stores["unreviewed"], stores["first"]], tmp_path / "c", TAX, options)
    files = json.loads((tmp_path / "c" / "manifest.json").read_text())["files"]
    assert {f["mission"] for f in files} == {"first"} and mixed.pseudo == 0  # people's labels, not guesses
    assert export_dataset([stores["first"]], tmp_path / "d", TAX).duplicates == 0
    assert "duplicates" not in json.loads((tmp_path / "d" / "manifest.json").read_text())


def test_the_split_follows_the_frames_not_the_mission_name(realdata, tmp_path, backend):
    """Sixteen real frames from across SeaDronesSee (several videos and still flights: many groups),
    ingested with their labels under two mission names, and recorded (unreviewed, pseudo-labels)
    under two more: all four split frame for frame the same way, with both splits present, since a
    group's key is its first frame's sha256 and no longer holds the mission's name."""
    from harvest.dataset.ingest import ingest

    src = tmp_path / "src"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    sds = realdata / "seadronessee" / "val"
    for label in sorted((sds / "labels").glob("*.txt"))[::10]:
        (src / "labels" / label.name).write_bytes(label.read_bytes())
        (src / "images" / f"{label.stem}.jpg").write_bytes((sds / "images" / f"{label.stem}.jpg").read_bytes())
    ws = tmp_path / "ws" / "missions"
    for name in ("alpha", "bravo"):
        ingest(src, ws / name, TAX, **SDS)
    for name in ("charlie", "delta"):
        Recorder(MissionStore.create(ws / name), ClusterDetector(), TAX).run(iter_source(str(src / "images")))

    def split_of(mission: str, options: ExportOptions) -> dict[str, str]:
        export_dataset([backend(MissionStore.open(ws / mission))], tmp_path / f"export-{mission}", TAX, options)
        files = json.loads((tmp_path / f"export-{mission}" / "manifest.json").read_text())["files"]
        return {f["frame_id"]: f["split"] for f in files}

    labelled = ExportOptions(val=0.5)
    alpha, bravo = split_of("alpha", labelled), split_of("bravo", labelled)
    assert len(alpha) == 16 and set(alpha.values()) == {"train", "val"}
    assert alpha == bravo
    pseudo = ExportOptions(val=0.5, include_unreviewed=True)
    charlie, delta = split_of("charlie", pseudo), split_of("delta", pseudo)
    assert len(charlie) == 16 and set(charlie.values()) == {"train", "val"}
    assert charlie == delta == alpha  # recorded or ingested, the same frames in the same order
