"""Review by track against review frame by frame, on real video: ``make bench-tracks`` (issue 28 part 5),
never part of ``make test``.

The shared SeaDronesSee North Sea video (``NorthSea_Sat_Z30_DJI003``: 101 frames, 15 video frames apart,
swimmers and a boat; research use only), recorded as ``harvest record DIR`` records (the library's
``harvest.onboard.record``, conf 0.1, the model card's tiles and box rule), in three recordings:

* **(a)** the held-out part's 31 frames (13925-13955.jpg) by the bundled model (models/harvest-sds.pt,
  which never trained on them): the held-out frames of (c)'s recording (each frame is detected on its
  own, so its boxes are the same);
* **(b)** those 31 frames plus the new-mission part's video frames (13956-13985 of this video, 12046-12048
  of NorthSea_Thu_DJI_0108) by make loop's model A (the seed part only, 12 epochs at 320 from the demo
  model, trained by bench/loop_real.py's ``export_and_train`` once and cached), tiled as make loop
  records it (tiles of 640 at 320 plus the whole frame: A's card names no tiles);
* **(c)** the whole video by the bundled model: 70 of its 101 frames (the seed and new parts) were in
  that model's training.

Recordings, the ingested ground truth and model A are cached under ``$TMPDIR/harvest-bench-tracks``,
keyed by the model's sha256, the frames and the options: a rerun records and trains nothing.

**Groups.** harvest.review.tracks links only the frames of one near-identical group (Frame.group): the
bench checks that each video's frames are in one group (they are: the files are numbered one apart).

**The truth.** The frames' YOLO labels, ingested as human boxes (as bench/review_order.py does). The
true boxes are linked into objects along the video (``chains``): the drone sways up to ~250 px between
two frames, more than a swimmer's size, so centres are paired after the camera's motion (a similarity
fitted to the true centres, ``camera_motion``) is taken off.

**Two ways**, each on a fresh copy of the recording, every action through ``harvest.review.apply`` with
the ``Seen`` its page would show:

* *frame by frame* (today): bench/loop_operator.py's plan per frame (``plan_frame``: relabel, move,
  delete, draw, then accept), costed by bench/review_order.py's ``COST_S``;
* *by track*: ``assign_tracks``, then the strip of every track of ``MIN_STRIP`` frames or more, longest
  first (``mission_tracks``): the truth says what each box is (the true object the frame operator pairs
  it with, ``TRACK_IOU``), and the track is deleted where most of its boxes are on no object, relabelled
  where its object's class is not the class it says, split where its parts need different actions
  (``plan_track``; one ``split_track``, ``delete_track`` or ``relabel_track`` each); then frame by frame
  as today, each drawn box carried to its neighbours (``harvest.review.carry``): the operator looks at the
  proposals' strip, removes those that match no true object of the drawn class at IoU 0.5 (or one an open
  box covers), and confirms the rest (``confirm_proposals``). Strip, split and confirm costs:
  ``TRACK_COST_S`` (stated, not measured).
* *the oracle*: the truth's own chains of repeated mistakes fixed once, on the frames as recorded (see
  ``oracle``).

Per sequence and way: actions, operator seconds, the exported labels' (``label_boxes`` of reviewed
frames) class-aware precision and recall at IoU 0.5, labels no person saw (a label whose box and class
were in no Seen the operator passed: must be 0), and the tracker's quality (tracks holding two true
objects; tracks one true object was broken into).

**The tracker**: ByteTrack, BoT-SORT and OC-SORT over ``GRID``'s thresholds, chosen on the held-out
part's val half (13946-13955, both models' recordings of it, by operator seconds) and reported on its
test half (13925-13945; ``harvest.model.sds_split.heldout_parts``); BoT-SORT with harvest's camera
motion (phase correlation on the reduced frames, its default). Beside them, an experiment that is not
in harvest: BoT-SORT with the camera's motion estimated from the boxes instead (``BoxMotion``).

Output: ``bench/results/track_review.json`` and ``.png``, Markdown tables on stdout.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("YOLO_OFFLINE", "true")
os.environ.setdefault("YOLO_AUTOINSTALL", "false")
os.environ.setdefault("YOLO_CONFIG_DIR", str(ROOT / ".yolo"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from loop_real import DEMO, RECIPE, Clock, export_and_train  # noqa: E402

from harvest.model.sds import CLASS_MAP, NAMES, harvest  # noqa: E402
from harvest.model.sds_split import (  # noqa: E402
    SHARES,
    frame_groups,
    part_names,
    split_parts,
    write_part,
)

CACHE = Path(tempfile.gettempdir()) / "harvest-bench-tracks"
"""Recordings and model A, kept between runs (keyed by what made them: a rerun records and trains nothing)."""
EPOCHS, IMGSZ, TRAIN_SEED, SPLIT_SEED = 12, 320, 0, 0
"""Model A as make loop trains it (bench/loop_real.py: 12 epochs at 320 from the demo model, seed 0)."""


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def key_of(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def model_a(clock: Clock) -> tuple[Path, float]:
    """make loop's model A (the seed part only), trained once and cached: (weights, minutes trained now)."""
    groups = frame_groups()
    seed = part_names(split_parts(groups, SPLIT_SEED, SHARES), "seed")
    key = key_of({"seed": seed, "epochs": EPOCHS, "imgsz": IMGSZ, "split_seed": SPLIT_SEED, "train_seed": TRAIN_SEED,
                  "export": RECIPE["export"], "demo": sha256(DEMO)})
    weights = CACHE / f"model-A-{key}.pt"
    if weights.is_file():
        clock(f"model A: cached {weights}")
        return weights, 0.0
    clock(f"model A: training {EPOCHS} epochs at {IMGSZ} on the seed part ({len(seed)} frames), as make loop does")
    work = CACHE / f"train-A-{key}"
    shutil.rmtree(work, ignore_errors=True)
    part = write_part(seed, work / "parts" / "seed")
    harvest("ingest", part, "--mission", "seed", "--workspace", work / "ws", "--quiet", "--names", NAMES,
            "--class-map", CLASS_MAP)
    trained, minutes = export_and_train(work / "ws", ["seed"], work, "A",
                                        SimpleNamespace(epochs=EPOCHS, imgsz=IMGSZ, split_seed=SPLIT_SEED), TRAIN_SEED)
    CACHE.mkdir(parents=True, exist_ok=True)
    shutil.copy(trained, weights.with_suffix(".tmp"))
    os.replace(weights.with_suffix(".tmp"), weights)
    shutil.rmtree(work, ignore_errors=True)
    clock(f"model A trained in {minutes:.1f} min: {weights}")
    return weights, minutes


# --- the sequences --------------------------------------------------------------------------------

VIDEO = "NorthSea_Sat_Z30_DJI003.MP4"


def sequence_frames() -> dict[str, dict]:
    """The three recordings' frame names, and the held-out part's halves of the video (val, test)."""
    from harvest.model.sds_split import heldout_parts

    groups = frame_groups()
    part_of = split_parts(groups, SPLIT_SEED, SHARES)
    half = heldout_parts(part_of, groups)

    def order(names):
        return sorted(names, key=lambda n: (groups[n]["source"], groups[n]["order"]))

    video = order(n for n, g in groups.items() if g["source"] == VIDEO)
    held = [n for n in video if part_of[n] == "heldout"]
    new_video = order(n for n, g in groups.items() if g["kind"] == "video" and part_of[n] == "new")
    return {"held": held, "held+new": order(held + new_video), "whole": video,
            "val": [n for n in held if half[n] == "val"], "test": [n for n in held if half[n] == "test"],
            "trained_on": [n for n in video if part_of[n] in ("seed", "new")],
            "new_video": new_video, "videos": {n: groups[n]["source"] for n in set(video) | set(new_video)}}


# --- recordings, cached ---------------------------------------------------------------------------


def recorded(names: list[str], weights: Path, options, taxonomy, clock: Clock, label: str) -> Path:
    """The frames recorded by ``weights`` as ``harvest.onboard.record`` records them with ``options``,
    cached under CACHE keyed by the model's sha256, the frames and the options: the mission folder."""
    from dataclasses import asdict

    from harvest.onboard import RecordRun, record

    key = key_of({"model": sha256(weights), "frames": names, "options": asdict(options)})
    root = CACHE / f"rec-{label}-{key}"
    if (root / "done").is_file():
        clock(f"recording {label}: cached {root}")
        return root / "mission"
    shutil.rmtree(root, ignore_errors=True)
    part = write_part(names, root / "part")
    t0 = time.perf_counter()
    _, summary = record(RecordRun(str(part / "images"), root / "mission", model=weights), options, taxonomy)
    shutil.rmtree(root / "part", ignore_errors=True)
    (root / "done").write_text(f"{time.perf_counter() - t0:.1f}\n")
    clock(f"recording {label}: {summary.line()} ({time.perf_counter() - t0:.0f} s)")
    return root / "mission"


def truth_mission(names: list[str], clock: Clock) -> Path:
    """The frames' YOLO labels ingested as ground truth (human boxes), as bench/review_order.py does."""
    key = key_of({"frames": names, "names": NAMES, "class_map": CLASS_MAP})
    root = CACHE / f"truth-{key}"
    if not (root / "done").is_file():
        shutil.rmtree(root, ignore_errors=True)
        part = write_part(names, root / "part")
        harvest("ingest", part, "--mission", "truth", "--workspace", root / "ws", "--quiet", "--names", NAMES,
                "--class-map", CLASS_MAP)
        shutil.rmtree(root / "part", ignore_errors=True)
        (root / "done").write_text("ok\n")
        clock(f"ground truth of {len(names)} frames ingested")
    return root / "ws" / "missions" / "truth"


def subset(src: Path, dst: Path, names: set[str]):
    """A copy of the recorded mission ``src`` holding only the frames whose source file is in ``names``
    (their records, boxes and originals as recorded): a half of a sequence, without recording it again."""
    from harvest.store import MissionStore

    view = MissionStore.open(src).view()
    shutil.rmtree(dst, ignore_errors=True)
    mission = {k: v for k, v in (view.mission or {}).items() if k not in ("name", "created", "schema_version")}
    store = MissionStore.create(dst, **mission)
    frames = [f for f in view.frames() if Path(f.source_names[0]).name in names]
    with store.transaction() as tx:
        for f in frames:
            tx.add_frame(f)
            tx.add_detections(view.detections(f.frame_id))
    for f in frames:
        (dst / f.original).parent.mkdir(parents=True, exist_ok=True)
        os.link(src / f.original, dst / f.original)
    return store


def _link_originals(a: str, b: str) -> None:
    """Originals are never written after recording: linked; the log is copied."""
    if Path(a).parent.name == "originals":
        os.link(a, b)
    else:
        shutil.copy2(a, b)


def fresh(src: Path, dst: Path):
    """A copy of a recorded mission to review (the cached one stays as recorded)."""
    from harvest.store import MissionStore

    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst, copy_function=_link_originals, ignore=shutil.ignore_patterns("*.lock"))
    return MissionStore.open(dst)


# --- the truth's own objects across frames -----------------------------------------------------------

IOU = 0.5
"""A box matches a true object at IoU >= 0.5: the labels' precision and recall, the tracker's quality,
the proposals the operator keeps."""
TRACK_IOU = 0.1
"""What the operator takes a track's box to be, deciding on a track: the true object the frame-by-frame
operator pairs it with (harvest.evaluate.operator.MOVE_IOU: from 0.1 a box is moved onto its object, not
deleted). Measured: at 0.5 a track of a true swimmer whose boxes sit a little off (IoU 0.1-0.5 in most
frames, which frame by frame are moves) was deleted whole and each of its boxes drawn again."""
SHIFT_INLIER_PX = 20.0
"""Two centres within this many pixels, once the camera's shift is taken off, are one object's."""


def centres(boxes) -> np.ndarray:
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return (b[:, :2] + b[:, 2:]) / 2


def camera_motion(prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """The camera's motion between two frames from their true objects' centres, as a 2x3 similarity
    (the drone sways up to ~250 px between these frames, more than a swimmer's size, and turns up to
    ~12 degrees): of the similarities that two pairs of centres make (scale 0.8-1.25, turn under 30
    degrees), the one that brings the most centres within SHIFT_INLIER_PX of one (then the least
    distance), refitted to those pairs by least squares. With one centre a side: its shift."""
    m = np.eye(2, 3)
    if len(prev) == 0 or len(cur) == 0:
        return m
    zp, zc = prev @ [1, 1j], cur @ [1, 1j]
    i, j = np.meshgrid(np.arange(len(zp)), np.arange(len(zc)), indexing="ij")
    i, j = i.ravel(), j.ravel()
    if len(zp) < 2 or len(zc) < 2:
        a, b = np.ones(1), (zc[j] - zp[i])[:1]
    else:
        k1, k2 = np.meshgrid(np.arange(len(i)), np.arange(len(i)), indexing="ij")
        ok = (i[k1] != i[k2]) & (j[k1] != j[k2])
        k1, k2 = k1[ok], k2[ok]
        a = (zc[j[k2]] - zc[j[k1]]) / (zp[i[k2]] - zp[i[k1]])
        keep = (np.abs(a) > 0.8) & (np.abs(a) < 1.25) & (np.abs(np.angle(a)) < np.radians(30))
        a, b = a[keep], (zc[j[k1]] - a * zp[i[k1]])[keep]
        a, b = np.concatenate([a, np.ones(len(i))]), np.concatenate([b, zc[j] - zp[i]])  # shifts too
    d = np.abs((a[:, None] * zp[None, :] + b[:, None])[:, :, None] - zc[None, None, :]).min(axis=2)
    inl = d <= SHIFT_INLIER_PX
    score = inl.sum(axis=1) - np.where(inl, d, 0).sum(axis=1) / (SHIFT_INLIER_PX * (len(zp) + 1))
    h = int(np.argmax(score))
    near = np.abs(a[h] * zp[:, None] + b[h] - zc[None, :])
    pairs = [(p, int(near[p].argmin())) for p in range(len(zp)) if near[p].min() <= SHIFT_INLIER_PX]
    if len(pairs) >= 2:  # least squares z' = a z + b over the inlier pairs
        x = np.array([[zp[p], 1] for p, _ in pairs])
        a_h, b_h = np.linalg.lstsq(x, np.array([zc[q] for _, q in pairs]), rcond=None)[0]
    else:
        a_h, b_h = a[h], b[h]
    return np.array([[a_h.real, -a_h.imag, b_h.real], [a_h.imag, a_h.real, b_h.imag]])


def warp(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    return points @ m[:, :2].T + m[:, 2]


def chains(frames: list[tuple[np.ndarray, np.ndarray]], shifts: list[np.ndarray] | None = None):
    """Boxes of consecutive frames linked into objects: (chain ids per frame, the camera shifts used).
    Centres are paired one-to-one (Hungarian) once the camera's shift is taken off, within the larger
    of 25 px and 0.75 of the box's size, same class. ``shifts`` (per frame, from the one before): the
    truth's, to link boxes that are not the truth's (the model's false boxes) under the same camera."""
    from scipy.optimize import linear_sum_assignment

    ids: list[np.ndarray] = []
    used_shifts = []
    counter = 0
    for t, (boxes, classes) in enumerate(frames):
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        cur = np.full(len(boxes), -1, dtype=np.int64)
        if t and len(boxes) and len(frames[t - 1][0]):
            pb, pc = np.asarray(frames[t - 1][0], dtype=np.float64).reshape(-1, 4), frames[t - 1][1]
            shift = shifts[t] if shifts is not None else camera_motion(centres(pb), centres(boxes))
            d = np.linalg.norm(warp(centres(pb), shift)[:, None, :] - centres(boxes)[None, :, :], axis=2)
            size = np.maximum((boxes[:, 2:] - boxes[:, :2]).max(axis=1), 1)
            d[:, :] = np.where(d <= np.maximum(40.0, size)[None, :], d, 1e9)
            d[np.asarray(pc)[:, None] != np.asarray(classes)[None, :]] = 1e9
            r, c = linear_sum_assignment(d)
            for i, j in zip(r, c, strict=True):
                if d[i, j] < 1e9:
                    cur[j] = ids[t - 1][i]
        else:
            shift = shifts[t] if shifts is not None else np.eye(2, 3)
        used_shifts.append(np.asarray(shift))
        for j in range(len(cur)):
            if cur[j] < 0:
                cur[j] = counter
                counter += 1
            else:
                counter = max(counter, cur[j] + 1)
        ids.append(cur)
    return ids, used_shifts


# --- the operator ---------------------------------------------------------------------------------

TRACK_COST_S = {
    "strip": 3.0,  # looking at one strip of crops (a track's, or a drawn box's proposals) before acting on it
    "split_track": 2.0,  # a click on the frame to cut a track at
    "confirm_proposals": 1.0,  # one click, as accepting a frame
}
"""Operator seconds of what COST_S (bench/review_order.py) does not hold: stated here, not measured.
Deleting a track costs a delete (COST_S), relabelling one a relabel, removing a proposal a delete."""
MIN_STRIP = 3
"""The operator opens the strip of each track of at least this many frames (longest first, as
harvest.review.mission_tracks lists them); shorter tracks are left to the frame-by-frame pass."""


def cost_table() -> dict[str, float]:
    from review_order import COST_S

    return {**COST_S, **TRACK_COST_S, "delete_track": COST_S["delete"], "relabel_track": COST_S["relabel"],
            "remove_proposal": COST_S["delete"]}


def box_key(det) -> tuple:
    return (tuple(round(float(v), 3) for v in det.box), int(det.class_id))


class Operator:
    """The simulated operator on one recorded mission: acts through ``harvest.review.apply`` with a
    ``Seen`` of what its page shows, counts its actions and remembers every box it was shown."""

    def __init__(self, store, truth: dict, taxonomy):
        from collections import Counter

        self.store, self.truth, self.taxonomy = store, truth, taxonomy
        self.counts: Counter = Counter()
        self.carried: Counter = Counter()  # drawn boxes carried, proposals made, proposals confirmed
        self.seen: dict[str, set] = {}

    def gt(self, fid: str) -> tuple[np.ndarray, np.ndarray]:
        return self.truth.get(fid, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64)))

    def show(self, frame_ids, boxes):
        """The page: these frames and these boxes (each remembered as shown)."""
        from harvest.review import Seen

        boxes = list(boxes)
        for d in boxes:
            self.seen.setdefault(d.det_id, set()).add(box_key(d))
        return Seen.of(list(dict.fromkeys(frame_ids)), boxes)

    def show_frame(self, fid: str):
        from harvest.review import open_boxes

        return self.show([fid], open_boxes(self.store.view(), fid))

    def act(self, action, *args, seen, kind: str, n: int = 1, **kwargs):
        from harvest import review
        from harvest.accounts import LOCAL

        change = review.apply(self.store, action, *args, user=LOCAL, seen=seen, **kwargs)
        self.counts[kind] += n
        return change

    def seconds(self, costs: dict[str, float]) -> float:
        return float(sum(costs[k] * v for k, v in self.counts.items()))

    def actions(self) -> int:
        return int(sum(v for k, v in self.counts.items() if k != "strip"))


def _pairs(boxes, gt_boxes) -> list[tuple[int, int]]:
    from harvest.evaluate.metrics import one_to_one

    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    g = np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4)
    return one_to_one(b, g, IOU)


def review_frame(op: Operator, fid: str, *, carry: bool, decoded=None) -> None:
    """bench/loop_operator.py's review of one frame (its plan: relabel, move, delete, draw, then accept),
    each action shown and applied; with ``carry`` each drawn box is carried to its neighbours."""
    from harvest import review
    from harvest.evaluate.operator import plan_frame

    gt_boxes, gt_classes = op.gt(fid)
    dets = review.open_boxes(op.store.view(), fid)
    boxes = np.array([list(d.box) for d in dets], dtype=np.float64).reshape(-1, 4)
    plan = plan_frame(boxes, [int(d.class_id) for d in dets], gt_boxes, gt_classes)
    ids = [d.det_id for d in dets]
    for p, g in plan["relabel"]:
        op.act(review.relabel, ids[p], int(gt_classes[g]), op.taxonomy, seen=op.show_frame(fid), kind="relabel")
    for p, g in plan["move"]:
        op.act(review.move, ids[p], gt_boxes[g].tolist(), seen=op.show_frame(fid), kind="move")
    if plan["delete"]:
        op.act(review.delete, [ids[p] for p in plan["delete"]], seen=op.show_frame(fid), kind="delete",
               n=len(plan["delete"]))
    for g in plan["add"]:
        change = op.act(review.add_box, fid, gt_boxes[g].tolist(), int(gt_classes[g]), op.taxonomy,
                        seen=op.show_frame(fid), kind="add")
        if carry:
            carry_drawn(op, change.put[0], decoded)
    op.act(review.accept_frame, fid, seen=op.show_frame(fid), kind="accept")


def carry_drawn(op: Operator, drawn, decoded) -> int:
    """The drawn box carried to its neighbours (``harvest.review.carry``); the operator looks at the
    proposals' strip, removes each that matches no true object of the drawn class at IoU 0.5 (or one
    that an open box covers already), and confirms the rest in one action. Returns boxes confirmed."""
    from harvest import review
    from harvest.geometry import iou_matrix

    proposals = review.carry(op.store, drawn.frame_id, drawn.box, decoded=decoded)
    op.carried.update(drawn=1, proposals=len(proposals))
    if not proposals:
        return 0
    op.counts["strip"] += 1
    view = op.store.view()
    keep = []
    for prop in proposals:
        gt_boxes, gt_classes = op.gt(prop.frame_id)
        gt = gt_boxes[gt_classes == drawn.class_id]
        ok = False
        if len(gt):
            iou = iou_matrix(np.asarray([prop.box]), gt)[0]
            if iou.max() >= IOU:
                target = gt[int(iou.argmax())]
                covered = [d.box for d in review.open_boxes(view, prop.frame_id)]
                ok = not covered or iou_matrix(np.asarray([target]), np.asarray(covered))[0].max() < IOU
        if ok:
            keep.append(prop)
        else:
            op.counts["remove_proposal"] += 1
    if not keep:
        return 0
    origin = view.detection(drawn.det_id)
    seen = op.show([drawn.frame_id, *(p.frame_id for p in keep)], [origin])
    change = op.act(review.confirm_proposals, keep, int(drawn.class_id), op.taxonomy, drawn=drawn.det_id,
                    seen=seen, kind="confirm_proposals")
    op.carried.update(confirmed=len(keep))
    for d in change.put:  # each confirmed box was on the strip, as the proposal it was made from
        if d.det_id != drawn.det_id:
            op.seen.setdefault(d.det_id, set()).add(box_key(d))
    return len(keep)


# --- by track ---------------------------------------------------------------------------------------


def truth_matches(view, fid: str, truth: dict, chain_of: dict, iou: float) -> dict[str, tuple[int, int]]:
    """det_id -> (true object, its class) for the frame's open boxes paired with one at ``iou`` or more
    (one-to-one, best first, any class: harvest.evaluate.metrics.one_to_one, the operator's pairing)."""
    from harvest.evaluate.metrics import one_to_one
    from harvest.review import open_boxes

    gt_boxes, gt_classes = truth.get(fid, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64)))
    dets = open_boxes(view, fid)
    boxes = np.array([list(d.box) for d in dets], dtype=np.float64).reshape(-1, 4)
    return {dets[p].det_id: (int(chain_of[fid][g]), int(gt_classes[g]))
            for p, g in one_to_one(boxes, np.asarray(gt_boxes, dtype=np.float64).reshape(-1, 4), iou)}


def plan_track(dets, labels) -> list[tuple[int, tuple]]:
    """What the truth says of one track's boxes (in frame order; ``labels``: each box's (true object,
    class) or None): [(index of the first box, decision)] per part, decisions ("keep",), ("delete",),
    ("relabel", class id). Parts are the runs of boxes on one true object, or of two or more boxes on
    none (a lone unmatched box stays with its neighbours); a part is deleted when most of its boxes
    match nothing, relabelled when the class its true object has is not the class its boxes say
    (score-weighted, as harvest.review.Track.class_name); neighbouring parts with one decision are one,
    so a track is split only where the parts need different actions."""
    from collections import Counter

    runs: list[list] = []
    for k, lab in enumerate(labels):
        key = lab[0] if lab else None
        if runs and runs[-1][0] == key:
            runs[-1][1].append(k)
        else:
            runs.append([key, [k]])
    merged: list[list] = []
    for key, idx in runs:
        if merged and (merged[-1][0] == key or (key is None and len(idx) < 2)):
            merged[-1][1].extend(idx)
        else:
            merged.append([key, list(idx)])
    if len(merged) > 1 and merged[0][0] is None and len(merged[0][1]) < 2:
        first = merged.pop(0)
        merged[0][1][:0] = first[1]

    def decision(idx):
        matched = [labels[k] for k in idx if labels[k]]
        if 2 * len(matched) < len(idx):
            return ("delete",)
        true_class = Counter(c for _, c in matched).most_common(1)[0][0]
        votes: Counter = Counter()
        for k in idx:
            votes[int(dets[k].class_id)] += float(dets[k].score)
        return ("keep",) if votes.most_common(1)[0][0] == true_class else ("relabel", true_class)

    out: list[tuple[int, tuple]] = []
    for _, idx in merged:
        dec = decision(idx)
        if not out or out[-1][1] != dec:
            out.append((idx[0], dec))
    return out


def review_tracks(op: Operator, chain_of: dict, settings) -> dict:
    """Link the mission's boxes (``harvest.review.assign_tracks``), then, track by track, longest first,
    the track actions the truth asks for (split, delete, relabel), each through ``review.apply`` with
    the track's strip as its Seen. Returns what the tracks were as recorded (tracker_quality)."""
    from harvest.review import (
        assign_tracks,
        delete_track,
        mission_tracks,
        relabel_track,
        split_track,
        track_of,
    )
    from harvest.review.tracks import track_detections

    assign_tracks(op.store, settings)
    quality = tracker_quality(op.store.view(), op.truth, chain_of)
    listed = [t.track_id for t in mission_tracks(op.store.view()) if t.frames >= MIN_STRIP]

    def strip(track_id):
        view = op.store.view()
        track = track_of(view, track_id)
        dets = track_detections(view, track)
        return track, dets, op.show([b.frame_id for b in track.boxes], dets)

    for tid in listed:
        view = op.store.view()
        track = track_of(view, tid)
        if track is None or track.frames < MIN_STRIP:
            continue
        track, dets, _ = strip(tid)
        op.counts["strip"] += 1
        matches: dict[str, dict] = {}
        labels = []
        for d in dets:
            if d.frame_id not in matches:
                matches[d.frame_id] = truth_matches(view, d.frame_id, op.truth, chain_of, TRACK_IOU)
            labels.append(matches[d.frame_id].get(d.det_id))
        parts = plan_track(dets, labels)
        ids, current = [tid], tid
        for start, _ in parts[1:]:
            _, _, seen = strip(current)
            change = op.act(split_track, current, dets[start].frame_id, seen=seen, kind="split_track")
            current = change.event["new_track_id"]
            ids.append(current)
        for part, (_, dec) in zip(ids, parts, strict=True):
            if dec[0] == "keep":
                continue
            _, _, seen = strip(part)
            if dec[0] == "delete":
                op.act(delete_track, part, seen=seen, kind="delete_track")
            else:
                op.act(relabel_track, part, dec[1], op.taxonomy, seen=seen, kind="relabel_track")
    return quality


def tracker_quality(view, truth: dict, chain_of: dict) -> dict:
    """The tracks as linked, against the truth's objects (boxes matched at IoU 0.5): tracks, tracks of
    MIN_STRIP frames or more, tracks that hold boxes of two or more true objects (they need a split),
    and how many tracks one true object's boxes were broken into (mean, max over the objects matched)."""
    from harvest.review import mission_tracks

    tracks = mission_tracks(view)
    match: dict[str, tuple[int, int]] = {}
    for fid in {b.frame_id for t in tracks for b in t.boxes}:
        match.update(truth_matches(view, fid, truth, chain_of, IOU))
    per_object: dict[int, set] = {}
    needs_split = 0
    for t in tracks:
        objects = {match[b.det_id][0] for b in t.boxes if b.det_id in match}
        needs_split += len(objects) >= 2
        for o in objects:
            per_object.setdefault(o, set()).add(t.track_id)
    broken = [len(v) for v in per_object.values()]
    return {"tracks": len(tracks), "tracks_min_strip": sum(t.frames >= MIN_STRIP for t in tracks),
            "boxes": sum(len(t.boxes) for t in tracks), "needed_split": needs_split,
            "objects_matched": len(broken), "broken_into_mean": float(np.mean(broken)) if broken else 0.0,
            "broken_into_max": max(broken, default=0)}


# --- the oracle, the labels, one way's run ------------------------------------------------------------


def frame_order(view) -> list[list[str]]:
    """The mission's sequences (harvest.review.tracks.sequences: near-identical groups in order), then
    each frame with no group alone."""
    from harvest.review.tracks import sequences

    seqs = [[f.frame_id for f in frames] for frames in sequences(view).values()]
    grouped = {fid for s in seqs for fid in s}
    return seqs + [[f.frame_id] for f in view.frames() if f.frame_id not in grouped]


def truth_objects(view, truth: dict) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The true boxes linked into objects along each sequence (``chains``): frame_id -> object ids of its
    true boxes, and frame_id -> the camera motion from the frame before (the truth's)."""
    chain_of, motion = {}, {}
    base = 0
    for seq in frame_order(view):
        frames = [truth.get(fid, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64))) for fid in seq]
        ids, shifts = chains(frames)
        for fid, i, s in zip(seq, ids, shifts, strict=True):
            chain_of[fid], motion[fid] = i + base, s
        base += 1 + max((int(i.max()) for i in ids if len(i)), default=0)
    return chain_of, motion


def object_motion(view, truth: dict, chain_of: dict) -> dict:
    """How far the true objects move between consecutive frames (their centres, in px), beside their size:
    an IoU tracker with no motion compensation links a box only while it moves less than its size."""
    steps, sizes = [], []
    for seq in frame_order(view):
        for prev, fid in zip(seq, seq[1:], strict=False):
            (pb, _), (cb, _) = truth.get(prev, (np.zeros((0, 4)), None)), truth.get(fid, (np.zeros((0, 4)), None))
            for j, c in enumerate(chain_of.get(fid, [])):
                i = np.flatnonzero(chain_of.get(prev, np.zeros(0)) == c)
                if len(i):
                    steps.append(float(np.linalg.norm(centres(cb[j:j + 1]) - centres(pb[i[0]:i[0] + 1]))))
                    sizes.append(float((cb[j, 2:] - cb[j, :2]).max()))
    if not steps:
        return {}
    steps_a, sizes_a = np.asarray(steps), np.asarray(sizes)
    return {"step_px_median": float(np.median(steps_a)), "step_px_max": float(steps_a.max()),
            "size_px_median": float(np.median(sizes_a)), "steps_over_size": float(np.mean(steps_a > sizes_a))}


def oracle(view, truth: dict, chain_of: dict, motion: dict, costs: dict) -> dict:
    """The truth's own chains of repeated mistakes fixed once, on the frames as recorded: each frame is
    accepted and its moves made (a box's place differs frame to frame); a true object relabelled in
    several frames is relabelled once; a false box that persists (the model's unmatched boxes linked
    along the sequence under the truth's camera motion) is deleted once; a true object missed in
    several frames is drawn once and its other frames confirmed once."""
    from harvest import review
    from harvest.evaluate.operator import plan_frame

    counts = {"accept": 0, "move": 0, "relabel": 0, "delete": 0, "add": 0, "confirm_proposals": 0}
    for seq in frame_order(view):
        relabelled, missed, false = set(), {}, []
        for fid in seq:
            gt_boxes, gt_classes = truth.get(fid, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64)))
            dets = review.open_boxes(view, fid)
            boxes = np.array([list(d.box) for d in dets], dtype=np.float64).reshape(-1, 4)
            plan = plan_frame(boxes, [int(d.class_id) for d in dets], gt_boxes, gt_classes)
            counts["accept"] += 1
            counts["move"] += len(plan["move"])
            relabelled |= {int(chain_of[fid][g]) for _, g in plan["relabel"]}
            for g in plan["add"]:
                missed[int(chain_of[fid][g])] = missed.get(int(chain_of[fid][g]), 0) + 1
            false.append((boxes[plan["delete"]], np.zeros(len(plan["delete"]), dtype=np.int64)))
        counts["relabel"] += len(relabelled)
        counts["add"] += len(missed)
        counts["confirm_proposals"] += sum(n >= 2 for n in missed.values())
        ids, _ = chains(false, shifts=[motion[fid] for fid in seq])
        counts["delete"] += len({int(i) for a in ids for i in a})
    return {"counts": counts, "actions": sum(counts.values()),
            "seconds": float(sum(costs[k] * v for k, v in counts.items()))}


def label_figures(view, truth: dict, op: Operator | None) -> dict:
    """The exported labels (``harvest.dataset.export.label_boxes`` of reviewed frames) against the truth:
    class-aware precision and recall at IoU 0.5, and labels no person saw (a label whose box and class
    were in no Seen the operator passed)."""
    from harvest.dataset.export import label_boxes
    from harvest.types import FrameStatus

    tp = labels = objects = unseen = unreviewed = 0
    for f in view.frames():
        gt_boxes, gt_classes = truth.get(f.frame_id, (np.zeros((0, 4)), np.zeros(0, dtype=np.int64)))
        objects += len(gt_boxes)
        if f.status != FrameStatus.REVIEWED:
            unreviewed += 1
            continue
        dets = label_boxes(view, f.frame_id)
        labels += len(dets)
        for c in {int(d.class_id) for d in dets}:
            mine = [d.box for d in dets if int(d.class_id) == c]
            tp += len(_pairs(mine, gt_boxes[gt_classes == c]))
        if op is not None:
            unseen += sum(box_key(d) not in op.seen.get(d.det_id, ()) for d in dets)
    return {"labels": labels, "objects": objects, "true_positives": tp, "precision": tp / max(1, labels),
            "recall": tp / max(1, objects), "labels_no_person_saw": unseen, "frames_unreviewed": unreviewed}


class GreyFrames:
    """The originals as grey pixels for ``harvest.review.carry`` (its ``decoded``), each decoded once a
    run (an original's file name is its sha256: every copy of a mission shares them)."""

    def __init__(self):
        self.frames: dict[str, np.ndarray] = {}

    def __call__(self, path) -> np.ndarray:
        import cv2

        from harvest.media import open_upright

        name = Path(path).name
        if name not in self.frames:
            self.frames[name] = cv2.cvtColor(np.asarray(open_upright(path)), cv2.COLOR_RGB2GRAY)
        return self.frames[name]


def run_way(way: str, recorded_root: Path, work: Path, truth: dict, taxonomy, costs: dict, *, settings=None,
            decoded=None) -> dict:
    """One way of review on a fresh copy of a recorded mission: ``frame`` (frame by frame, as today) or
    ``track`` (track actions, then frame by frame with each drawn box carried)."""
    store = fresh(recorded_root, work)
    view = store.view()
    chain_of, _ = truth_objects(view, truth)
    op = Operator(store, truth, taxonomy)
    t0 = time.perf_counter()
    quality = review_tracks(op, chain_of, settings) if way == "track" else None
    for seq in frame_order(store.view()):
        for fid in seq:
            review_frame(op, fid, carry=way == "track", decoded=decoded)
    out = {"counts": dict(op.counts), "actions": op.actions(), "seconds": op.seconds(costs), "carried": dict(op.carried),
           **label_figures(store.view(), truth, op), "wall_s": round(time.perf_counter() - t0, 2)}
    if quality is not None:
        out["tracker"] = quality
    shutil.rmtree(work, ignore_errors=True)
    return out


# --- an experiment: the camera's motion taken off, from the boxes -------------------------------------------


class BoxMotion:
    """Ultralytics' GMC hook (``tracker.gmc.apply(img, boxes)`` before the first association, then
    ``multi_gmc``) fed with the camera's motion estimated from the frames' own boxes (``camera_motion``
    on the centres of this frame's and the last frame's boxes): no image is read. BENCH ONLY: beside
    harvest.review.tracks' own compensation (OpenCV's phase correlation on the reduced frames), to
    see whether the boxes alone would do."""

    method = "boxes"

    def __init__(self):
        self.prev: np.ndarray | None = None

    def apply(self, img, boxes) -> np.ndarray:
        cur = centres(boxes) if len(boxes) else np.zeros((0, 2))
        m = camera_motion(self.prev, cur) if self.prev is not None and len(self.prev) and len(cur) else np.eye(2, 3)
        self.prev = cur
        return m

    def reset_params(self) -> None:
        self.prev = None


def link_with_motion(frames, settings, pixels=None):
    """harvest.review.tracker.link with BoxMotion as BoT-SORT's camera motion compensation (the frames'
    pixels, ``pixels``, are not read)."""
    from harvest.review.tracker import link

    return link(frames, settings, motion=BoxMotion())


class WithMotion:
    """While active, harvest.review.assign_tracks links through ``link_with_motion`` (BoT-SORT only)."""

    def __enter__(self):
        from harvest.review import tracks

        self.saved = tracks.link
        tracks.link = link_with_motion

    def __exit__(self, *exc):
        from harvest.review import tracks

        tracks.link = self.saved


# --- the run ----------------------------------------------------------------------------------------

GRID = {"kind": ("bytetrack", "botsort", "ocsort"), "high": (0.1, 0.2), "new": (0.1, 0.25), "match": (0.7, 0.8, 0.9),
        "buffer": (5, 30)}
"""The trackers' settings tried on the val half (low stays 0.05, under every recorded score; fuse_score
stays off, harvest's default: with it a box under 0.2 can match nothing at match 0.8)."""
BEFORE = {"kind": "bytetrack", "gmc": "none"}
"""The tracker harvest linked with before the camera's motion was compensated (reported beside the choice)."""
MOTION_GRID = {"kind": ("botsort",), "high": (0.1,), "new": (0.1, 0.25), "match": (0.7, 0.8, 0.9), "buffer": (5, 30)}
"""The bench-only experiment's settings (BoT-SORT, whose Kalman state the GMC hook warps as it should)."""


def configs(grid: dict, motion: bool) -> list[dict]:
    import itertools

    from harvest.review import TrackerSettings

    out = []
    for values in itertools.product(*grid.values()):
        s = TrackerSettings(**dict(zip(grid, values, strict=True)))
        out.append({"settings": s, "motion": motion, "name": name_of(s, motion)})
    return out


def name_of(s, motion: bool = False) -> str:
    return (f"{s.kind} high {s.high} new {s.new} match {s.match} buffer {s.buffer}"
            + (" + camera motion from the boxes (bench only)" if motion else ""))


def by_track(cfg: dict, root: Path, work: Path, truth, taxonomy, costs, decoded) -> dict:
    from contextlib import nullcontext

    with WithMotion() if cfg["motion"] else nullcontext():
        return run_way("track", root, work, truth, taxonomy, costs, settings=cfg["settings"], decoded=decoded)


def groups_check(root: Path, videos: dict[str, str]) -> dict:
    """Which near-identical groups (Frame.group, harvest.likeness) the recording gave its frames: one per
    video is what harvest.review.tracks needs to link a video's frames."""
    from harvest.store import MissionStore

    view = MissionStore.open(root).view()
    per_group: dict[str, dict] = {}
    for f in view.frames():
        video = videos.get(Path(f.source_names[0]).name, "?")
        g = per_group.setdefault(f.group or "(none)", {"frames": 0, "videos": set()})
        g["frames"] += 1
        g["videos"].add(video)
    one_each = all(len(g["videos"]) == 1 for g in per_group.values()) and \
        len(per_group) == len({v for g in per_group.values() for v in g["videos"]})
    return {"groups": {k: {"frames": g["frames"], "videos": sorted(g["videos"])} for k, g in per_group.items()},
            "one_group_per_video": one_each}


def saving_share(frame_s: float, way_s: float, oracle_s: float) -> float | None:
    """The way's saving in operator seconds over frame by frame, as a share of the oracle's."""
    best = frame_s - oracle_s
    return (frame_s - way_s) / best if best > 0 else None


SEQUENCES = {
    "a": "(a) held-out part, 31 frames (13925-13955), bundled model",
    "b": "(b) held-out + new-mission video frames, 64 frames, model A",
    "c": "(c) the whole video, 101 frames, bundled model (70 of them in its training)",
}


def main(argv=None) -> int:
    import argparse
    from dataclasses import replace

    from loop_operator import truth_of

    from harvest.classes import load_taxonomy
    from harvest.model.sds_split import COCO, SDS
    from harvest.onboard import RecordOptions
    from harvest.resources import REAL_WEIGHTS
    from harvest.review import DEFAULT_TRACKER
    from harvest.store import MissionStore

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "track_review.json")
    p.add_argument("--workdir", type=Path, help="scratch folder (default: a temporary one, removed)")
    p.add_argument("--quick", action="store_true", help="one setting per tracker on val (a smoke run)")
    a = p.parse_args(argv)
    if not SDS.is_dir() or not COCO.is_file():
        print(f"error: {SDS} or {COCO}: the shared SeaDronesSee frames are missing", file=sys.stderr)
        return 2
    clock = Clock()
    taxonomy, costs = load_taxonomy(), cost_table()
    seq = sequence_frames()
    work = a.workdir or Path(tempfile.mkdtemp(prefix="harvest-bench-tracks-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        truth = truth_of(MissionStore.open(truth_mission(sorted(set(seq["whole"] + seq["new_video"])), clock)).view())
        weights_a, train_min = model_a(clock)
        rec_c = recorded(seq["whole"], REAL_WEIGHTS, RecordOptions(), taxonomy, clock, "bundled-whole")
        rec_b = recorded(seq["held+new"], weights_a, RecordOptions(tile=640, tile_imgsz=IMGSZ), taxonomy, clock,
                         "A-held+new")
        roots = {"a": subset(rec_c, work / "rec" / "a", set(seq["held"])).root, "b": rec_b, "c": rec_c}
        halves = {}
        for half in ("val", "test"):
            for label, src in (("bundled", rec_c), ("A", rec_b)):
                halves[f"{half} {label}"] = subset(src, work / "rec" / f"{half}-{label}", set(seq[half])).root
        groups = {k: groups_check(r, seq["videos"]) for k, r in roots.items()}
        for k, g in groups.items():
            clock(f"groups of {k}: " + ", ".join(f"{n[:8]} {v['frames']} frames of {'/'.join(v['videos'])}"
                                                 for n, v in g["groups"].items())
                  + ("" if g["one_group_per_video"] else "  <- NOT one group per video"))
        decoded = GreyFrames()
        runs = 0

        def run(way, root, cfg=None):
            nonlocal runs
            runs += 1
            w = work / f"run-{runs}"
            if way == "frame":
                return run_way("frame", root, w, truth, taxonomy, costs)
            return by_track(cfg, root, w, truth, taxonomy, costs, decoded)

        def baselines(root):
            view = MissionStore.open(root).view()
            chain_of, motion = truth_objects(view, truth)
            return {"frame": run("frame", root), "oracle": oracle(view, truth, chain_of, motion, costs),
                    "objects": object_motion(view, truth, chain_of)}

        # 1. the tracker's settings, chosen on the val half (both models' recordings of it)
        grid = ({k: v[:1] for k, v in GRID.items()} | {"kind": GRID["kind"]}) if a.quick else GRID
        motion_grid = {k: v[:1] for k, v in MOTION_GRID.items()} if a.quick else MOTION_GRID
        candidates = configs(grid, False)
        default = {"settings": DEFAULT_TRACKER, "motion": False, "name": name_of(DEFAULT_TRACKER)}
        before_s = replace(DEFAULT_TRACKER, **BEFORE)
        before = {"settings": before_s, "motion": False, "name": name_of(before_s)}
        for cfg in (default, before):
            if cfg["name"] not in {c["name"] for c in candidates}:
                candidates.append(cfg)
        candidates += configs(motion_grid, True)
        val_base = {m: baselines(halves[f"val {m}"]) for m in ("bundled", "A")}
        clock(f"val half: frame by frame {sum(b['frame']['seconds'] for b in val_base.values()):.0f} s, oracle "
              f"{sum(b['oracle']['seconds'] for b in val_base.values()):.0f} s (both models); "
              f"{len(candidates)} tracker settings to try")
        val = {}
        for k, cfg in enumerate(candidates):
            val[cfg["name"]] = {m: run("track", halves[f"val {m}"], cfg) for m in ("bundled", "A")}
            if k % 12 == 11 or k == len(candidates) - 1:
                clock(f"val half: {k + 1} of {len(candidates)} settings tried")

        def val_score(cfg):
            """Operator seconds on the val half (both models); of settings that tie, the fewest changed from
            harvest's default, then the least broken tracks, then the grid's order (deterministic)."""
            r = val[cfg["name"]]
            changed = sum(getattr(cfg["settings"], k) != getattr(DEFAULT_TRACKER, k) for k in GRID)
            return (sum(x["seconds"] for x in r.values()), changed,
                    round(sum(x["tracker"]["broken_into_mean"] for x in r.values()), 6))

        harvest_cfgs = [c for c in candidates if not c["motion"]]
        chosen = min(harvest_cfgs, key=val_score)
        best_kind = {k: min((c for c in harvest_cfgs if c["settings"].kind == k), key=val_score) for k in GRID["kind"]}
        best_motion = min((c for c in candidates if c["motion"]), key=val_score)
        clock(f"chosen on val: {chosen['name']} ({val_score(chosen)[0]:.0f} s; the default "
              f"{val_score(default)[0]:.0f} s); with the camera's motion: {best_motion['name']} "
              f"({val_score(best_motion)[0]:.0f} s)")

        # 2. reported on the test half
        reported = {c["name"]: c for c in [chosen, default, before, *best_kind.values(), best_motion]}
        test_base = {m: baselines(halves[f"test {m}"]) for m in ("bundled", "A")}
        test = {name: {m: run("track", halves[f"test {m}"], cfg) for m in ("bundled", "A")}
                for name, cfg in reported.items()}
        clock("test half: " + "; ".join(f"{n}: {sum(x['seconds'] for x in r.values()):.0f} s" for n, r in test.items())
              + f"; frame by frame {sum(b['frame']['seconds'] for b in test_base.values()):.0f} s")

        # 3. the three sequences, each way
        ways = {"by track": chosen, "by track, camera motion from the boxes (bench only)": best_motion}
        if chosen["name"] != default["name"]:
            ways["by track, harvest's default tracker"] = default
        if before["name"] not in (chosen["name"], default["name"]):
            ways["by track, ByteTrack without the camera's motion (harvest before it)"] = before
        sequences_out = {}
        for key, root in roots.items():
            base = baselines(root)
            out = {"frame by frame": base["frame"], "oracle": base["oracle"]}
            for way, cfg in ways.items():
                out[way] = {**run("track", root, cfg), "tracker_settings": cfg["name"]}
            f_s, o_s = out["frame by frame"]["seconds"], out["oracle"]["seconds"]
            for way in ways:
                r = out[way]
                r["saving_share_of_oracle"] = saving_share(f_s, r["seconds"], o_s)
                r["vs_frame_by_frame"] = r["seconds"] / max(1e-9, f_s)
            sequences_out[key] = {"label": SEQUENCES[key], "frames": MissionStore.open(root).view().counts()
                                  .get("frames"), "groups": groups[key], "true_objects": base["objects"], "ways": out}
            m = base["objects"]
            clock(f"{SEQUENCES[key]}: " + "; ".join(f"{w} {r['seconds']:.0f} s" for w, r in out.items())
                  + (f" (true objects move {m['step_px_median']:.0f} px a frame, median; max {m['step_px_max']:.0f}; "
                     f"size {m['size_px_median']:.0f} px; {m['steps_over_size']:.0%} of steps over the object's size)"
                     if m else ""))
        result = {
            "settings": {"cost_s": costs, "track_cost_s": TRACK_COST_S, "min_strip": MIN_STRIP, "iou": IOU,
                         "track_iou": TRACK_IOU, "grid": GRID, "motion_grid": MOTION_GRID, "quick": a.quick,
                         "model_a": {"weights": str(weights_a), "sha256": sha256(weights_a), "epochs": EPOCHS,
                                     "imgsz": IMGSZ, "seed": TRAIN_SEED, "train_minutes_this_run": round(train_min, 2)},
                         "bundled": {"weights": str(REAL_WEIGHTS), "sha256": sha256(REAL_WEIGHTS)},
                         "frames": {k: seq[k] for k in ("held", "held+new", "whole", "val", "test", "trained_on")}},
            "chosen": {"name": chosen["name"], "settings": vars_of(chosen["settings"]), "before": before["name"],
                       "differs_from_default": chosen["name"] != default["name"]},
            "val": {"baselines": val_base, "tracks": val},
            "test": {"baselines": test_base, "tracks": test},
            "sequences": sequences_out,
        }
        result["targets"] = targets(result)
        result["seconds"] = round(time.perf_counter() - clock.t0, 1)
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=2, default=str) + "\n")
        plot(result, a.out.with_suffix(".png"))
        clock(f"wrote {a.out} and {a.out.with_suffix('.png')}")
        print()
        print(table(result))
    finally:
        if a.workdir is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


def vars_of(s) -> dict:
    from dataclasses import asdict

    return asdict(s)


def targets(result: dict) -> dict:
    """The issue's targets, each a measured yes or no, for the chosen tracker (and beside it, the
    bench-only camera-motion variant)."""
    out = {}
    for way in ("by track", "by track, camera motion from the boxes (bench only)"):
        t = {}
        for key, s in result["sequences"].items():
            w, f = s["ways"][way], s["ways"]["frame by frame"]
            share = w["saving_share_of_oracle"]
            t[key] = {"saving_share_of_oracle": share, "at_least_70_percent": share is not None and share >= 0.7,
                      "vs_frame_by_frame": w["vs_frame_by_frame"],
                      "precision_within_0.01": abs(w["precision"] - f["precision"]) <= 0.01,
                      "recall_within_0.01": abs(w["recall"] - f["recall"]) <= 0.01,
                      "labels_no_person_saw": w["labels_no_person_saw"]}
        t["all_70_percent"] = all(v["at_least_70_percent"] for v in t.values())
        t["model_a_at_most_0.6x"] = t["b"]["vs_frame_by_frame"] <= 0.6
        t["precision_recall_within_0.01"] = all(v["precision_within_0.01"] and v["recall_within_0.01"]
                                                for k, v in t.items() if isinstance(v, dict))
        t["no_label_unseen"] = all(s["ways"][w]["labels_no_person_saw"] == 0
                                   for s in result["sequences"].values() for w in s["ways"] if w != "oracle")
        out[way] = t
    return out


def _fmt(v, spec=".2f") -> str:
    return "-" if v is None else format(v, spec)


def table(result: dict) -> str:
    lines = ["| sequence | way | actions | operator s | share of the oracle's saving | precision | recall | "
             "labels no person saw | tracks needing a split | tracks per true object (mean / max) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in result["sequences"].values():
        for way, r in s["ways"].items():
            tr = r.get("tracker")
            lines.append(
                f"| {s['label']} | {way} | {r['actions']} | {r['seconds']:.0f} | "
                f"{_fmt(r.get('saving_share_of_oracle'))} | {_fmt(r.get('precision'), '.3f')} | "
                f"{_fmt(r.get('recall'), '.3f')} | {r.get('labels_no_person_saw', '-')} | "
                + (f"{tr['needed_split']} | {tr['broken_into_mean']:.1f} / {tr['broken_into_max']} |" if tr else "- | - |"))
    lines += ["", "| tracker (val half: chosen there; test half: reported) | val s (bundled + A) | test s (bundled + A) "
              "| test: tracks per true object (mean, bundled / A) | test: tracks needing a split |",
              "| --- | --- | --- | --- | --- |"]
    vb, tb = result["val"]["baselines"], result["test"]["baselines"]
    for label, key in (("frame by frame", "frame"), ("oracle", "oracle")):
        lines.append(f"| {label} | {sum(b[key]['seconds'] for b in vb.values()):.0f} | "
                     f"{sum(b[key]['seconds'] for b in tb.values()):.0f} | - | - |")
    for name, r in result["test"]["tracks"].items():
        v = result["val"]["tracks"][name]
        mark = (" (chosen)" if name == result["chosen"]["name"] else
                " (harvest's default before this bench)" if name == result["chosen"].get("before") else "")
        lines.append(f"| {name}{mark} | {sum(x['seconds'] for x in v.values()):.0f} | "
                     f"{sum(x['seconds'] for x in r.values()):.0f} | "
                     f"{r['bundled']['tracker']['broken_into_mean']:.1f} / {r['A']['tracker']['broken_into_mean']:.1f} | "
                     f"{sum(x['tracker']['needed_split'] for x in r.values())} |")
    t = result["targets"]
    lines.append("")
    for way, v in t.items():
        shares = ", ".join(f"{k} {_fmt(v[k]['saving_share_of_oracle'])}" for k in ("a", "b", "c"))
        lines.append(f"{way}: >= 70 % of the oracle's saving on every sequence: {'yes' if v['all_70_percent'] else 'no'} "
                     f"({shares}); "
                     f"model A's recording <= 0.6x frame by frame: {'yes' if v['model_a_at_most_0.6x'] else 'no'} "
                     f"({v['b']['vs_frame_by_frame']:.2f}x); precision and recall within 0.01: "
                     f"{'yes' if v['precision_recall_within_0.01'] else 'no'}; no label unseen: "
                     f"{'yes' if v['no_label_unseen'] else 'no'}")
    return "\n".join(lines)


def plot(result: dict, path: Path) -> None:
    from harvest.evaluate.plots import plt_agg, save_figure

    plt = plt_agg()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1.2, 1]})
    seqs = list(result["sequences"])
    ways = list(result["sequences"][seqs[0]]["ways"])
    width = 0.8 / len(ways)
    for k, way in enumerate(ways):
        vals = [result["sequences"][s]["ways"][way]["seconds"] for s in seqs]
        bars = a1.bar(np.arange(len(seqs)) + (k - (len(ways) - 1) / 2) * width, vals, width, label=way)
        a1.bar_label(bars, fmt="%.0f", fontsize=7)
    a1.set_xticks(range(len(seqs)), [result["sequences"][s]["label"].split(",")[0] + "\n" +
                                     result["sequences"][s]["label"].split(", ")[-1] for s in seqs], fontsize=7)
    a1.set_ylabel("operator seconds (COST_S + strip / confirm costs)")
    a1.set_ylim(0, 1.5 * max(r["seconds"] for x in result["sequences"].values() for r in x["ways"].values()))
    a1.legend(fontsize=7, loc="upper left", ncol=2)
    a1.set_title("each sequence, each way", fontsize=9)
    names = list(result["test"]["tracks"])
    y = np.arange(len(names))
    for k, (half, colour) in enumerate((("val", "tab:blue"), ("test", "tab:orange"))):
        base = result[half]["baselines"]
        frame_s = sum(b["frame"]["seconds"] for b in base.values())
        share = [sum(x["seconds"] for x in result[half]["tracks"][n].values()) / frame_s for n in names]
        a2.barh(y + (k - 0.5) * 0.4, share, 0.4, color=colour,
                label=f"{half} half ({'chosen on' if half == 'val' else 'reported'})")
        a2.axvline(sum(b["oracle"]["seconds"] for b in base.values()) / frame_s, color=colour, ls=":", lw=1.2,
                   label=f"oracle, {half} half")
    a2.axvline(1.0, color="k", ls="--", lw=1, label="frame by frame")
    a2.set_yticks(y, [n.replace(" + camera motion from the boxes (bench only)", "\n+ motion (bench only)")
                      + (" (chosen)" if n == result["chosen"]["name"] else "") for n in names], fontsize=6)
    a2.set_xlabel("operator seconds by track / frame by frame (both models' recordings of the half)")
    a2.set_xlim(0, 1.15)
    a2.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.4, -0.14), ncol=3)
    a2.set_title("trackers: chosen on the val half, reported on the test half", fontsize=9)
    fig.suptitle("review by track vs frame by frame (SeaDronesSee NorthSea_Sat_Z30_DJI003)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    plt.close(fig)


if __name__ == "__main__":
    from harvest import children

    sys.exit(children.exit_code(main))
