"""The loop on real frames, measured end to end (issue 11, part 3): ``make loop``, never part of ``make test``.

On the shared SeaDronesSee frames (``../shared/realdata/seadronessee/val``, the folder
``harvest.model.sds`` uses, with its YOLO labels; research use only), in a scratch workspace:

1. **Split** the 160 frames by group into a seed set, a "new mission" and a held-out set (shares
   ``--shares``, default 0.4 / 0.3 / 0.3 of the frames). Groups come from the COCO metadata of the
   data (``coco/instances_val_subset.json``): a video's frames are cut where the frame number jumps
   by more than ``harvest.dataset.export.VIDEO_GAP``, then into clips of ``--clip`` consecutive frames (the
   101-frame North Sea video would otherwise be one group, two thirds of the data); the fixed-wing
   stills are cut into flights where two shots (by time) are more than ``harvest.model.sds_split.FLIGHT_GAP_S`` apart. The
   clips of one video go to the parts in contiguous runs along its timeline (the order of the parts
   along it drawn from the split seed), so a video crosses from one part to another at most twice
   and near-identical neighbouring frames seldom straddle parts; flights go whole to the part that
   lacks the most frames. The split is fixed (``--split-seed``, default 0) for every run.
2. **Model A**: ``harvest ingest`` the seed frames with their labels (jetski -> boat,
   life_saving_appliances -> buoy), ``harvest export --tile 640`` (the ``tiles-320`` recipe of
   ``harvest.model.sds.RECIPES``) and ``harvest train`` from ``models/harvest-demo.pt`` at
   ``--imgsz`` (320) for ``--epochs`` (12).
3. **Record** the new-mission frames (no labels) with model A at conf 0.1, tiled as the recipe
   records (tiles of 640 at ``--imgsz`` plus the whole frame at 640), merged with the default box rule,
   through ``harvest.onboard.run.record``.
4. **The operator**, simulated from the new mission's ground truth through the real
   ``harvest.review`` actions on the recorded mission, frame by frame: open merged boxes and ground
   truth are paired one-to-one, greedily by IoU (highest first, any class). A pair with IoU >= 0.5 of
   the same class is accepted as it is, of another class relabelled; a pair with IoU in [0.1, 0.5) is
   moved onto the true box (and relabelled when the class is wrong); an unpaired prediction is
   deleted; an unpaired true box is drawn (``add_box``); then ``accept_frame``. A moved and
   relabelled box counts one move and one relabel: corrections = relabels + moves + deletes + adds.
   The same counts (counted only, not applied) for the raw boxes as if each were a box to review
   (no merge) and for every merge box rule (the stored raw boxes merged again with
   ``harvest.merge.filter.merge_boxes(box=rule)``): the corrections the merge saves, or costs.
5. **Model B**: ``harvest export`` the seed mission and the corrected mission together (same recipe)
   and ``harvest train`` as for A.
6. **Evaluate** A and B on the held-out part's test half (``heldout_parts``: 28 frames at the default
   split; the recording's tile size and box rule were chosen on the other half, not on these) and, beside it,
   on the whole held-out part, with ``harvest evaluate`` (tiled as recorded): mAP50,
   AP50 per class, the class-aware recall at conf 0.1 after the merge, the objects found (any class,
   IoU 0.5) after the merge with the default box rule, and the merge study at conf 0.1.

Seeds: ``--seeds 0 1`` are *training* seeds (Ultralytics' seed for A and B, and so the recording and
the corrections, which depend on A). The split and the exports' train/val split stay fixed, so the
spread across seeds is the training noise that B's gain over A must beat. The JSON has each seed's
figures and the mean, standard deviation and range across seeds; the verdict "B beats A beyond
seed noise" needs B - A > 0 on every seed and a mean gain larger than the range of A and of B.

Output: ``bench/results/loop_real.json`` (``--out``), ``bench/results/loop_real.png`` (mAP50 of A and
B per seed; corrections per frame with and without the merge), a Markdown table on stdout.

Budget (2 CPU cores): with split seed 0 the parts are 57 / 52 / 51 frames (383 / 323 / 250
objects), and a measured 1-epoch run of every step took 4.5 minutes: A (57 frames) 0.8 min, B (109
frames) 1.2 min, recording the new mission 30 s, the review 40 s, evaluating A and B 60 s. The default
run (12 epochs, two seeds) took 25 minutes (1,510 s) alone on the cores: A 4.1-4.2 min and B 6.6-6.9
min of training per seed (36 minutes beside another job). Smoke run of every step (under a minute): ``--epochs 1 --seeds 0 --limit-frames 12``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("YOLO_OFFLINE", "true")
os.environ.setdefault("YOLO_AUTOINSTALL", "false")
os.environ.setdefault("YOLO_CONFIG_DIR", str(ROOT / ".yolo"))

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the operator, beside this file

from loop_operator import (  # noqa: E402
    KINDS,
    check_reviewed,
    count_without_review,
    review_mission,
    truth_of,
)

from harvest import children  # noqa: E402
from harvest.model.sds import CLASS_MAP, NAMES, RECIPES, harvest  # noqa: E402
from harvest.model.sds_split import (  # noqa: E402
    COCO,
    PARTS,
    SDS,
    SHARES,
    frame_groups,
    heldout_parts,
    limit_part,
    part_names,
    split_parts,
    write_part,
)

RESULTS = ROOT / "bench" / "results"
RECIPE = RECIPES["tiles-320"]
DEMO = ROOT / "models" / "harvest-demo.pt"


# --- the run ----------------------------------------------------------------------------------------


class Clock:
    def __init__(self):
        self.t0 = time.perf_counter()

    def __call__(self, msg: str) -> None:
        print(f"[{time.perf_counter() - self.t0:7.1f}s] {msg}", flush=True)


def export_and_train(ws: Path, missions: list[str], work: Path, name: str, a, seed: int,
                     split_seed: int | None = None) -> tuple[Path, float]:
    """Export the missions (train/val split seed ``split_seed``, else ``a.split_seed``) and train on it."""
    export = work / f"export-{name}"
    harvest("export", "--mission", *missions, "--workspace", ws, "--out", export, "--val", "0.2",
            "--seed", a.split_seed if split_seed is None else split_seed, "--force", "--quiet", *RECIPE["export"])
    t0 = time.perf_counter()
    harvest("train", export, "--model", DEMO, "--epochs", a.epochs, "--imgsz", a.imgsz, "--seed", seed,
            "--out-dir", work / "models", "--name", name, "--quiet")
    return work / "models" / f"{name}.pt", (time.perf_counter() - t0) / 60


def infer_args(imgsz: int) -> list[str]:
    """The recipe's inference settings (tiles of 640 at the training size, plus the whole frame)."""
    args = list(RECIPE["infer"])
    args[args.index("--tile-imgsz") + 1] = str(imgsz)
    return args


def model_figures(report: dict, weights: Path) -> dict:
    from harvest.merge.box_rules import DEFAULT_BOX_RULE

    m = report["models"][str(weights)]
    geometry = {g["rule"]: g for g in m["merge_geometry"] if g["size"] == "all"}
    found = geometry[DEFAULT_BOX_RULE]["found_after"]
    return {
        "map50": m["map50"], "map50_95": m["map50_95"],
        "precision": m["precision"], "recall_class_aware": m["recall"],
        "found_after_merge": found, "recall_after_merge": found / max(1, report["objects"]),
        "ap50": {r["name"]: {"ap50": r["ap50"], "objects": r["n_gt"]} for r in m["classes"] if r["n_gt"]},
        "merge_geometry": {rule: {k: g.get(k) for k in ("found_before", "found_after", "lost", "lost_joined", "lost_geometry",
                                                      "duplicates_per_object",
                                                      "mean_iou")} for rule, g in geometry.items()},
        "merge_study_conf_0.1": [r for r in m["merge_study"] if r["conf"] == 0.1],
        "best_threshold": m["best_threshold"],
    }


def run_seed(seed: int, ws: Path, work: Path, parts: dict[str, Path], taxonomy, a, clock) -> dict:
    from harvest.onboard.recorder import RecordOptions
    from harvest.onboard.run import RecordRun, record
    from harvest.store import MissionStore

    work = work / f"seed-{seed}"
    clock(f"seed {seed}: model A: export the seed mission (tiles 640) and train {a.epochs} epochs at {a.imgsz}")
    weights_a, minutes_a = export_and_train(ws, ["seed"], work, f"A-{seed}", a, seed)
    clock(f"seed {seed}: model A trained in {minutes_a:.1f} min; recording the new mission with it (tiled)")
    mission = f"new-{seed}"
    root = ws / "missions" / mission
    t0 = time.perf_counter()
    store, summary = record(RecordRun(str(parts["new"] / "images"), root, model=weights_a),
                            RecordOptions(conf=0.1, imgsz=640, tile=640, tile_imgsz=a.imgsz), taxonomy)
    record_s = time.perf_counter() - t0
    clock(f"seed {seed}: recorded: {summary.line()}; the operator reviews it")
    truth = truth_of(MissionStore.open(ws / "missions" / "new-truth").view())
    counted = count_without_review(store, truth, taxonomy)
    t0 = time.perf_counter()
    rows = review_mission(store, truth, taxonomy)
    review_s = time.perf_counter() - t0
    applied = {k: sum(r[k] for r in rows) for k in ("accept", *KINDS, "corrections", "boxes", "objects")}
    applied["frames"] = len(rows)
    applied["per_frame"] = applied["corrections"] / max(1, len(rows))
    after = check_reviewed(store, truth)
    clock(f"seed {seed}: reviewed {len(rows)} frames in {review_s:.1f} s: {applied['corrections']} corrections "
          f"({', '.join(f'{applied[k]} {k}' for k in KINDS)}), {counted['none']['corrections']} without the merge; "
          f"after review {after}")
    clock(f"seed {seed}: model B: export seed + corrected mission and train")
    weights_b, minutes_b = export_and_train(ws, ["seed", mission], work, f"B-{seed}", a, seed)
    clock(f"seed {seed}: model B trained in {minutes_b:.1f} min; evaluating A and B on the held-out frames")
    reports = evaluate_heldout([weights_a, weights_b], ws, work / "eval", a.imgsz)
    report = reports["test"]
    res = {"seed": seed, "train_minutes": {"A": round(minutes_a, 2), "B": round(minutes_b, 2)},
           "record_seconds": round(record_s, 1), "recorded": {"frames": summary.frames, "raw": summary.raw,
                                                              "merged": summary.merged},
           "review": {"applied": applied, "per_frame_rows": rows, "after": after, "counted": counted,
                      "remerge_matches_recording": counted[store_rule(store)]["boxes"] == applied["boxes"]},
           "heldout": {half: {"frames": r["frames"], "objects": r["objects"]} for half, r in reports.items()},
           "A": model_figures(report, weights_a), "B": model_figures(report, weights_b),
           "whole_heldout": {"A": model_figures(reports["all"], weights_a), "B": model_figures(reports["all"], weights_b)}}
    clock(f"seed {seed}: mAP50 A {res['A']['map50']:.3f}, B {res['B']['map50']:.3f}; recall after merge "
          f"A {res['A']['recall_after_merge']:.3f}, B {res['B']['recall_after_merge']:.3f}")
    return res


HELDOUT_MISSIONS = {"test": "heldout-test", "all": "heldout"}
"""Where A and B are scored: the held-out part's test half (``harvest.model.sds_split.heldout_parts``;
the recording's tile size and box rule were chosen on its val half, not on the test half) and,
beside it, the whole held-out part (val + test) as earlier runs reported it."""


def ingest_heldout(ws: Path, work: Path, part_of: dict[str, str], groups: dict, limit: int | None = None) -> dict[str, int]:
    """Ingest the held-out part whole (``heldout``) and its test half (``heldout-test``) with their
    labels, each at most ``limit`` frames (smoke runs); returns frames per mission."""
    half = heldout_parts(part_of, groups)
    names = part_names(part_of, "heldout")
    test = limit_part([n for n in names if half.get(n) == "test"], groups, limit)
    out = {}
    for mission, files in ((HELDOUT_MISSIONS["all"], limit_part(names, groups, limit)), (HELDOUT_MISSIONS["test"], test)):
        part = write_part(files, work / "parts" / mission)
        harvest("ingest", part, "--mission", mission, "--workspace", ws, "--quiet", "--names", NAMES,
                "--class-map", CLASS_MAP)
        out[mission] = len(files)
    return out


def evaluate_heldout(weights: list[Path], ws: Path, out: Path, imgsz: int) -> dict[str, dict]:
    """``harvest evaluate`` of every model on each of ``HELDOUT_MISSIONS`` (tiled as recorded): half -> report."""
    reports = {}
    for half, mission in HELDOUT_MISSIONS.items():
        harvest("evaluate", *(x for w in weights for x in ("--model", w)), "--mission", mission, "--workspace", ws,
                "--imgsz", "640", "--out", out / half, "--quiet", *infer_args(imgsz))
        reports[half] = json.loads((out / half / "report.json").read_text())
    return reports


def store_rule(store) -> str:
    from harvest.merge.box_rules import DEFAULT_BOX_RULE

    mission = store.view().mission or {}
    return mission.get("parameters", {}).get("merge", {}).get("box", DEFAULT_BOX_RULE)


def spread(values: list[float]) -> dict:
    return {"mean": statistics.fmean(values), "std": statistics.stdev(values) if len(values) > 1 else 0.0,
            "min": min(values), "max": max(values), "range": max(values) - min(values), "values": values}


def summarise(runs: list[dict]) -> dict:
    a = [r["A"]["map50"] for r in runs]
    b = [r["B"]["map50"] for r in runs]
    gain = [y - x for x, y in zip(a, b, strict=True)]
    out = {"map50_A": spread(a), "map50_B": spread(b), "map50_gain": spread(gain),
           "recall_after_merge_A": spread([r["A"]["recall_after_merge"] for r in runs]),
           "recall_after_merge_B": spread([r["B"]["recall_after_merge"] for r in runs]),
           "corrections_per_frame": {k: spread([r["review"]["counted"][k]["per_frame"] for r in runs])
                                     for k in runs[0]["review"]["counted"]}}
    if len(runs) < 2:
        out["b_beats_a_beyond_noise"] = None
        out["verdict"] = "one seed: no seed-to-seed noise to compare with"
    else:
        noise = max(out["map50_A"]["range"], out["map50_B"]["range"])
        beats = min(gain) > 0 and statistics.fmean(gain) > noise
        out["b_beats_a_beyond_noise"] = beats
        judged = ("B beats A beyond the seed noise" if beats else "B beats A on every seed, within the seed noise"
                  if min(gain) > 0 else "B does not beat A on every seed")
        out["verdict"] = (f"B - A = {statistics.fmean(gain):+.3f} mAP50 (per seed {', '.join(f'{g:+.3f}' for g in gain)}), "
                          f"seed-to-seed range of A or B {noise:.3f}: {judged}")
    return out


def plot(runs: list[dict], path: Path) -> None:
    from harvest.evaluate.plots import plt_agg, save_figure

    plt = plt_agg()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    x = np.arange(len(runs))
    for dx, key, label in ((-0.2, "A", "A (seed set)"), (0.2, "B", "B (seed + corrected mission)")):
        bars = a1.bar(x + dx, [r[key]["map50"] for r in runs], 0.4, label=label)
        a1.bar_label(bars, fmt="%.3f", fontsize=8)
    a1.set_xticks(x, [f"seed {r['seed']}" for r in runs])
    a1.set_ylabel("mAP50 on the held-out test half")
    a1.legend(fontsize=8)
    keys = list(runs[0]["review"]["counted"])
    bottom = np.zeros(len(keys))
    for kind in KINDS:
        v = np.array([statistics.fmean(r["review"]["counted"][k][kind] / max(1, r["review"]["counted"][k]["frames"])
                                       for r in runs) for k in keys])
        a2.bar(keys, v, bottom=bottom, label=kind)
        bottom += v
    a2.set_xticks(range(len(keys)), ["no merge" if k == "none" else k for k in keys])
    a2.set_ylabel("operator corrections per frame (mean over seeds)")
    a2.legend(fontsize=8)
    fig.suptitle("the loop on real frames (SeaDronesSee)")
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    plt.close(fig)


def table(result: dict) -> str:
    runs = result["runs"]
    lines = ["| seed | mAP50 A | mAP50 B | B - A | recall after merge A | B | corrections/frame merged | no merge "
             "| whole held-out: mAP50 A / B |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in runs:
        c, whole = r["review"]["counted"], r.get("whole_heldout", {})
        lines.append(f"| {r['seed']} | {r['A']['map50']:.3f} | {r['B']['map50']:.3f} | "
                     f"{r['B']['map50'] - r['A']['map50']:+.3f} | {r['A']['recall_after_merge']:.3f} | "
                     f"{r['B']['recall_after_merge']:.3f} | {r['review']['applied']['per_frame']:.2f} | "
                     f"{c['none']['per_frame']:.2f} | "
                     + (f"{whole['A']['map50']:.3f} / {whole['B']['map50']:.3f} |" if whole else "- |"))
    s = result["summary"]
    lines.append(f"| mean ± sd | {s['map50_A']['mean']:.3f} ± {s['map50_A']['std']:.3f} | "
                 f"{s['map50_B']['mean']:.3f} ± {s['map50_B']['std']:.3f} | {s['map50_gain']['mean']:+.3f} | "
                 f"{s['recall_after_merge_A']['mean']:.3f} | {s['recall_after_merge_B']['mean']:.3f} | | | |")
    lines += ["", "| corrections (sum over seeds) | boxes | accept | relabel | move | delete | add | per frame |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for k in runs[0]["review"]["counted"]:
        tot = {f: sum(r["review"]["counted"][k][f] for r in runs) for f in ("frames", "boxes", "accept", *KINDS,
                                                                            "corrections")}
        lines.append(f"| {'no merge (raw boxes)' if k == 'none' else 'merge, ' + k} | {tot['boxes']} | "
                     f"{tot['accept']} | " + " | ".join(str(tot[f]) for f in KINDS)
                     + f" | {tot['corrections'] / max(1, tot['frames']):.2f} |")
    lines += ["", s["verdict"]]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="training seeds (default: 0 1)")
    p.add_argument("--split-seed", type=int, default=0, help="the split's seed, fixed across --seeds")
    p.add_argument("--shares", type=float, nargs=3, default=list(SHARES), metavar=("SEED", "NEW", "HELDOUT"))
    p.add_argument("--clip", type=int, default=10, help="video frames per group (default: %(default)s)")
    p.add_argument("--imgsz", type=int, default=RECIPE["imgsz"], help="training and tile inference size")
    p.add_argument("--limit-frames", type=int, help="at most N frames per part (smoke runs)")
    p.add_argument("--workdir", type=Path, help="scratch folder (default: a temporary one, removed unless --keep)")
    p.add_argument("--keep", action="store_true", help="keep the scratch folder")
    p.add_argument("--out", type=Path, default=RESULTS / "loop_real.json")
    a = p.parse_args(argv)
    if not SDS.is_dir() or not COCO.is_file():
        print(f"error: {SDS} or {COCO}: the shared SeaDronesSee frames are missing", file=sys.stderr)
        return 2
    from harvest.classes import load_taxonomy

    clock = Clock()
    work = a.workdir or Path(tempfile.mkdtemp(prefix="harvest-loop-real-"))
    if a.workdir is not None:
        shutil.rmtree(work / "ws", ignore_errors=True)
    work.mkdir(parents=True, exist_ok=True)
    taxonomy = load_taxonomy()
    try:
        groups = frame_groups(clip=a.clip)
        part_of = split_parts(groups, a.split_seed, a.shares)
        names = {part: limit_part(part_names(part_of, part), groups, a.limit_frames) for part in PARTS}
        parts = {part: write_part(names[part], work / "parts" / part) for part in PARTS}
        split = {part: {"frames": len(names[part]), "groups": len({groups[n]["group"] for n in names[part]}),
                        "objects": sum(len((SDS / "labels" / f"{Path(n).stem}.txt").read_text().splitlines())
                                       for n in names[part])} for part in PARTS}
        clock(f"split (seed {a.split_seed}): " + ", ".join(f"{k} {v['frames']} frames / {v['groups']} groups / "
                                                          f"{v['objects']} objects" for k, v in split.items()))
        ws = work / "ws"
        for mission, part in (("seed", "seed"), ("new-truth", "new")):
            harvest("ingest", parts[part], "--mission", mission, "--workspace", ws, "--quiet", "--names", NAMES,
                    "--class-map", CLASS_MAP)
        split["heldout_missions"] = ingest_heldout(ws, work, part_of, groups, a.limit_frames)
        clock(f"ingested seed, the new mission's ground truth and the held-out part ({split['heldout_missions']})")
        runs = [run_seed(seed, ws, work, parts, taxonomy, a, clock) for seed in a.seeds]
        result = {"settings": {"epochs": a.epochs, "seeds": a.seeds, "split_seed": a.split_seed, "shares": a.shares,
                               "clip": a.clip, "imgsz": a.imgsz, "limit_frames": a.limit_frames,
                               "recipe": "tiles-320", "export": RECIPE["export"], "infer": infer_args(a.imgsz),
                               "start_model": DEMO.name, "data": str(SDS)},
                  "split": {**split, "files": names}, "runs": runs, "summary": summarise(runs),
                  "seconds": round(time.perf_counter() - clock.t0, 1)}
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=2) + "\n")
        plot(runs, a.out.with_suffix(".png"))
        clock(f"wrote {a.out} and {a.out.with_suffix('.png')}")
        print()
        print(table(result))
    finally:
        if a.workdir is None and not a.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"scratch kept in {work}")
    return 0


if __name__ == "__main__":
    sys.exit(children.exit_code(main))  # SIGTERM or Ctrl-C: the harvest child stopped, the scratch removed
