"""Fit the review-order prior of the bundled real-footage model: ``make prior`` (issue 29, part 1).

The learned review order (harvest.review.order) needs 20 reviewed frames of a workspace; before that a
mission is ordered by the prior of the model that recorded it (harvest.review.prior). For
``models/harvest-sds.pt`` the prior is fitted on the corrections that model's own reviewed missions
needed, on the SeaDronesSee frames it was trained and validated on, never on the held-out test half
(where ``make bench-order ORDER_ARGS=--prior-only`` measures it):

1. the split of ``make model-sds`` and ``make loop`` (harvest.model.sds_split, split seed 0): the seed
   and new-mission parts (the model's training pool, 57 + 52 frames) and the held-out part's
   validation half (23 frames, where its tiles and box rule were chosen), ``heldout_parts``; the
   held-out test half (28 frames) is left out;
2. each part ingested with its labels (the ground truth) and recorded with the model as ``harvest
   record`` runs it (the card's ``recording``: 640-px tiles at 320 plus the whole frame at 640, conf
   0.1, merged box ``tiles``), one mission per part;
3. the simulated operator (bench/loop_operator.py: harvest.evaluate.operator's plan through the real
   harvest.review actions) reviews every frame to its ground truth, so the audit trail holds the
   corrections it needed;
4. ``training_rows`` (each reviewed frame's recorded features, its corrections per action, counted by
   ``count_corrections``) and ``fit_order`` (seed 0), as the workspace's own order fits;
5. the fit written as ``models/harvest-sds.order.json`` (plain JSON trees, harvest.review.prior) after
   checking that the file predicts what the scikit-learn fit predicts on every row; the model's card
   (``models/harvest-sds.json``, ``review_order_prior``) names it, its sha256 and what it was fitted on,
   and the Markdown card gets a paragraph.

Recording the 132 frames is most of the time (138-191 s, 1-1.5 s a frame, on 2 shared CPU cores); the
whole run took 3.1-4.0 minutes, and wrote the same file both times. ``make model-sds`` writes new weights and a new card: run ``make prior`` after it (a
prior whose card no longer names it is not used, and the queue says so).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("YOLO_OFFLINE", "true")
os.environ.setdefault("YOLO_AUTOINSTALL", "false")
os.environ.setdefault("YOLO_CONFIG_DIR", str(ROOT / ".yolo"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from loop_operator import review_mission, truth_of  # noqa: E402

from harvest import children  # noqa: E402
from harvest.model.sds import CLASS_MAP, NAMES  # noqa: E402
from harvest.model.sds_split import (  # noqa: E402
    COCO,
    SDS,
    SHARES,
    frame_groups,
    heldout_parts,
    part_names,
    split_parts,
    write_part,
)
from harvest.resources import REAL_WEIGHTS  # noqa: E402

FIT_PARTS = ("seed", "new", "val")
"""The parts the prior is fitted on: the model's training pool and the held-out validation half."""
SPLIT_SEED = 0


def parts_of(split_seed: int = SPLIT_SEED) -> dict[str, list[str]]:
    """part -> file names: seed, new, and the held-out part's halves val and test."""
    groups = frame_groups()
    part_of = split_parts(groups, split_seed, SHARES)
    half = heldout_parts(part_of, groups)
    out = {p: part_names(part_of, p) for p in ("seed", "new")}
    for h in ("val", "test"):
        out[h] = sorted(n for n, q in half.items() if q == h)
    return out


def record_part(names: list[str], work: Path, mission: str, weights: Path, taxonomy) -> tuple:
    """Ingest the frames with their labels (the truth) and record them with ``weights`` as ``harvest
    record`` runs it; (the recorded store, truth, recording seconds)."""
    from harvest.dataset.ingest import ingest
    from harvest.onboard.options import RecordOptions
    from harvest.onboard.run import RecordRun, record
    from harvest.store import MissionStore

    folder = write_part(names, work / "parts" / mission)
    truth_root = work / "ws" / "missions" / f"{mission}-truth"
    shutil.rmtree(truth_root, ignore_errors=True)
    ingest(folder, truth_root, taxonomy, names=NAMES.split(","), class_map=dict(kv.split("=") for kv in CLASS_MAP.split(",")))
    truth = truth_of(MissionStore.open(truth_root).view())
    root = work / "ws" / "missions" / mission
    shutil.rmtree(root, ignore_errors=True)
    t0 = time.perf_counter()
    store, summary = record(RecordRun(str(folder / "images"), root, model=weights), RecordOptions(), taxonomy)
    return store, truth, time.perf_counter() - t0


def md_section(entry: dict) -> str:
    f = entry["fitted_on"]
    missions = ", ".join(f"{m} ({n} frames)" for m, n in f["missions"].items())
    corr = ", ".join(f"{v} {k}s" for k, v in f["corrections"].items())
    return f"""## Review-order prior

`{entry['file']}` (sha256 `{entry['sha256'][:16]}…`, plain JSON trees, no pickle): the learned review
order's model for a mission recorded with this model before its workspace has 20 reviewed frames of its
own (harvest.review.prior). Fitted by `make prior` (bench/order_prior.py) on {f['frames']} frames this
model recorded as `harvest record` runs it and the simulated operator reviewed to their ground truth:
{missions}; the parts {', '.join(f['parts'])} of `make model-sds`'s split (split seed {f['split_seed']}).
Never on the held-out test half ({f['excluded_frames']} frames), where `make bench-order
ORDER_ARGS=--prior-only` measures it. The corrections it learned from: {corr} ({f['corrections_total']}
in all). The seed and new parts are frames this model was trained on, so it recorded them better than
it records new footage: the prior learns which frames need corrections from its own training frames
as well as from the 23 validation frames it never trained on.
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--weights", type=Path, default=REAL_WEIGHTS, help="the bundled model whose prior is fitted")
    p.add_argument("--work", type=Path, help="scratch folder (default: a temporary one, removed after)")
    a = p.parse_args(argv)
    if not SDS.is_dir() or not COCO.is_file():
        print(f"error: {SDS} or {COCO}: the shared SeaDronesSee frames are missing", file=sys.stderr)
        return 2
    from harvest.classes import load_taxonomy
    from harvest.onboard.detect import card_path, file_sha256
    from harvest.review.order import ACTIONS, fit_order, training_rows
    from harvest.review.prior import CARD_KEY, FORMAT, load_prior, prior_path, write_prior

    t0 = time.perf_counter()
    card_file = card_path(a.weights)
    card = json.loads(card_file.read_text())
    sha = file_sha256(a.weights)
    if card.get("sha256") != sha:
        print(f"error: {card_file} names sha256 {card.get('sha256')}, but {a.weights} is {sha}", file=sys.stderr)
        return 2
    work = a.work or Path(tempfile.mkdtemp(prefix="harvest-prior-"))
    taxonomy = load_taxonomy()
    try:
        parts = parts_of()
        stores, missions, seconds = [], {}, 0.0
        for part in FIT_PARTS:
            name = f"sds-{part}"
            store, truth, s = record_part(parts[part], work, name, a.weights, taxonomy)
            seconds += s
            print(f"[{time.perf_counter() - t0:6.1f}s] recorded {name}: {len(parts[part])} frames in {s:.0f} s; "
                  "the operator reviews it", flush=True)
            review_mission(store, truth, taxonomy)
            stores.append(store)
            missions[name] = len(parts[part])
        views = [s.view() for s in stores]
        x, y = training_rows(views)
        model = fit_order(x, y, seed=0)
        corrections = {act: int(y[:, k].sum()) for k, act in enumerate(ACTIONS)}
        recording = views[0].mission.get("parameters", {})
        fitted_on = {"frames": len(x), "missions": missions,
                     "parts": ["seed", "new", "held-out validation half"], "split_seed": SPLIT_SEED,
                     "excluded_frames": len(parts["test"]),
                     "excluded": "the held-out test half (heldout_parts 'test'), where bench/review_order.py --prior-only "
                                 "measures the prior",
                     "corrections": corrections, "corrections_total": int(y.sum()),
                     "frames_with_corrections": int((y.sum(axis=1) > 0).sum()), "recording": recording,
                     "operator": "bench/loop_operator.py (harvest.evaluate.operator.plan_frame through harvest.review)"}
        out = prior_path(a.weights)
        file_sha = write_prior(out, model, weights=a.weights.name, weights_sha256=sha, fitted_on=fitted_on,
                               built_by="make prior (bench/order_prior.py)")
        loaded = load_prior(out, file_sha)
        gap = float(np.abs(loaded.predict(x) - model.predict(x)).max()) if len(x) else 0.0
        if gap > 1e-9:
            print(f"error: {out} predicts up to {gap} away from the fit it was written from", file=sys.stderr)
            return 1
        minutes = (time.perf_counter() - t0) / 60
        entry = {"file": out.name, "sha256": file_sha, "format": FORMAT, "fitted_on": fitted_on,
                 "checked": f"predicts what the scikit-learn fit predicts on all {len(x)} rows (largest gap {gap:.1e})",
                 "built_by": "make prior (bench/order_prior.py)", "recording_seconds": round(seconds, 1),
                 "minutes": round(minutes, 2)}
        card[CARD_KEY] = entry
        card_file.write_text(json.dumps(card, indent=2) + "\n")
        md = a.weights.with_suffix(".md")
        if md.is_file():
            text = md.read_text()
            cut = text.find("## Review-order prior")
            text = (text if cut < 0 else text[:cut]).rstrip("\n") + "\n\n" + md_section(entry)
            md.write_text(text)
        print(f"[{time.perf_counter() - t0:6.1f}s] wrote {out} ({len(x)} frames, {int(y.sum())} corrections: "
              f"{json.dumps(corrections)}; recording {seconds:.0f} s) and {card_file.name}'s {CARD_KEY}")
        print("corrections per frame:", dict(sorted(Counter(int(v) for v in y.sum(axis=1)).items())))
    finally:
        if a.work is None:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(children.exit_code(main))
