"""Does the learned review order find the corrections sooner? ``make bench-order`` (issue 21), never part
of ``make test``.

On ``make loop``'s SeaDronesSee split (harvest.model.sds_split, split seed 0: seed 57 / new 52 / held-out
51 frames), in a scratch workspace:

1. **Model A**: the seed frames ingested with their labels, exported (tiles of 640) and trained from
   models/harvest-demo.pt at imgsz 320 for ``--epochs`` (as ``make loop``; ``--model-a`` reuses weights).
2. **Record** the new-mission frames with A (tiles of 640 at 320 plus the whole frame at 640, conf 0.1),
   and the seed frames too: the seed mission, reviewed by the simulated operator, is the workspace's
   "other mission" the learned order may learn from.
3. **The operator** (bench/loop_operator.py, the loop's) on each frame as recorded: the corrections it
   needs (relabel, move, delete, add) and the objects it holds. These do not depend on the order, so
   every order is scored from them; the learned order is *run*: after each frame it reviews through the
   real harvest.review actions, ``harvest.review.review_queue`` refits and picks the next.
4. **Orders**: as recorded; random (three seeds); today's heuristic (harvest.review.review_queue below MIN_REVIEWED); the
   learned order on this mission's reviews alone at several ``MIN_REVIEWED`` thresholds (the heuristic
   until then: how the threshold was chosen) and with the reviewed seed mission as well; the oracle (by
   the true number of corrections).
5. **The effort curve**: the share of all needed corrections found after 10, 25 and 50 % of the frames,
   each with a 95 % bootstrap interval over frames (the frames resampled, each order's ranking kept).
6. **Operator time** per confirmed label (every true object of a reviewed frame ends as a label) under
   ``COST_S``, after 10 / 25 / 50 % of the frames.
7. **The fit at 100,000 frames**: ``fit_order`` on 100,000 rows drawn from the reviewed frames' real
   features and corrections (the fit samples ``MAX_FIT_ROWS`` of them), median of 3, and the prediction
   over 100,000 frames.

8. **The model it buys** (``--b-seeds``, default 0 1; ``--b-seeds`` with no value skips it): model B
   trained as ``make loop`` trains it (tiles of 640, ``--epochs`` at 320 from the demo weights) on the
   seed part plus the first 25 % of the new mission reviewed in the learned order (with the reviewed
   seed mission), and again in random order (random order seed s with training seed s), each at every
   training seed; beside them B on the whole reviewed new mission (the first seed; ``make loop``
   trains it at more), and model A. The learned order's first seed is trained twice (``--no-b-repeat``
   skips it): the same frames and training seed, exported with the next split seed (``harvest export
   --seed``), so only the export's train/val split differs: how much B moves with the split alone.
   (It used to take a copy of the mission under another name, which changed the split while a group's
   key held the mission's name; the key is content-only now, so a name changes nothing.) All
   are scored with ``harvest evaluate`` on the held-out part's test half (``heldout_parts``; the tile
   size and box rule were not chosen on it) and on the whole held-out part: mAP50, class-aware recall
   at conf 0.1, and recall after the merge (any class, IoU 0.5). The verdict "learned beats random beyond the spread" needs every
   learned run above every random one on the test half's mAP50 and a mean gain larger than the
   seed-to-seed range of either and the run-to-run difference.

Output: ``bench/results/review_order.json`` and ``.png``, a Markdown table on stdout.

``--prior-only`` (issue 29; minutes, no training): the review-order prior of the bundled model
(models/harvest-sds.order.json, ``make prior``) on the held-out part's test half, the frames neither the
model nor its prior saw (``heldout_parts``: 28 frames at split seed 0). The half is recorded with the
bundled model as ``harvest record`` runs it, and each frame's needed corrections come from the operator
as above. Orders: the prior (``review_queue`` on the fresh mission: 0 reviewed frames), the heuristic
(``review_queue(..., prior=False)``), random (three seeds) and the oracle; for each, the share of the
corrections in the first 10 / 25 / 50 % of the frames with its 95 % bootstrap interval, and paired
intervals (harvest.evaluate.method_study.paired_interval: the same resampled frames for both orders) of
the prior minus the heuristic, minus random (the three seeds' mean) and minus 1.5x random. The prior's
order is the queue's first answer: with fewer than 20 reviewed frames (the whole half is 28, so at
least up to 50 %) the queue keeps the prior, and a reviewed frame leaves its group's queued frames'
priorities as they were (one reviewed instead of one ahead), so the order a reviewer would walk is
the same. Output: ``bench/results/review_order_prior.json`` and ``.png``.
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

from loop_operator import KINDS, frame_plan, review_frame, review_mission, truth_of  # noqa: E402
from loop_real import Clock, evaluate_heldout, export_and_train, ingest_heldout, model_figures  # noqa: E402

from harvest import children  # noqa: E402
from harvest.model.sds import CLASS_MAP, NAMES, harvest  # noqa: E402
from harvest.model.sds_split import (  # noqa: E402
    COCO,
    PARTS,
    SDS,
    SHARES,
    frame_groups,
    part_names,
    split_parts,
    write_part,
)

RESULTS = ROOT / "bench" / "results"
FRACTIONS = (0.10, 0.25, 0.50)

COST_S = {
    "add": 7.0,  # drawing a missed box by extreme clicking (Papadopoulos et al., "Extreme clicking for efficient
    #              object annotation", ICCV 2017: 7 s a box; 35 s the traditional way)
    "move": 4.0,  # moving or resizing a box
    "relabel": 1.5,
    "delete": 1.0,
    "accept": 1.0,  # accepting a frame (once per frame)
}
"""Operator seconds per action: the one cost model of this bench (change it here)."""


# --- the operator's needs, frame by frame -------------------------------------------------------------


def needs(store, truth) -> dict[str, dict]:
    """frame_id -> corrections per kind, their sum, and objects, of each frame as recorded."""
    view = store.view()
    out = {}
    for f in view.frames():
        _, plan, objects = frame_plan(view, f.frame_id, truth)
        counts = plan["counts"]
        out[f.frame_id] = {**{k: counts[k] for k in KINDS}, "corrections": sum(counts[k] for k in KINDS),
                           "objects": objects}
    return out


def learned_run(recorded: Path, work: Path, name: str, truth, taxonomy, others, min_reviewed: int) -> dict:
    """Review a copy of the recorded mission in the learned order, refitting after every frame."""
    from harvest.review import review_queue
    from harvest.store import MissionStore

    root = work / "ws" / "missions" / name
    shutil.rmtree(root, ignore_errors=True)
    shutil.copytree(recorded, root)
    store = MissionStore.open(root)
    order, reasons, learned_from, fit_s = [], [], None, []
    while True:
        t0 = time.perf_counter()
        items = review_queue(store, taxonomy, others=others, min_reviewed=min_reviewed, budget=1)
        fit_s.append(time.perf_counter() - t0)
        if not items:
            break
        item = items[0]
        if item.expected_corrections is not None and learned_from is None:
            learned_from = len(order)
        order.append(item.frame_id)
        reasons.append(item.reason)
        review_frame(store, item.frame_id, truth, taxonomy)
    return {"order": order, "reasons": reasons, "learned_from_frame": learned_from,
            "queue_seconds_median": statistics.median(fit_s)}


# --- the model it buys -----------------------------------------------------------------------------

RANDOM_SEEDS = (0, 1, 2)
"""The seeds of the random orders (and the model B seeds that can pair with them)."""
B_SHARE = 0.25
"""The share of the new mission reviewed (in the order's ranking) that model B is trained on."""
LEARNED = "learned, + seed mission reviewed"


def reviewed_first(recorded: Path, ws: Path, mission: str, order: list[str], share: float, truth, taxonomy) -> int:
    """A copy of the recorded mission in the workspace with the first ``share`` of ``order`` reviewed by
    the operator (only reviewed frames are exported); returns how many frames that is."""
    from harvest.store import MissionStore

    root = ws / "missions" / mission
    shutil.rmtree(root, ignore_errors=True)
    shutil.copytree(recorded, root)
    store = MissionStore.open(root)
    picked = order[:round(share * len(order))]
    for fid in picked:
        review_frame(store, fid, truth, taxonomy)
    return len(picked)


def model_b(ws: Path, work: Path, recorded: Path, weights_a: Path, orders: dict, truth, taxonomy, a, clock) -> dict:
    """Train B on seed + each order's first ``B_SHARE`` (and on the whole new mission), score all on the
    held-out halves."""
    split = a.split_seed
    plan = [("learned", LEARNED, B_SHARE, s, split) for s in a.b_seeds]
    plan += [("random", f"random (seed {s})", B_SHARE, s, split) for s in a.b_seeds]
    if a.b_repeat:  # the split alone: the next export split seed, the same frames and training seed
        plan.append(("learned, trained again", LEARNED, B_SHARE, a.b_seeds[0], split + 1))
    plan.append(("whole new mission", "as recorded", 1.0, a.b_seeds[0], split))  # make loop trains it at more seeds
    runs = []
    for k, (label, order_name, share, seed, split_seed) in enumerate(plan):
        name = f"B{k}-{label.split(',')[0].split()[0]}-{seed}"
        frames = reviewed_first(recorded, ws, name.lower(), orders[order_name]["order"], share, truth, taxonomy)
        clock(f"model B ({label}, training seed {seed}, split seed {split_seed}): seed part + {frames} frames of "
              f"the new mission ({order_name})")
        weights, minutes = export_and_train(ws, ["seed", name.lower()], work, name, a, seed, split_seed=split_seed)
        runs.append({"label": label, "order": order_name, "share": share, "seed": seed, "split_seed": split_seed,
                     "new_frames": frames, "weights": weights, "train_minutes": round(minutes, 2)})
    clock("evaluating A and every B on the held-out test half and the whole held-out part")
    reports = evaluate_heldout([weights_a, *(r["weights"] for r in runs)], ws, work / "eval-b", a.imgsz)
    keep = ("map50", "map50_95", "precision", "recall_class_aware", "recall_after_merge")

    def figures(w: Path) -> dict:
        return {half: {k: model_figures(rep, w)[k] for k in keep} for half, rep in reports.items()}

    for r in runs:
        r.update(figures(r.pop("weights")))
    out = {"share": B_SHARE, "model_a": figures(weights_a), "runs": runs,
           "heldout": {half: {"frames": rep["frames"], "objects": rep["objects"]} for half, rep in reports.items()}}
    out["verdict"] = b_verdict(runs)
    return out


def b_verdict(runs: list[dict], half: str = "test") -> dict:
    """Learned vs random at 25 %: beyond the spread, or not, on ``half``'s mAP50."""
    def map50(label):
        return [r[half]["map50"] for r in runs if r["label"] == label]

    learned, rand = map50("learned"), map50("random")
    again = [r[half]["map50"] for r in runs if r["label"] == "learned, trained again"]
    split_only = abs(again[0] - learned[0]) if again and learned else None  # same frames and seed, another split
    if not learned or not rand:
        return {"text": "not run"}
    if len(learned) < 2 and len(rand) < 2 and split_only is None:
        return {"half": half, "learned_map50": learned, "random_map50": rand, "beyond_spread": None,
                "text": "one run of each: no spread to compare the gain with"}
    spread = max(max(learned) - min(learned), max(rand) - min(rand), split_only or 0.0)
    gain = statistics.fmean(learned) - statistics.fmean(rand)
    beyond = min(learned) > max(rand) and gain > spread
    text = (f"B at 25 %, learned vs random order: mAP50 {statistics.fmean(learned):.3f} vs {statistics.fmean(rand):.3f} "
            f"({gain:+.3f}; learned {', '.join(f'{v:.3f}' for v in learned)}, random {', '.join(f'{v:.3f}' for v in rand)}); "
            f"spread (seed-to-seed range, or the split-only difference {'-' if split_only is None else f'{split_only:.3f}'}) "
            f"{spread:.3f}: " + ("learned beats random beyond the spread" if beyond else
                                 "learned does not beat random beyond the spread"))
    return {"half": half, "learned_map50": learned, "random_map50": rand, "split_only": split_only, "spread": spread,
            "gain": gain, "beyond_spread": beyond, "text": text}


def b_table(b: dict) -> str:
    lines = ["| model B trained on | training seed | new frames | mAP50 test half | recall test half "
             "| recall after merge test half | mAP50 whole held-out | train min |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    a = b["model_a"]
    lines.append(f"| model A (seed part only) | - | 0 | {a['test']['map50']:.3f} | {a['test']['recall_class_aware']:.3f} | "
                 f"{a['test']['recall_after_merge']:.3f} | {a['all']['map50']:.3f} | - |")
    for r in b["runs"]:
        what = f"seed + first 25 % in {r['order']}" if r["share"] < 1 else "seed + the whole new mission"
        if r["label"] == "learned, trained again":
            what += " (again, the next export split seed: only the train/val split differs)"
        lines.append(f"| {what} | {r['seed']} | {r['new_frames']} | {r['test']['map50']:.3f} | "
                     f"{r['test']['recall_class_aware']:.3f} | {r['test']['recall_after_merge']:.3f} | "
                     f"{r['all']['map50']:.3f} | {r['train_minutes']:.1f} |")
    return "\n".join(lines + ["", b["verdict"]["text"]])


# --- scores ---------------------------------------------------------------------------------------


def curve(order: list[str], need: dict[str, dict], fractions=FRACTIONS) -> dict[str, float]:
    total = sum(n["corrections"] for n in need.values())
    out = {}
    for f in fractions:
        k = round(f * len(order))
        out[f"{f:.2f}"] = sum(need[fid]["corrections"] for fid in order[:k]) / max(1, total)
    return out


def bootstrap(order: list[str], need: dict[str, dict], reps: int, seed: int = 0) -> dict[str, list[float]]:
    """95 % intervals of each share: frames drawn with replacement, in the order's ranking."""
    rng = np.random.default_rng(seed)
    rank = {fid: k for k, fid in enumerate(order)}
    ids = list(order)
    corr = np.array([need[f]["corrections"] for f in ids], dtype=np.float64)
    shares = {f"{f:.2f}": [] for f in FRACTIONS}
    for _ in range(reps):
        pick = rng.integers(0, len(ids), len(ids))
        pick = pick[np.argsort([rank[ids[i]] for i in pick], kind="stable")]
        c = corr[pick]
        total = max(1.0, c.sum())
        for f in FRACTIONS:
            shares[f"{f:.2f}"].append(c[:round(f * len(c))].sum() / total)
    return {k: [float(np.percentile(v, 2.5)), float(np.percentile(v, 97.5))] for k, v in shares.items()}


def operator_time(order: list[str], need: dict[str, dict]) -> dict[str, dict]:
    """Seconds per confirmed label, and corrections per operator minute, after each fraction."""
    out = {}
    for f in FRACTIONS:
        part = order[:round(f * len(order))]
        seconds = sum(COST_S["accept"] + sum(COST_S[k] * need[fid][k] for k in KINDS) for fid in part)
        labels = sum(need[fid]["objects"] for fid in part)
        corrections = sum(need[fid]["corrections"] for fid in part)
        out[f"{f:.2f}"] = {"seconds": seconds, "labels": labels, "seconds_per_label": seconds / max(1, labels),
                           "corrections_per_minute": 60 * corrections / max(1e-9, seconds)}
    return out


def fit_at_scale(stores, rows: int = 100_000) -> dict:
    from harvest.review.order import MAX_FIT_ROWS, fit_order, training_rows

    x, y = training_rows([s.view() for s in stores])
    rng = np.random.default_rng(0)
    pick = rng.integers(0, len(x), rows)
    big_x = x[pick] * rng.normal(1.0, 0.02, (rows, x.shape[1]))  # real rows, jittered: no two alike
    big_y = y[pick]
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        model = fit_order(big_x, big_y)
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    model.predict(big_x)
    return {"rows": rows, "from_reviewed_frames": len(x), "fit_rows": min(rows, MAX_FIT_ROWS),
            "fit_seconds_median_of_3": statistics.median(times), "fit_seconds": times,
            "predict_seconds": time.perf_counter() - t0}


# --- the run --------------------------------------------------------------------------------------


def plot(result: dict, path: Path,
         title: str = "review order on real frames (SeaDronesSee, new mission recorded with model A)") -> None:
    from harvest.evaluate.plots import plt_agg, save_figure

    plt = plt_agg()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    need = result["needs"]
    xs = np.linspace(0, 1, 53)
    for name, o in result["orders"].items():
        order = o["order"]
        total = max(1, sum(n["corrections"] for n in need.values()))
        cum = np.concatenate([[0], np.cumsum([need[f]["corrections"] for f in order])]) / total
        frac = np.arange(len(order) + 1) / len(order)
        a1.plot(frac, cum, label=name, lw=2.2 if name.startswith(("learned", "prior", "heuristic")) else 1.2,
                ls="--" if name.startswith("random") else "-")
    a1.plot(xs, xs, color="grey", lw=0.6)
    a1.set_xlabel("share of the mission's frames reviewed")
    a1.set_ylabel("share of all needed corrections found")
    a1.legend(fontsize=7)
    names = list(result["orders"])
    a2.barh(names, [result["orders"][n]["share"]["0.25"] for n in names],
            xerr=np.array([[result["orders"][n]["share"]["0.25"] - result["orders"][n]["interval"]["0.25"][0],
                            result["orders"][n]["interval"]["0.25"][1] - result["orders"][n]["share"]["0.25"]]
                           for n in names]).T)
    a2.set_xlabel("share of corrections found in the first 25 % (95 % bootstrap interval)")
    a2.tick_params(axis="y", labelsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    plt.close(fig)


def table(result: dict) -> str:
    lines = ["| order | 10 % | 25 % | 50 % | s per label at 25 % | corrections per minute at 25 % |",
             "| --- | --- | --- | --- | --- | --- |"]
    for name, o in result["orders"].items():
        cells = [f"{o['share'][k]:.2f} [{o['interval'][k][0]:.2f}, {o['interval'][k][1]:.2f}]" for k in o["share"]]
        t = o["operator_time"]["0.25"]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {t['seconds_per_label']:.2f} | "
                     f"{t['corrections_per_minute']:.1f} |")
    return "\n".join(lines)


# --- the prior alone, on the held-out test half ------------------------------------------------------


def ranks(order: list[str], frames: list[str]) -> np.ndarray:
    """Each of ``frames``' position in ``order``."""
    at = {fid: k for k, fid in enumerate(order)}
    return np.array([at[f] for f in frames], dtype=np.int64)


def resampled_share(rank: np.ndarray, corr: np.ndarray, sel: np.ndarray, fraction: float) -> float:
    """The share of the corrections of the resampled frames ``sel`` found in their first ``fraction``,
    the frames taken in the order's ranking (as :func:`bootstrap` does)."""
    c = corr[sel[np.argsort(rank[sel], kind="stable")]]
    return float(c[:round(fraction * len(c))].sum() / max(1.0, c.sum()))


def paired_shares(orders: dict, need: dict, a_name: str, b_names: list[str], reps: int, factor: float = 1.0) -> dict:
    """Paired 95 % intervals of a's share minus ``factor`` times the mean share of ``b_names`` at each
    fraction (the same resampled frames for all)."""
    from harvest.evaluate.method_study import paired_interval

    frames = list(need)
    corr = np.array([need[f]["corrections"] for f in frames], dtype=np.float64)
    ra = ranks(orders[a_name]["order"], frames)
    rb = [ranks(orders[b]["order"], frames) for b in b_names]
    out = {}
    for f in FRACTIONS:
        def diff(sel, f=f):
            return resampled_share(ra, corr, sel, f) - factor * float(np.mean([resampled_share(r, corr, sel, f) for r in rb]))
        point = curve(orders[a_name]["order"], need)[f"{f:.2f}"] - factor * float(np.mean(
            [curve(orders[b]["order"], need)[f"{f:.2f}"] for b in b_names]))
        out[f"{f:.2f}"] = {"difference": point, "interval": list(paired_interval(diff, len(frames), reps))}
    return out


def prior_only(a) -> int:
    """``--prior-only``: see the module docstring."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from order_prior import parts_of, record_part

    from harvest import review
    from harvest.classes import load_taxonomy
    from harvest.onboard.detect import source_card
    from harvest.review.prior import CARD_KEY

    clock = Clock()
    work = a.workdir or Path(tempfile.mkdtemp(prefix="harvest-bench-prior-"))
    taxonomy = load_taxonomy()
    weights = a.prior_weights
    name = weights.name
    try:
        test = parts_of()["test"]
        clock(f"recording the held-out test half ({len(test)} frames) with {name} as harvest record runs it")
        store, truth, rec_s = record_part(test, work, "heldout-test", weights, taxonomy)
        need = needs(store, truth)
        clock(f"recorded in {rec_s:.0f} s; the half needs {sum(n['corrections'] for n in need.values())} corrections")
        ids = [f.frame_id for f in store.view().frames()]
        queue = review.review_queue(store, taxonomy)
        prior_name = f"prior ({name})"
        orders: dict[str, dict] = {prior_name: {"order": list(queue.frame_ids), "first_reason": queue[0].reason}}
        if not queue[0].reason.startswith(f"learned order (prior of {name})"):
            print(f"error: the queue did not use the prior of {name}: {queue[0].reason}", file=sys.stderr)
            return 1
        orders["heuristic"] = {"order": list(review.review_queue(store, taxonomy, prior=False).frame_ids)}
        for s in RANDOM_SEEDS:
            shuffled = list(ids)
            np.random.default_rng(s).shuffle(shuffled)
            orders[f"random (seed {s})"] = {"order": shuffled}
        orders["oracle"] = {"order": sorted(need, key=lambda f: -need[f]["corrections"])}
        for o in orders.values():
            o["share"] = curve(o["order"], need)
            o["interval"] = bootstrap(o["order"], need, a.reps)
            o["operator_time"] = operator_time(o["order"], need)
        randoms = [f"random (seed {s})" for s in RANDOM_SEEDS]
        random_mean = {k: statistics.fmean(orders[r]["share"][k] for r in randoms) for k in orders[prior_name]["share"]}
        paired = {"prior - heuristic": paired_shares(orders, need, prior_name, ["heuristic"], a.reps),
                  "prior - random (mean of 3 seeds)": paired_shares(orders, need, prior_name, randoms, a.reps),
                  "prior - 1.5x random": paired_shares(orders, need, prior_name, randoms, a.reps, 1.5),
                  "oracle - random (mean of 3 seeds)": paired_shares(orders, need, "oracle", randoms, a.reps)}
        p25, h = orders[prior_name]["share"]["0.25"], orders["heuristic"]
        targets = {"prior_vs_random_at_25": p25 / max(1e-9, random_mean["0.25"]),
                   "oracle_vs_random_at_25": orders["oracle"]["share"]["0.25"] / max(1e-9, random_mean["0.25"]),
                   "prior_at_least_1.5x_random_at_25": p25 >= 1.5 * random_mean["0.25"],
                   "prior_above_heuristic_interval_at_25": p25 > h["interval"]["0.25"][1],
                   "prior_minus_heuristic_interval_above_0_at_25": paired["prior - heuristic"]["0.25"]["interval"][0] > 0}
        entry = source_card(weights).get(CARD_KEY) or {}
        result = {"settings": {"mode": "prior-only", "weights": name, "prior": entry.get("file"),
                               "prior_sha256": entry.get("sha256"), "prior_fitted_on": entry.get("fitted_on"),
                               "frames": len(need), "reps": a.reps, "cost_s": COST_S, "recording_seconds": round(rec_s, 1),
                               "recording": store.view().mission.get("parameters")},
                  "needs": need, "orders": orders, "random_mean_share": random_mean, "paired": paired, "targets": targets,
                  "seconds": round(time.perf_counter() - clock.t0, 1)}
        out = a.out if a.out != RESULTS / "review_order.json" else RESULTS / "review_order_prior.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
        plot(result, out.with_suffix(".png"), f"review order prior of {name} on the held-out test half "
                                               f"({len(need)} SeaDronesSee frames it never saw)")
        clock(f"wrote {out} and {out.with_suffix('.png')}")
        print()
        print(table(result))
        print()
        for what, rows in paired.items():
            print(f"{what}: " + "; ".join(f"{k}: {v['difference']:+.3f} [{v['interval'][0]:+.3f}, {v['interval'][1]:+.3f}]"
                                          for k, v in rows.items()))
        print(f"random mean: {json.dumps({k: round(v, 3) for k, v in random_mean.items()})}; targets: {json.dumps(targets)}")
    finally:
        if a.workdir is None and not a.keep:
            shutil.rmtree(work, ignore_errors=True)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--epochs", type=int, default=12, help="model A's epochs (as make loop)")
    p.add_argument("--seed", type=int, default=0, help="model A's training seed")
    p.add_argument("--model-a", type=Path, help="reuse these weights as model A (no training)")
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--thresholds", type=int, nargs="+", default=[5, 10, 20],
                   help="MIN_REVIEWED values tried by the learned order on this mission alone")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples")
    p.add_argument("--b-seeds", type=int, nargs="*", default=[0, 1],
                   help="model B's training seeds (default: 0 1; none: model B is not trained)")
    p.add_argument("--no-b-repeat", dest="b_repeat", action="store_false",
                   help="do not train model B (learned, first seed) a second time")
    p.add_argument("--workdir", type=Path)
    p.add_argument("--keep", action="store_true")
    p.add_argument("--out", type=Path, default=RESULTS / "review_order.json",
                   help="the JSON (with --prior-only: default bench/results/review_order_prior.json)")
    p.add_argument("--prior-only", action="store_true",
                   help="only the bundled model's review-order prior on the held-out test half, against the heuristic, "
                        "random and the oracle (no training; minutes)")
    p.add_argument("--prior-weights", type=Path, default=ROOT / "models" / "harvest-sds.pt",
                   help="with --prior-only: the model whose prior is measured")
    a = p.parse_args(argv)
    a.split_seed = 0  # make loop's exports' train/val split (export_and_train)
    if any(s not in RANDOM_SEEDS for s in a.b_seeds):
        p.error(f"--b-seeds: each must be one of the random orders' seeds {RANDOM_SEEDS} (random order s trains at seed s)")
    if not SDS.is_dir() or not COCO.is_file():
        print(f"error: {SDS} or {COCO}: the shared SeaDronesSee frames are missing", file=sys.stderr)
        return 2
    if a.prior_only:
        return prior_only(a)
    from harvest import review
    from harvest.classes import load_taxonomy
    from harvest.onboard.options import RecordOptions
    from harvest.onboard.run import RecordRun, record
    from harvest.review.order import MIN_REVIEWED
    from harvest.store import MissionStore

    clock = Clock()
    work = a.workdir or Path(tempfile.mkdtemp(prefix="harvest-bench-order-"))
    shutil.rmtree(work / "ws", ignore_errors=True)
    work.mkdir(parents=True, exist_ok=True)
    taxonomy = load_taxonomy()
    try:
        groups = frame_groups()
        part_of = split_parts(groups, 0, SHARES)
        names = {part: part_names(part_of, part) for part in PARTS}
        parts = {part: write_part(names[part], work / "parts" / part) for part in PARTS}
        ws = work / "ws"
        for mission, part in (("seed", "seed"), ("new-truth", "new"), ("seed-truth", "seed")):
            harvest("ingest", parts[part], "--mission", mission, "--workspace", ws, "--quiet", "--names", NAMES,
                    "--class-map", CLASS_MAP)
        heldout = ingest_heldout(ws, work, part_of, groups) if a.b_seeds else {}
        clock(f"split and ingested: {', '.join(f'{k} {len(v)}' for k, v in names.items())} frames; held-out {heldout}")
        if a.model_a is not None:
            weights, train_min = a.model_a, 0.0
        else:
            clock(f"model A: train {a.epochs} epochs at {a.imgsz} on the seed part")
            weights, train_min = export_and_train(ws, ["seed"], work, "A", a, a.seed)
        clock(f"model A ready ({train_min:.1f} min); recording the new and the seed frames with it (tiled)")
        options = RecordOptions(conf=0.1, imgsz=640, tile=640, tile_imgsz=a.imgsz)
        rec = {}
        for mission, part in (("new-A", "new"), ("seed-A", "seed")):
            rec[mission], _ = record(RecordRun(str(parts[part] / "images"), work / "recorded" / mission, model=weights),
                                     options, taxonomy)
        truth = truth_of(MissionStore.open(ws / "missions" / "new-truth").view())
        seed_truth = truth_of(MissionStore.open(ws / "missions" / "seed-truth").view())
        need = needs(rec["new-A"], truth)
        clock(f"recorded; the new mission needs {sum(n['corrections'] for n in need.values())} corrections over "
              f"{len(need)} frames; the operator reviews the seed mission (the workspace's other mission)")
        prior_root = ws / "missions" / "seed-reviewed"
        shutil.copytree(work / "recorded" / "seed-A", prior_root)
        prior = MissionStore.open(prior_root)
        review_mission(prior, seed_truth, taxonomy)
        view = rec["new-A"].view()
        orders: dict[str, dict] = {"as recorded": {"order": [f.frame_id for f in view.frames()]}}
        for s in RANDOM_SEEDS:
            ids = [f.frame_id for f in view.frames()]
            np.random.default_rng(s).shuffle(ids)
            orders[f"random (seed {s})"] = {"order": ids}
        orders["heuristic (today's)"] = {"order": list(review.review_queue(rec["new-A"], taxonomy, prior=False).frame_ids)}
        for t in a.thresholds:
            clock(f"learned order on this mission alone, MIN_REVIEWED {t}, refitting after every frame")
            orders[f"learned, this mission only (from {t} reviewed)"] = learned_run(
                work / "recorded" / "new-A", work, f"learned-{t}", truth, taxonomy, [], t)
        clock(f"learned order with the reviewed seed mission too (MIN_REVIEWED {MIN_REVIEWED})")
        orders["learned, + seed mission reviewed"] = learned_run(work / "recorded" / "new-A", work, "learned-ws", truth,
                                                                 taxonomy, [prior], MIN_REVIEWED)
        orders["oracle"] = {"order": sorted(need, key=lambda f: -need[f]["corrections"])}
        for o in orders.values():
            o["share"] = curve(o["order"], need)
            o["interval"] = bootstrap(o["order"], need, a.reps)
            o["operator_time"] = operator_time(o["order"], need)
        random_25 = statistics.fmean(orders[f"random (seed {s})"]["share"]["0.25"] for s in RANDOM_SEEDS)
        clock("the fit at 100,000 frames")
        scale = fit_at_scale([prior, MissionStore.open(ws / "missions" / "learned-ws")])
        targets = {}
        for name, o in orders.items():
            if name.startswith("learned"):
                targets[name] = {"vs_random_mean_at_25": o["share"]["0.25"] / max(1e-9, random_25),
                                 "beats_heuristic_at_25": o["share"]["0.25"] > orders["heuristic (today's)"]["share"]["0.25"]}
        b = (model_b(ws, work, work / "recorded" / "new-A", weights, orders, truth, taxonomy, a, clock)
             if a.b_seeds else {"verdict": {"text": "not run (--b-seeds with no value)"}})
        result = {"settings": {"epochs": a.epochs, "seed": a.seed, "model_a": str(weights), "imgsz": a.imgsz,
                               "b_seeds": a.b_seeds, "b_repeat": a.b_repeat, "model_a_train_minutes": round(train_min, 2),
                               "record": {"conf": 0.1, "imgsz": 640, "tile": 640, "tile_imgsz": a.imgsz},
                               "thresholds": a.thresholds, "min_reviewed": MIN_REVIEWED, "reps": a.reps,
                               "cost_s": COST_S, "split": {k: len(v) for k, v in names.items()}},
                  "needs": need, "orders": orders, "random_mean_share_at_25": random_25, "targets": targets,
                  "fit_at_100000": scale, "model_b": b,
                  "seconds": round(time.perf_counter() - clock.t0, 1)}
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=2) + "\n")
        plot(result, a.out.with_suffix(".png"))
        clock(f"wrote {a.out} and {a.out.with_suffix('.png')}")
        print()
        print(table(result))
        print(f"\nrandom mean at 25 %: {random_25:.3f}; targets: {json.dumps(targets)}")
        print(f"fit at 100,000 frames: {scale['fit_seconds_median_of_3']:.2f} s (median of 3), predict "
              f"{scale['predict_seconds']:.2f} s")
        if a.b_seeds:
            print()
            print(b_table(b))
    finally:
        if a.workdir is None and not a.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"scratch kept in {work}")
    return 0


if __name__ == "__main__":
    sys.exit(children.exit_code(main))
