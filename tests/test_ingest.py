"""harvest ingest on the real third-party data in ../shared/realdata, and on broken inputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from harvest.accounts import LOCAL
from harvest.classes import TaxonomyError, load_taxonomy
from harvest.dataset.ingest import IngestError, ingest
from harvest.media import sha256_bytes
from harvest.store import MissionStore
from tests.helpers import ClusterDetector, write_frames

SDS_NAMES = ["swimmer", "boat", "jetski", "life_saving_appliances", "buoy"]
SDS_MAP = {"jetski": "boat", "life_saving_appliances": "buoy"}
SHORE_MAP = {"human": "swimmer", "sea": "boat", "land": "-"}


@pytest.fixture(scope="module")
def taxonomy():
    return load_taxonomy()


def boxes_by_source(store: MissionStore) -> dict[str, list]:
    view = store.view()
    out = {}
    for f in view.frames():
        dets = view.detections(f.frame_id, kind="human")
        rows = [(d.class_name, *d.box) for d in dets]
        # sort on whole pixels, so sub-pixel differences between formats cannot reorder boxes
        out[Path(f.source_names[0]).stem] = sorted(rows, key=lambda r: (r[0], *np.round(r[1:])))
    return out


def test_seadronessee_yolo_and_coco_give_the_same_boxes(realdata, tmp_path, taxonomy):
    sds = realdata / "seadronessee"
    yolo = ingest(sds / "val", tmp_path / "yolo", taxonomy, names=SDS_NAMES, class_map=SDS_MAP)
    coco = ingest(sds, tmp_path / "coco", taxonomy, label_format="coco", class_map=SDS_MAP)
    label_files = sorted((sds / "val" / "labels").glob("*.txt"))
    n_labels = sum(len(p.read_text().split("\n")) - 1 for p in label_files)
    assert (yolo.frames, yolo.boxes) == (160, n_labels) == (coco.frames, coco.boxes)
    a, b = boxes_by_source(MissionStore(tmp_path / "yolo")), boxes_by_source(MissionStore(tmp_path / "coco"))
    assert a.keys() == b.keys()
    for stem in a:
        assert [r[0] for r in a[stem]] == [r[0] for r in b[stem]], stem
        np.testing.assert_allclose([r[1:] for r in a[stem]], [r[1:] for r in b[stem]], atol=0.01)
    view = MissionStore(tmp_path / "yolo").view()
    counts = view.counts()
    assert counts["reviewed"] == 160 and counts["human"] == n_labels
    assert counts["by_class"] == {"boat": 95 + 7, "buoy": 7 + 2, "swimmer": 845}
    assert all(d.status == "accepted" for d in view.detections())


def test_segmentation_polygons_ingest_as_their_bounding_boxes(realdata, tmp_path, taxonomy):
    """A Roboflow-style segmentation export: each SeaDronesSee box written as a polygon (its corners
    and edge midpoints, in a rotated order) gives the very boxes the box labels give."""
    sds = realdata / "seadronessee" / "val"
    for folder in ("boxes", "polygons"):
        (tmp_path / folder / "images").mkdir(parents=True)
        (tmp_path / folder / "labels").mkdir()
    for label in sorted((sds / "labels").glob("*.txt"))[:20]:
        image = sds / "images" / f"{label.stem}.jpg"
        for folder in ("boxes", "polygons"):
            shutil.copy(image, tmp_path / folder / "images" / image.name)
        shutil.copy(label, tmp_path / "boxes" / "labels" / label.name)
        rows = []
        for line in label.read_text().splitlines():
            cls, cx, cy, w, h = line.split()
            x1, y1, x2, y2 = (float(cx) - float(w) / 2, float(cy) - float(h) / 2,
                              float(cx) + float(w) / 2, float(cy) + float(h) / 2)
            ring = [(x2, y1), ((x1 + x2) / 2, y2), (x2, y2), (x1, y2), (x1, y1)]
            rows.append(" ".join([cls, *(f"{max(0.0, min(1.0, v)):.6f}" for p in ring for v in p)]))
        (tmp_path / "polygons" / "labels" / label.name).write_text("\n".join(rows) + "\n")
    boxes = ingest(tmp_path / "boxes", tmp_path / "m-boxes", taxonomy, names=SDS_NAMES, class_map=SDS_MAP)
    polygons = ingest(tmp_path / "polygons", tmp_path / "m-poly", taxonomy, names=SDS_NAMES, class_map=SDS_MAP)
    assert polygons.boxes == boxes.boxes > 0 and not polygons.skipped
    a, b = boxes_by_source(MissionStore(tmp_path / "m-boxes")), boxes_by_source(MissionStore(tmp_path / "m-poly"))
    assert a.keys() == b.keys()
    for stem in a:
        assert [r[0] for r in a[stem]] == [r[0] for r in b[stem]], stem
        np.testing.assert_allclose([r[1:] for r in a[stem]], [r[1:] for r in b[stem]], atol=0.01)


def test_a_coco_file_per_split_labels_each_split_from_its_own_file(realdata, tmp_path, taxonomy):
    """Roboflow's COCO layout: train/ and valid/ each hold their images and an _annotations.coco.json
    of their own. Every image is labelled from its own split's file, as the single file labels it."""
    sds = realdata / "seadronessee"
    whole = json.loads((sds / "coco" / "instances_val_subset.json").read_text())
    export = tmp_path / "roboflow"
    records = sorted(whole["images"], key=lambda r: r["file_name"])[:30]
    for k, split in enumerate(("train", "valid")):
        (export / split).mkdir(parents=True)
        mine = records[k::2]
        ids = {r["id"] for r in mine}
        for r in mine:
            shutil.copy(sds / "val" / "images" / Path(r["file_name"]).name, export / split)
        part = {**whole, "images": mine, "annotations": [a for a in whole["annotations"] if a["image_id"] in ids]}
        (export / split / "_annotations.coco.json").write_text(json.dumps(part))
    (tmp_path / "single" / "images").mkdir(parents=True)
    for r in records:
        shutil.copy(sds / "val" / "images" / Path(r["file_name"]).name, tmp_path / "single" / "images")
    (tmp_path / "single" / "coco.json").write_text(json.dumps(
        {**whole, "images": records,
         "annotations": [a for a in whole["annotations"] if a["image_id"] in {r["id"] for r in records}]}))
    split = ingest(export, tmp_path / "m-split", taxonomy, label_format="coco", class_map=SDS_MAP)
    single = ingest(tmp_path / "single", tmp_path / "m-single", taxonomy, label_format="coco", class_map=SDS_MAP)
    assert split.frames == single.frames == 30 and not split.skipped
    assert split.boxes == single.boxes > 0
    assert boxes_by_source(MissionStore(tmp_path / "m-split")) == boxes_by_source(MissionStore(tmp_path / "m-single"))


def test_coco_files_beside_their_images_label_each_image_once_and_a_name_in_two_is_refused(realdata, tmp_path,
                                                                                             taxonomy):
    """The COCO layout annotations/instances_{train,val}.json beside images/{train,val}/: no file is an
    ancestor of any image, so each image is labelled by the one file that names it. A file name both
    files have (the same name in two splits) is skipped with both files named, never guessed."""
    sds = realdata / "seadronessee"
    whole = json.loads((sds / "coco" / "instances_val_subset.json").read_text())
    records = sorted(whole["images"], key=lambda r: r["file_name"])[:10]
    (tmp_path / "ds" / "annotations").mkdir(parents=True)
    for split, mine in (("train", records[:5]), ("val", records[4:])):  # records[4] is in both
        (tmp_path / "ds" / "images" / split).mkdir(parents=True)
        for r in mine:
            shutil.copy(sds / "val" / "images" / Path(r["file_name"]).name, tmp_path / "ds" / "images" / split)
        ids = {r["id"] for r in mine}
        part = {**whole, "images": mine, "annotations": [a for a in whole["annotations"] if a["image_id"] in ids]}
        (tmp_path / "ds" / "annotations" / f"instances_{split}.json").write_text(json.dumps(part))
    summary = ingest(tmp_path / "ds", tmp_path / "m", taxonomy, label_format="coco", class_map=SDS_MAP)
    twice = Path(records[4]["file_name"]).name
    assert summary.frames == 11 - 2  # eleven files; the name in both splits, in each of its two folders, refused
    assert [reason for name, reason in summary.skipped] == [
        f"{twice}: has labels in both {tmp_path / 'ds' / 'annotations' / 'instances_train.json'} and "
        f"{tmp_path / 'ds' / 'annotations' / 'instances_val.json'}; import each split's folder on its own"] * 2


def test_label_files_saved_on_windows_read_as_the_originals(realdata, tmp_path, taxonomy):
    """A UTF-8 byte-order mark and CRLF line ends (Notepad, many Windows tools) in YOLO txt, classes.txt
    and COCO json: the same boxes as the files as published."""
    sds = realdata / "seadronessee"
    win = tmp_path / "win"
    (win / "images").mkdir(parents=True)
    (win / "labels").mkdir()
    labels = sorted((sds / "val" / "labels").glob("*.txt"))[:8]
    for label in labels:
        shutil.copy(sds / "val" / "images" / f"{label.stem}.jpg", win / "images")
        text = label.read_text().replace("\n", "\r\n")
        (win / "labels" / label.name).write_bytes(b"\xef\xbb\xbf" + text.encode())
    (win / "classes.txt").write_bytes(b"\xef\xbb\xbf" + "\r\n".join(SDS_NAMES).encode() + b"\r\n")
    yolo = ingest(win, tmp_path / "m-yolo", taxonomy, class_map=SDS_MAP)
    assert yolo.frames == 8 and not yolo.skipped and yolo.boxes == sum(len(p.read_text().splitlines()) for p in labels)
    whole = json.loads((sds / "coco" / "instances_val_subset.json").read_text())
    stems = {p.stem for p in labels}
    mine = [r for r in whole["images"] if Path(r["file_name"]).stem in stems]
    ids = {r["id"] for r in mine}
    coco = {**whole, "images": mine, "annotations": [a for a in whole["annotations"] if a["image_id"] in ids]}
    shutil.rmtree(win / "labels")
    (win / "classes.txt").unlink()
    (win / "coco.json").write_bytes(b"\xef\xbb\xbf" + json.dumps(coco).encode())
    from_coco = ingest(win, tmp_path / "m-coco", taxonomy, class_map=SDS_MAP)
    assert from_coco.label_format == "coco" and from_coco.frames == 8 and from_coco.boxes == yolo.boxes
    a, b = boxes_by_source(MissionStore(tmp_path / "m-yolo")), boxes_by_source(MissionStore(tmp_path / "m-coco"))
    for stem in a:
        np.testing.assert_allclose([r[1:] for r in a[stem]], [r[1:] for r in b[stem]], atol=0.01)


def test_unmapped_classes_are_listed_and_nothing_is_created(realdata, tmp_path, taxonomy):
    with pytest.raises(TaxonomyError) as err:
        ingest(realdata / "seadronessee" / "val", tmp_path / "m", taxonomy, names=SDS_NAMES)
    assert "'jetski'" in str(err.value) and "'life_saving_appliances'" in str(err.value)
    assert not (tmp_path / "m").exists()


def test_shore_livecams_in_all_three_formats_with_coco_names_matched_by_stem(realdata, tmp_path, taxonomy):
    shore = realdata / "shore_livecams"
    results = {fmt: ingest(shore, tmp_path / fmt, taxonomy, label_format=fmt, class_map=SHORE_MAP)
               for fmt in ("yolo", "coco", "voc")}
    for s in results.values():
        assert s.frames == 18 and s.boxes + s.dropped == 658 and not s.skipped
    assert results["coco"].stem_matches > 0
    assert any("by file stem" in n for n in results["coco"].notes)
    stores = {fmt: boxes_by_source(MissionStore(tmp_path / fmt)) for fmt in results}
    for stem in stores["voc"]:
        for other in ("yolo", "coco"):
            assert [r[0] for r in stores[other][stem]] == [r[0] for r in stores["voc"][stem]]
            np.testing.assert_allclose(
                [r[1:] for r in stores[other][stem]], [r[1:] for r in stores["voc"][stem]], atol=1.0
            )


def test_reingesting_adds_nothing(realdata, tmp_path, taxonomy):
    shore = realdata / "shore_livecams"
    ingest(shore, tmp_path / "m", taxonomy, class_map=SHORE_MAP)
    before = (tmp_path / "m" / "log.json").read_bytes()
    again = ingest(shore, tmp_path / "m", taxonomy, class_map=SHORE_MAP)
    assert (again.frames, again.already) == (0, 18)
    assert (tmp_path / "m" / "log.json").read_bytes() == before


def _labelled_folder(root: Path) -> Path:
    images = root / "images"
    paths = write_frames(images, 3)
    labels = root / "labels"
    labels.mkdir()
    (root / "data.yaml").write_text("names: [boat, swimmer]\n")
    for p in paths:
        (labels / f"{p.stem}.txt").write_text("0 0.5 0.5 0.2 0.2\n1 0.2 0.2 0.05 0.05\n")
    return root


def test_a_label_outside_the_image_is_skipped_with_its_file_named(tmp_path, taxonomy):
    src = _labelled_folder(tmp_path / "src")
    bad = src / "labels" / "frame_0001.txt"
    bad.write_text("0 0.5 1.4 0.2 0.2\n")
    summary = ingest(src, tmp_path / "m", taxonomy)
    assert summary.frames == 2 and summary.boxes == 4
    (name, reason), = summary.skipped
    assert name.endswith("frame_0001.jpg") and str(bad) in reason and "outside [0, 1]" in reason
    assert [s["source"] for s in MissionStore(tmp_path / "m").view().skipped()] == [name]
    bad.write_text("0 0.5 0.5 0.2 0.2\n")  # fixed: the next ingest takes it and forgets the skip
    fixed = ingest(src, tmp_path / "m", taxonomy)
    assert (fixed.frames, fixed.already) == (1, 2)
    assert MissionStore(tmp_path / "m").view().skipped() == []


def _recorded_mission(tmp_path: Path) -> Path:
    from harvest.onboard.recorder import Recorder, RecordOptions, iter_source

    write_frames(tmp_path / "frames", 4)
    store = MissionStore.create(tmp_path / "elsewhere" / "flight1")
    Recorder(store, ClusterDetector(), load_taxonomy(), RecordOptions(crops="onboard")).run(
        iter_source(str(tmp_path / "frames")))  # crops cut on board travel with the mission
    return store.root


def test_a_mission_folder_recorded_elsewhere_is_verified_and_merged_in(tmp_path, taxonomy):
    src = _recorded_mission(tmp_path)
    summary = ingest(src, tmp_path / "ws" / "flight1", taxonomy)
    assert (summary.kind, summary.frames, summary.boxes) == ("mission", 4, 8)
    view = MissionStore(tmp_path / "ws" / "flight1").view()
    assert len(view.detections(kind="raw")) == 16
    for f in view.frames():
        assert sha256_bytes((view.root / f.original).read_bytes()) == f.frame_id
    for d in view.detections(kind="merged"):
        assert (view.root / d.crop).is_file()
    again = ingest(src, tmp_path / "ws" / "flight1", taxonomy)
    assert (again.frames, again.already) == (0, 4)


def test_mission_folder_defects_each_skip_their_frame(tmp_path, taxonomy):
    src = _recorded_mission(tmp_path)
    frames = MissionStore.open(src).view().frames()
    (src / frames[0].original).unlink()  # a missing original
    with open(src / frames[1].original, "ab") as fh:  # an original that no longer matches its sha256
        fh.write(b"tampered")
    with MissionStore.open(src).transaction() as tx:  # a path that leaves the mission folder
        tx.set_frame_fields(frames[2].frame_id, original="../../../etc/passwd")
    summary = ingest(src, tmp_path / "ws" / "m", taxonomy)
    assert summary.frames == 1
    reasons = sorted(r for _, r in summary.skipped)
    assert len(reasons) == 3
    assert any("missing" in r for r in reasons)
    assert any("does not match its sha256" in r for r in reasons)
    assert any("leaves its folder" in r for r in reasons)
    assert not (tmp_path / "etc").exists()


def test_a_hand_broken_record_skips_its_frame_not_the_mission(tmp_path, taxonomy):
    src = _recorded_mission(tmp_path)
    manifest = json.loads((src / "log.json").read_text())
    block_file = src / manifest["segments"]["1"]["file"]
    block = json.loads(block_file.read_text())
    first = next(iter(block["detections"].values()))
    first["box"] = None  # a hand edit that breaks one detection
    block_file.write_text(json.dumps(block))
    broken = block["frames"][first["frame"]]["frame_id"]
    summary = ingest(src, tmp_path / "ws" / "m", taxonomy)
    assert summary.frames == 3 and [name for name, _ in summary.skipped] == [f"{src / 'log.json'} frame {broken}"]
    assert "malformed" in summary.skipped[0][1]


def test_a_malformed_mission_log_is_refused_and_nothing_changes(tmp_path, taxonomy):
    src = _recorded_mission(tmp_path)
    (src / "log.json").write_text('{"frames": {"1": ')
    target = tmp_path / "ws" / "m"
    ingest(_labelled_folder(tmp_path / "ok"), target, taxonomy)
    before = (target / "log.json").read_bytes()
    with pytest.raises(IngestError, match="log.json: the mission log is not valid JSON"):
        ingest(src, target, taxonomy)
    assert (target / "log.json").read_bytes() == before


def test_folders_without_labels_or_names_say_what_is_missing(tmp_path, taxonomy):
    write_frames(tmp_path / "plain", 2)
    with pytest.raises(IngestError, match="found no YOLO txt, COCO json or VOC xml"):
        ingest(tmp_path / "plain", tmp_path / "m", taxonomy)
    src = _labelled_folder(tmp_path / "src")
    (src / "data.yaml").unlink()
    with pytest.raises(IngestError, match="need class names"):
        ingest(src, tmp_path / "m", taxonomy)
    shutil.rmtree(src / "images")
    with pytest.raises(IngestError, match="no images"):
        ingest(src, tmp_path / "m", taxonomy)


def test_a_bulk_action_over_several_frames_comes_along_and_can_be_undone_in_the_copy(tmp_path, taxonomy):
    from harvest import review

    src = _recorded_mission(tmp_path)
    store = MissionStore.open(src)
    view = store.view()
    frames = [f.frame_id for f in view.frames()][:2]
    boxes = [next(d for d in view.detections(f, kind="merged")) for f in frames]
    review.apply(store, review.relabel, [b.det_id for b in boxes], taxonomy.resolve("garbage"), taxonomy, user=LOCAL)
    review.apply(store, review.delete, boxes[0].det_id, user=LOCAL)
    target = tmp_path / "ws" / "copy"
    ingest(src, target, taxonomy)
    copy = MissionStore.open(target)
    assert [e["action"] for e in copy.view().events()] == ["relabel", "delete"]
    ingest(src, target, taxonomy)  # again: nothing doubles
    assert len(copy.view().events()) == 2
    review.apply(copy, review.undo, user=LOCAL)  # the delete
    review.apply(copy, review.undo, user=LOCAL)  # the bulk relabel, across both frames
    after = copy.view()
    assert [after.detection(b.det_id).class_name for b in boxes] == [b.class_name for b in boxes]


def test_a_nan_or_infinite_number_in_a_label_is_refused_naming_its_field(realdata, tmp_path, taxonomy):
    """Real Shore Livecams labels with one number made NaN or infinite, in each format: that frame is
    skipped with the field named (not 'class must be a non-negative integer'), the others come in."""
    shore = tmp_path / "shore"
    shutil.copytree(realdata / "shore_livecams", shore)
    labels = shore / "shore_livecams" / "labels"
    yolo = sorted((labels / "test").glob("*.txt"))[0]
    rows = yolo.read_text().splitlines()
    fields = rows[1].split()
    rows[1] = " ".join([fields[0], "nan", fields[2], "inf", *fields[4:]])
    yolo.write_text("\n".join(rows) + "\n")
    coco = json.loads((labels / "test.json").read_text())
    coco["annotations"][0]["bbox"][2] = float("inf")
    (labels / "test.json").write_text(json.dumps(coco))  # Python writes Infinity, and reads it back
    voc = sorted((labels / "test_voc").rglob("*.xml"))[0]
    text = voc.read_text()
    start = text.index("<xmin>") + len("<xmin>")
    voc.write_text(text[:start] + "NaN" + text[text.index("</xmin>", start):])
    expected = {"yolo": [f"{yolo}: line 2: not a finite number: cx 'nan', w 'inf'"],
                "coco": [f"annotation {coco['annotations'][0]['id']} bbox: width inf is not a finite number"],
                "voc": [f"{voc}: object 0 (", ") bndbox: xmin 'NaN' is not a finite number"]}
    for fmt, fragments in expected.items():
        summary = ingest(shore, tmp_path / fmt, taxonomy, label_format=fmt, class_map=SHORE_MAP)
        (name, reason), = summary.skipped
        assert summary.frames == 17 and "class must be" not in reason, (fmt, reason)
        assert all(f in reason for f in fragments), (fmt, reason)


def test_a_coco_bbox_holding_text_is_refused_naming_its_field(tmp_path):
    from harvest.dataset.label_formats import LabelFileError, read_coco

    path = tmp_path / "coco.json"
    path.write_text(json.dumps({"images": [{"id": 1, "file_name": "a.jpg"}], "categories": [{"id": 1, "name": "boat"}],
                                "annotations": [{"id": 7, "image_id": 1, "category_id": 1, "bbox": [1, "abc", 5, None]}]}))
    coco = read_coco(path)
    with pytest.raises(LabelFileError, match=r"annotation 7 bbox: y 'abc' is not a number; height is missing$"):
        coco.labels(coco.lookup(Path("a.jpg"))[0])


def test_links_out_of_the_folder_are_skipped_and_named_links_within_it_are_followed(realdata, tmp_path, taxonomy):
    """A labelled folder of real SeaDronesSee frames holding symbolic links: one named .jpg to
    /etc/passwd, one to a real frame elsewhere, a label file to a label elsewhere, a data.yaml elsewhere.
    None of them is read; each is named. A link to a frame inside the folder is an ordinary frame."""
    sds = realdata / "seadronessee" / "val"
    src = tmp_path / "src"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    labels = sorted((sds / "labels").glob("*.txt"))[:4]
    for label in labels[:3]:
        shutil.copy(sds / "images" / f"{label.stem}.jpg", src / "images")
        shutil.copy(label, src / "labels")
    (src / "labels" / "data.yaml").write_text("names: [swimmer, boat, jetski, life_saving_appliances, buoy]\n")
    (tmp_path / "elsewhere.yaml").write_text("names: [a, b, c, d, e]\n")
    (src / "images" / "dataset.yaml").symlink_to(tmp_path / "elsewhere.yaml")
    (src / "images" / "passwd.jpg").symlink_to("/etc/passwd")
    (src / "images" / "theirs.jpg").symlink_to(sds / "images" / f"{labels[3].stem}.jpg")
    shutil.copy(labels[3], src / "labels" / "theirs.txt")
    (src / "labels" / labels[2].name).unlink()
    (src / "labels" / labels[2].name).symlink_to(labels[2])  # a label of this folder's frame, kept elsewhere
    (src / "images" / "mine.jpg").symlink_to(f"{labels[0].stem}.jpg")  # inside: followed
    (src / "labels" / "mine.txt").symlink_to(labels[0].name)
    summary = ingest(src / "images", tmp_path / "m", taxonomy, class_map=SDS_MAP)
    assert summary.frames == 2 and summary.already == 1  # mine.jpg is labels[0]'s frame: the same bytes
    assert sorted(summary.skipped) == sorted([
        (str(src / "images" / "passwd.jpg"), f"a link to /etc/passwd, outside {src / 'images'}: not followed"),
        (str(src / "images" / "theirs.jpg"),
         f"a link to {(sds / 'images' / f'{labels[3].stem}.jpg').resolve()}, outside {src / 'images'}: not followed"),
        (str(src / "images" / f"{labels[2].stem}.jpg"),
         f"{src / 'labels' / labels[2].name}: a link to {labels[2].resolve()}, outside {src}: not followed"),
    ])
    assert any(f"{src / 'images' / 'dataset.yaml'} (to {tmp_path / 'elsewhere.yaml'})" in n for n in summary.notes)
    assert f"class names from {src / 'labels' / 'data.yaml'}" in summary.notes
    view = MissionStore(tmp_path / "m").view()
    assert {Path(n).name for f in view.frames() for n in f.source_names} == {
        f"{labels[0].stem}.jpg", f"{labels[1].stem}.jpg", "mine.jpg"}


def test_a_coco_file_linked_from_outside_is_not_read_and_the_error_says_so(realdata, tmp_path, taxonomy):
    shore = tmp_path / "shore"
    shutil.copytree(realdata / "shore_livecams", shore)
    coco = shore / "shore_livecams" / "labels" / "test.json"
    coco.rename(tmp_path / "theirs.json")
    coco.symlink_to(tmp_path / "theirs.json")
    with pytest.raises(IngestError, match=f"no COCO json file found; links out of {shore}, not followed: "
                                          f"{coco} \\(to {tmp_path / 'theirs.json'}\\)$"):
        ingest(shore, tmp_path / "m", taxonomy, label_format="coco", class_map=SHORE_MAP)
    voc = ingest(shore, tmp_path / "m", taxonomy, label_format="voc", class_map=SHORE_MAP)
    assert voc.frames == 18 and f"links out of {shore}, not followed: {coco} (to {tmp_path / 'theirs.json'})" in voc.notes
