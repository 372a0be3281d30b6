"""harvest export --format coco: the RF-DETR / Roboflow layout, judged by pycocotools, and the same
export as YOLO's (images, split, labels, tiles) in another format. The tests on missions reviewed or
recorded here run on both backends of the store (the ``backend`` fixture); those on the shared
SeaDronesSee's exports, made once a module, on the folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harvest import review
from harvest.accounts import LOCAL
from harvest.classes import load_taxonomy
from harvest.dataset.export import ExportError, ExportOptions, export_dataset, label_boxes
from harvest.onboard.recorder import Recorder, iter_source
from harvest.store import MissionStore
from tests.helpers import ClusterDetector

ROOT = Path(__file__).resolve().parent.parent
TAX = load_taxonomy()
SDS = dict(names=["swimmer", "boat", "jetski", "life_saving_appliances", "buoy"],
           class_map={"jetski": "boat", "life_saving_appliances": "buoy"})
FOLDER = {"train": "train", "val": "valid", "test": "test"}


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def coco(path: Path):
    from pycocotools.coco import COCO

    return COCO(str(path))


def by_frame(manifest: dict) -> dict[tuple, dict]:
    return {(f["frame_id"], tuple(f.get("tile", {}).get("window", ()))): f for f in manifest["files"]}


@pytest.fixture(scope="module")
def sds_coco(sds_store, tmp_path_factory):
    # folder only: two exports of 160 frames (seconds), shared by the module; COCO and YOLO read the store
    # alike, and the catalogue's exports run below and in tests/test_export.py
    root = tmp_path_factory.mktemp("coco")
    options = dict(val=0.2, test=0.2)
    yolo = export_dataset([sds_store], root / "yolo", TAX, ExportOptions(**options))
    made = export_dataset([sds_store], root / "coco", TAX, ExportOptions(format="coco", **options))
    return root, yolo, made


def test_pycocotools_loads_every_split_and_its_counts_match_the_manifest(sds_coco):
    # folder only: the module's exports of the shared SeaDronesSee (see `sds_coco`)
    root, _, summary = sds_coco
    out = root / "coco"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == "coco" and sorted(p.name for p in out.iterdir()) == [
        "manifest.json", "test", "train", "valid"]  # no data.yaml, images/ or labels/
    assert set(summary.images) == {"train", "val", "test"}
    categories = [{"id": k + 1, "name": n, "supercategory": "none"} for k, n in enumerate(TAX.names)]
    total = 0
    for split, folder in FOLDER.items():
        files = [f for f in manifest["files"] if f["split"] == split]
        data = coco(out / folder / "_annotations.coco.json")
        assert data.dataset["categories"] == categories
        assert len(data.getImgIds()) == len(files) == summary.images[split]
        assert len(data.getAnnIds()) == sum(len(f["detections"]) for f in files)
        for f in files:
            image = data.loadImgs(f["image_id"])[0]
            assert f["image"] == f"{folder}/{image['file_name']}" and f["annotations"] == f"{folder}/_annotations.coco.json"
            assert data.getAnnIds(imgIds=[f["image_id"]]) == f["annotation_ids"]
            assert len(f["annotation_ids"]) == len(f["detections"])
        total += len(data.getAnnIds())
    assert total == summary.boxes == 956
    ids = [a["id"] for folder in FOLDER.values()
           for a in json.loads((out / folder / "_annotations.coco.json").read_text())["annotations"]]
    assert len(set(ids)) == len(ids)  # unique across the export, not only within a split


def test_cocoeval_scores_the_labels_against_themselves_as_perfect(sds_coco):
    """bbox, area and iscrowd agree with each other as COCO's evaluator reads them."""
    # folder only: the module's exports of the shared SeaDronesSee (see `sds_coco`)
    from pycocotools.cocoeval import COCOeval

    root, _, _ = sds_coco
    truth = coco(root / "coco" / "train" / "_annotations.coco.json")
    results = truth.loadRes([{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                              "score": 1.0} for a in truth.dataset["annotations"]])
    ev = COCOeval(truth, results, "bbox")
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    assert ev.stats[0] == pytest.approx(1.0)  # AP@[.5:.95]


def test_the_coco_export_has_the_yolo_exports_images_split_and_labels(sds_coco):
    # folder only: the module's exports of the shared SeaDronesSee (see `sds_coco`)
    root, yolo_summary, coco_summary = sds_coco
    yolo = json.loads((root / "yolo" / "manifest.json").read_text())
    made = json.loads((root / "coco" / "manifest.json").read_text())
    assert "format" not in yolo["parameters"] and yolo["format"] == "yolo"
    assert made["parameters"] == yolo["parameters"]
    assert (coco_summary.images, coco_summary.boxes) == (yolo_summary.images, yolo_summary.boxes)
    assert_same_export(root / "yolo", root / "coco")


def assert_same_export(yolo_dir: Path, coco_dir: Path) -> None:
    """The same images (bytes) in the same splits with the same detections, and each COCO box equal
    to the YOLO label of the same image (within YOLO's six decimals)."""
    yolo = by_frame(json.loads((yolo_dir / "manifest.json").read_text()))
    made = by_frame(json.loads((coco_dir / "manifest.json").read_text()))
    assert yolo.keys() == made.keys()
    files = {folder: coco(coco_dir / folder / "_annotations.coco.json") for folder in set(FOLDER.values())
             if (coco_dir / folder).is_dir()}
    for key, y in yolo.items():
        c = made[key]
        assert (c["split"], c["image_sha256"], c["detections"]) == (y["split"], y["image_sha256"], y["detections"])
        data = files[FOLDER[c["split"]]]
        image = data.loadImgs(c["image_id"])[0]
        with Image.open(coco_dir / c["image"]) as im:
            assert (image["width"], image["height"]) == im.size
        anns = data.loadAnns(c["annotation_ids"])
        text = (yolo_dir / y["label"]).read_text()
        rows = np.array([line.split() for line in text.splitlines()], dtype=np.float64).reshape(-1, 5)
        assert [a["category_id"] - 1 for a in anns] == rows[:, 0].astype(int).tolist()
        size = np.array([image["width"], image["height"]] * 2)
        xywh = np.array([a["bbox"] for a in anns]).reshape(-1, 4)
        centre = np.column_stack([xywh[:, :2] + xywh[:, 2:] / 2, xywh[:, 2:]]) / size
        assert np.abs(centre - rows[:, 1:]).max(initial=0) < 1e-5
        assert all(a["iscrowd"] == 0 and a["area"] == pytest.approx(a["bbox"][2] * a["bbox"][3], abs=1e-2) for a in anns)


def test_tiles_and_background_tiles_are_the_yolo_exports(realdata, tmp_path):
    """On 20 real frames of every size (1080p, 4K, the multispectral stills)."""
    # folder only: two tiled exports (seconds) of what the store gives as for any export

    store = ingest_some(realdata, tmp_path / "src", tmp_path / "ws" / "missions" / "sds", every=8)
    options = dict(tile=640, val=0.3, background_ratio=0.2)
    yolo = export_dataset([store], tmp_path / "yolo", TAX, ExportOptions(**options))
    made = export_dataset([store], tmp_path / "coco", TAX, ExportOptions(format="coco", **options))
    assert (made.images, made.boxes, made.backgrounds) == (yolo.images, yolo.boxes, yolo.backgrounds)
    assert made.backgrounds > 0 and "test" not in made.images and not (tmp_path / "coco" / "test").exists()
    assert_same_export(tmp_path / "yolo", tmp_path / "coco")
    empty = 0
    for folder in ("train", "valid"):
        data = coco(tmp_path / "coco" / folder / "_annotations.coco.json")
        empty += sum(not data.getAnnIds(imgIds=[i]) for i in data.getImgIds())
        assert max(max(im["width"], im["height"]) for im in data.dataset["images"]) == 640  # a tile's own size
    assert empty == made.backgrounds  # a background is an image with no annotations


def ingest_some(realdata: Path, src: Path, mission: Path, every: int) -> MissionStore:
    """Every ``every``-th SeaDronesSee frame with its labels, ingested as a mission (1080p video frames,
    4K frames and the multispectral stills, in name order)."""
    from harvest.dataset.ingest import ingest

    sds = realdata / "seadronessee" / "val"
    (src / "images").mkdir(parents=True)
    (src / "labels").mkdir()
    for label in sorted((sds / "labels").glob("*.txt"))[::every]:
        (src / "labels" / label.name).write_bytes(label.read_bytes())
        (src / "images" / f"{label.stem}.jpg").write_bytes((sds / "images" / f"{label.stem}.jpg").read_bytes())
    ingest(src, mission, TAX, **SDS)
    return MissionStore.open(mission)


@pytest.fixture
def reviewed_real(realdata, tmp_path, backend):
    """Two missions on real SeaDronesSee frames, reviewed by hand: ground truth ingested and then
    corrected (a box moved by a fraction of a pixel, one drawn, one deleted), and recorded frames
    whose predictions an operator confirmed (one frame emptied: a background; one left unreviewed);
    on the backend under test."""
    sds = realdata / "seadronessee" / "val"
    labels = sorted((sds / "labels").glob("*.txt"))
    ws = tmp_path / "ws" / "missions"
    truth = ingest_some(realdata, tmp_path / "src", ws / "truth", every=14)
    first, second = truth.view().detections(kind="human")[:2]
    review.apply(truth, review.move, first.det_id, [v + 0.37 for v in first.box], user=LOCAL)
    review.apply(truth, review.delete, second.det_id, user=LOCAL)
    frame = truth.view().frames()[1]
    review.apply(truth, review.add_box, frame.frame_id, [10.5, 20.25, 60.75, 44.0], TAX.resolve("garbage"), TAX, user=LOCAL)

    (tmp_path / "rec").mkdir()
    for label in labels[5:9]:
        (tmp_path / "rec" / f"{label.stem}.jpg").write_bytes((sds / "images" / f"{label.stem}.jpg").read_bytes())
    recorded = MissionStore.create(ws / "recorded")
    Recorder(recorded, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "rec")))
    frames = recorded.view().frames()
    for f in frames[:2]:
        review.apply(recorded, review.accept_frame, f.frame_id, user=LOCAL)
    emptied = frames[2].frame_id
    review.apply(recorded, review.delete, [d.det_id for d in recorded.view().detections(emptied, kind="merged")], user=LOCAL)
    review.apply(recorded, review.accept_frame, emptied, user=LOCAL)
    return [backend(truth), backend(MissionStore.open(ws / "recorded"))], tmp_path  # on the backend under test


def labels_of(stores: list[MissionStore]) -> dict[str, list[tuple[str, tuple]]]:
    """frame id -> its labels (class, xyxy), over the reviewed frames of the missions."""
    out = {}
    for store in stores:
        view = store.view()
        for f in view.frames():
            if f.status == "reviewed":
                out[f.frame_id] = [(d.class_name, tuple(d.box)) for d in label_boxes(view, f.frame_id)]
    return out


def worst_error(source: list[tuple], back: list[tuple]) -> float:
    """The largest corner difference (px) pairing each source box with a distinct box of its class."""
    assert sorted(c for c, _ in source) == sorted(c for c, _ in back)
    left, worst = list(back), 0.0
    for cls, box in source:
        err, k = min((float(np.abs(np.subtract(box, b)).max()), k) for k, (c, b) in enumerate(left) if c == cls)
        worst = max(worst, err)
        left.pop(k)
    return worst


@pytest.mark.parametrize("fmt", ["coco", "yolo"])
def test_ingesting_the_export_gives_the_missions_labels_again_within_a_pixel(reviewed_real, fmt):
    from harvest.dataset.ingest import ingest

    stores, tmp_path = reviewed_real
    source = labels_of(stores)
    assert any(not boxes for boxes in source.values())  # a background frame is part of it
    assert sum(1 for s in stores for f in s.view().frames() if f.status != "reviewed") == 1
    summary = export_dataset(stores, tmp_path / "export", TAX, ExportOptions(format=fmt, val=0.3))
    assert set(summary.images) == {"train", "val"}
    ingest(tmp_path / "export", tmp_path / "ws" / "missions" / "back", TAX)
    back = labels_of([MissionStore.open(tmp_path / "ws" / "missions" / "back")])
    assert back.keys() == source.keys()  # the same frames (bytes), the unreviewed one left out
    worst = max(worst_error(source[fid], back[fid]) for fid in source)
    print(f"{fmt}: {len(source)} frames, {sum(map(len, source.values()))} boxes, worst corner error {worst:.4f} px")
    assert worst <= 1.0, worst


def test_an_empty_split_is_a_valid_file_and_nothing_reviewed_exits_2(realdata, tmp_path):
    # folder only: the CLI on a folder, the same bytes twice on it, and the trainer's refusal (seconds)
    (tmp_path / "frames").mkdir()
    label = sorted((realdata / "seadronessee" / "val" / "labels").glob("*.txt"))[0]
    image = realdata / "seadronessee" / "val" / "images" / f"{label.stem}.jpg"
    (tmp_path / "frames" / image.name).write_bytes(image.read_bytes())
    store = MissionStore.create(tmp_path / "ws" / "missions" / "m1")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "frames")))
    cli = [sys.executable, "-m", "harvest.cli", "export", "--mission", "m1", "--workspace", str(tmp_path / "ws"),
           "--format", "coco", "--test", "0.1", "--quiet"]
    out = subprocess.run(cli, capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and "none is reviewed" in out.stderr
    assert not (tmp_path / "ws" / "exports").exists()

    review.apply(store, review.accept_frame, store.view().frames()[0].frame_id, user=LOCAL)
    out = subprocess.run(cli, capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert "RFDETR" in out.stdout
    made = tmp_path / "ws" / "exports" / "m1"
    for folder, n in (("train", 1), ("valid", 0), ("test", 0)):
        data = coco(made / folder / "_annotations.coco.json")
        assert len(data.getImgIds()) == n and len(data.dataset["categories"]) == len(TAX)
    first = tree(made)
    out = subprocess.run([*cli, "--force"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0 and tree(made) == first  # the same input gives the same bytes

    train = subprocess.run([sys.executable, "-m", "harvest.cli", "train", str(made), "--quiet"],
                           capture_output=True, text=True, cwd=ROOT)
    assert train.returncode == 2 and "a COCO export" in train.stderr


def test_an_unknown_format_is_refused():
    with pytest.raises(ExportError, match="format 'voc'"):
        export_dataset([object()], Path("/nonexistent/x"), TAX, ExportOptions(format="voc"))


def test_a_sideways_or_16_bit_frame_is_written_as_pillow_should_read_it(realdata, tmp_path, backend):
    """COCO readers open images with Pillow alone (RF-DETR: ``Image.open(...).convert("RGB")``): no EXIF
    rotation, 16-bit grey clipped to white. A real frame stored sideways (Orientation 6) and one as
    16-bit grey are written as their upright 8-bit pixels, the size their record gives; the YOLO
    export keeps the originals (OpenCV, in the trainer, reads them right)."""
    sources = sorted((realdata / "seadronessee" / "val" / "images").glob("*.jpg"))
    with Image.open(sources[0]) as im:
        upright = np.asarray(im.convert("RGB").resize((960, 540)))
    with Image.open(sources[1]) as im:
        grey = np.asarray(im.convert("L").resize((960, 540)))
    (tmp_path / "frames").mkdir()
    sideways = Image.fromarray(np.ascontiguousarray(np.rot90(upright, k=1)))  # 540 wide, 960 high
    exif = sideways.getexif()
    exif[0x0112] = 6
    sideways.save(tmp_path / "frames" / "portrait.jpg", quality=95, exif=exif)
    Image.fromarray(grey.astype(np.uint16) * 257).save(tmp_path / "frames" / "thermal.png")
    store = MissionStore.create(tmp_path / "ws" / "missions" / "m1")
    Recorder(store, ClusterDetector(), TAX).run(iter_source(str(tmp_path / "frames")))
    store = backend(store)  # the originals as the backend keeps them
    for f in store.view().frames():
        review.apply(store, review.accept_frame, f.frame_id, user=LOCAL)
    expected = {"portrait": upright, "thermal": np.repeat(grey[..., None], 3, axis=2)}

    yolo = json.loads((export_dataset([store], tmp_path / "yolo", TAX).path / "manifest.json").read_text())
    assert {f["image_sha256"] for f in yolo["files"]} == {f.frame_id for f in store.view().frames()}
    made = export_dataset([store], tmp_path / "coco", TAX, ExportOptions(format="coco")).path
    records = {im["file_name"]: im for folder in ("train", "valid")
               for im in json.loads((made / folder / "_annotations.coco.json").read_text())["images"]}
    files = json.loads((made / "manifest.json").read_text())["files"]
    view = store.view()
    assert len(files) == 2
    for f in files:
        frame = view.frame(f["frame_id"])
        name = Path(frame.source_names[0]).stem
        with Image.open(made / f["image"]) as im:
            record = records[Path(f["image"]).name]
            assert im.size == (record["width"], record["height"]) == (frame.width, frame.height) == (960, 540)
            seen = np.asarray(im.convert("RGB"), dtype=np.int16)
        assert float(np.abs(seen - expected[name]).mean()) < 8, name  # the picture, up to JPEG
