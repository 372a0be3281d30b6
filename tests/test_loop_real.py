"""The pieces of bench/loop_real.py that need no training: the grouped three-way split of the shared
SeaDronesSee frames, and the simulated operator on a small real recorded mission (real review actions)."""

from __future__ import annotations

import importlib.util
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from harvest.model import sds_split

ROOT = Path(__file__).resolve().parent.parent


def _load():
    spec = importlib.util.spec_from_file_location("loop_real", ROOT / "bench" / "loop_real.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("loop_real", module)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def loop(realdata):
    return _load()


@pytest.fixture(scope="module")
def operator(loop):
    import loop_operator  # beside loop_real.py, which puts bench/ on the path

    return loop_operator


def test_the_split_keeps_groups_whole_and_is_deterministic(loop, realdata):
    coco = realdata / "seadronessee" / "coco" / "instances_val_subset.json"
    groups = sds_split.frame_groups(coco)
    images = sorted(p.name for p in (realdata / "seadronessee" / "val" / "images").glob("*.jpg"))
    assert sorted(groups) == images  # every frame on disk has a group
    parts = sds_split.split_parts(groups, seed=0)
    assert parts == sds_split.split_parts(sds_split.frame_groups(coco), seed=0)  # deterministic
    assert set(parts.values()) == set(sds_split.PARTS)
    of_group = defaultdict(set)
    for name, part in parts.items():
        of_group[groups[name]["group"]].add(part)
    assert all(len(p) == 1 for p in of_group.values())  # a group never straddles two parts
    # consecutive frames of one video (15 frame numbers apart) are mostly in one part: a video
    # crosses parts at most twice (contiguous runs along its timeline)
    by_video = defaultdict(list)
    for name, g in groups.items():
        if g["kind"] == "video":
            by_video[g["source"]].append((g["order"], parts[name]))
    for frames in by_video.values():
        seq = [p for _, p in sorted(frames)]
        assert sum(a != b for a, b in zip(seq, seq[1:], strict=False)) <= 2
    # the stills of one flight stay together, and there are several flights
    flights = {g["group"] for g in groups.values() if g["kind"] == "stills"}
    assert len(flights) >= 3
    # the 101-frame video is cut into clips, so no part is mostly one group
    sizes = {p: sum(1 for q in parts.values() if q == p) for p in sds_split.PARTS}
    assert all(30 <= n <= 80 for n in sizes.values()), sizes
    assert sum(sizes.values()) == 160
    other = sds_split.split_parts(groups, seed=1)
    assert other != parts  # the seed changes the split


def test_plan_frame_rules(operator):
    gt = [[0, 0, 10, 10], [20, 20, 30, 30], [50, 50, 60, 60], [80, 80, 90, 90]]
    gc = [3, 3, 0, 2]
    pred = [[0, 0, 10, 10],  # exact, right class: accept
            [20, 20, 30, 31],  # IoU 0.91, wrong class: relabel
            [50, 50, 56, 56],  # IoU 0.36, right class: move
            [80, 80, 86, 86],  # IoU 0.36, wrong class: move and relabel
            [200, 200, 210, 210]]  # nothing there: delete
    pc = [3, 0, 0, 3, 0]
    plan = operator.plan_frame(pred, pc, gt + [[300, 300, 310, 310]], gc + [3])  # one more object: add
    assert plan["accept"] == [0]
    assert sorted(plan["relabel"]) == [(1, 1), (3, 3)]
    assert sorted(plan["move"]) == [(2, 2), (3, 3)]
    assert plan["delete"] == [4] and plan["add"] == [4]
    assert plan["counts"] == {"accept": 1, "relabel": 2, "move": 2, "delete": 1, "add": 1}
    empty = operator.plan_frame(np.zeros((0, 4)), [], gt, gc)
    assert empty["counts"]["add"] == 4 and empty["counts"]["delete"] == 0


def test_the_simulated_operator_corrects_a_real_recorded_mission(loop, operator, realdata, tmp_path):
    """Two real SeaDronesSee frames recorded with the bundled real-footage model, tiled; the operator
    works from their labels through harvest.review; afterwards every open box is a true box of the
    right class and every true box is covered."""
    from harvest.classes import load_taxonomy
    from harvest.dataset.ingest import ingest
    from harvest.onboard.recorder import RecordOptions
    from harvest.onboard.run import REAL_WEIGHTS, RecordRun, record
    from harvest.store import MissionStore

    if not REAL_WEIGHTS.is_file():
        pytest.skip(f"{REAL_WEIGHTS} is missing (make model-sds builds it)")
    taxonomy = load_taxonomy()
    frames = sds_split.write_part(["13925.jpg", "774.jpg"], tmp_path / "frames", realdata / "seadronessee" / "val")
    ws = tmp_path / "ws" / "missions"
    store, summary = record(RecordRun(str(frames / "images"), ws / "new", model=REAL_WEIGHTS),
                            RecordOptions(imgsz=320, tile=640, tile_imgsz=320), taxonomy)
    assert summary.frames == 2 and summary.raw > summary.merged > 0
    ingest(frames, ws / "truth", taxonomy, names=loop.NAMES.split(","),
           class_map=dict(kv.split("=") for kv in loop.CLASS_MAP.split(",")))
    truth = operator.truth_of(MissionStore.open(ws / "truth").view())
    assert set(truth) == {f.frame_id for f in store.view().frames()}
    assert sum(len(b) for b, _ in truth.values()) == sum(
        len((frames / "labels" / f"{n}.txt").read_text().splitlines()) for n in ("13925", "774"))

    counted = operator.count_without_review(store, truth, taxonomy)
    before = operator.check_reviewed(store, truth)
    rows = operator.review_mission(store, truth, taxonomy)
    assert len(rows) == 2
    assert sum(r["corrections"] for r in rows) > 0  # the model is not perfect on these frames
    assert operator.check_reviewed(store, truth) == {"unmatched_open_boxes": 0, "uncovered_objects": 0}
    assert before != {"unmatched_open_boxes": 0, "uncovered_objects": 0}

    view = store.view()
    assert all(f.status == "reviewed" for f in view.frames())
    events = [e["action"] for e in view.events()]
    assert events.count("accept") == 2
    for action, kind in (("relabel", "relabel"), ("move", "move"), ("add", "add")):
        assert events.count(action) == sum(r[kind] for r in rows)
    assert events.count("delete") == sum(1 for r in rows if r["delete"])
    # the counts of the recorded merge are the counts of its box rule, re-merged from the raw boxes
    rule = loop.store_rule(store)
    applied = {k: sum(r[k] for r in rows) for k in ("accept", *operator.KINDS, "corrections", "boxes")}
    assert {k: counted[rule][k] for k in applied} == applied
    # without the merge there are more boxes to review, and the duplicates are deletions
    assert counted["none"]["boxes"] == summary.raw
    assert counted["none"]["delete"] >= counted[rule]["delete"]
    # the reviewed mission exports: its labels are the true boxes
    from harvest.dataset.export import ExportOptions, export_dataset

    exported = export_dataset([store], tmp_path / "export", taxonomy, ExportOptions())
    assert exported.boxes == sum(len(b) for b, _ in truth.values())
