"""The merge against its peers on real frames, chosen on one part and reported on another (issue 23).

On the shared SeaDronesSee frames (research use only), with the bundled ``models/harvest-sds.pt``:

1. **Split.** ``harvest.model.sds_split``: the seed and new parts are what the bundled model trained
   on; its held-out part (51 frames, never trained on) is cut again by group into ``val`` (23 frames:
   10 North Sea video frames and 13 multispectral stills) and ``test`` (28 frames: 21 North Sea frames
   and 7 4K frames), ``heldout_parts``. A three-way grouped split: train / val / test.
2. **Record once, cache.** Both parts are ingested with their labels and recorded as the card records
   (640-px tiles plus the full frame at 640, conf 0.05 and up), once per tile imgsz (320, 640); the raw
   boxes are cached under ``--work`` (recording is most of the CPU time: about 6 minutes for both).
3. **Choose on val**: the tile imgsz and the merged-box rule (every ``--merge-box`` rule of
   ``harvest.merge.box_rules``) with the most recall at IoU 0.5 among those at <= 0.05 duplicates per
   object (ties: fewer simulated-operator corrections per frame).
4. **Report on test**, which no choice saw: every rule and every peer (``harvest.evaluate.peers``) on
   the same raw boxes at conf 0.1 (``harvest.evaluate.method_study``), with a 95 % bootstrap interval over
   frames for recall and corrections per frame.

    .venv/bin/python bench/merge_peers.py            # records what the cache lacks, then the tables
    .venv/bin/python bench/merge_peers.py --limit 4  # smoke run (first frames of each part)

Output: ``bench/results/merge_peers.json`` and the Markdown tables on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
os.environ.setdefault("YOLO_OFFLINE", "true")
os.environ.setdefault("YOLO_AUTOINSTALL", "false")
os.environ.setdefault("YOLO_CONFIG_DIR", str(ROOT / ".yolo"))

import numpy as np  # noqa: E402

from harvest import children  # noqa: E402
from harvest.classes import load_taxonomy  # noqa: E402
from harvest.evaluate.method_study import (  # noqa: E402
    MAX_DUPLICATES,
    bootstrap,
    choose,
    markdown_table,
    method_study,
    paired_bootstrap,
    rule_name,
)
from harvest.evaluate.peers import available_peers  # noqa: E402
from harvest.model.sds import CLASS_MAP, NAMES  # noqa: E402
from harvest.model.sds_split import (  # noqa: E402
    COCO,
    HELDOUT_PARTS,
    frame_groups,
    heldout_parts,
    part_names,
    split_parts,
    write_part,
)

MODEL = ROOT / "models" / "harvest-sds.pt"
TILE_IMGSZ = (320, 640)
CONF, THRESHOLD = 0.1, 0.8
INCUMBENT = (320, "tiles")
"""The bundled model's card before this study: tiles at imgsz 320, the ``tiles`` box. A choice on val
replaces it only when its recall gain over it has a paired bootstrap interval above 0 (the val part
is 23 frames: one object is 0.011 of recall; harvest.evaluate.method_study.choose)."""


def ingest_parts(work: Path, split_seed: int) -> dict[str, list[str]]:
    groups = frame_groups(COCO)
    halves = heldout_parts(split_parts(groups, seed=0), groups, seed=split_seed)
    names = {part: part_names(halves, part) for part in HELDOUT_PARTS}
    ws = work / "ws"
    for part in HELDOUT_PARTS:
        if (ws / "missions" / part).is_dir():
            continue
        folder = write_part(names[part], work / "parts" / part)
        out = children.run([sys.executable, "-m", "harvest.cli.main", "ingest", str(folder), "--mission", part,
                            "--workspace", str(ws), "--quiet", "--names", NAMES, "--class-map", CLASS_MAP], cwd=ROOT)
        if out.returncode != 0:
            raise SystemExit(f"ingest {part} failed:\n{out.stdout}\n{out.stderr}")
    return names


def recorded(work: Path, part: str, tile_imgsz: int, model: Path = MODEL):
    """The part's frames as ``harvest evaluate`` records them (FramePredictions), from the cache or
    recorded now and cached (pickle, under ``work/cache``)."""
    from harvest.onboard.detect import file_sha256

    cache = work / "cache" / f"{model.stem}-{file_sha256(model)[:12]}-{part}-tiles{tile_imgsz}.pkl"  # retrained: anew
    if cache.is_file():
        return pickle.loads(cache.read_bytes())
    from harvest.evaluate.report import EvaluateOptions, ground_truth, predict_frames
    from harvest.store import MissionStore

    taxonomy = load_taxonomy()
    store = MissionStore.open(work / "ws" / "missions" / part)
    frames = ground_truth(store, taxonomy)
    det = EvaluateOptions(imgsz=640, tile=640, tile_imgsz=tile_imgsz).detectors([model])[str(model)]
    preds = predict_frames(store, frames, det, taxonomy, batch=2)
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(preds))
    tmp.replace(cache)
    print(f"recorded {part} at tile imgsz {tile_imgsz}: {len(preds)} frames -> {cache}", flush=True)
    return preds


def study_frames(preds) -> list[tuple]:
    """The method study's frames at the recording's conf: gt, gt classes, raw boxes, scores, classes, tiled."""
    out = []
    for p in preds:
        m = p.scores >= CONF
        out.append((p.gt_boxes, p.gt_classes, p.boxes[m], p.scores[m], p.classes[m], ~np.isnan(p.windows[m, 0])))
    return out


def intervals(rows) -> dict:
    return {r.method: {f: bootstrap(r, f) for f in ("recall", "corrections_per_frame")} for r in rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, default=Path("/tmp/harvest-peers"))
    p.add_argument("--split-seed", type=int, default=0)
    p.add_argument("--record-only", action="store_true")
    p.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "merge_peers.json")
    a = p.parse_args(argv)
    ingest_parts(a.work, a.split_seed)
    data = {(part, s): recorded(a.work, part, s) for s in TILE_IMGSZ for part in HELDOUT_PARTS}
    if a.record_only:
        return 0
    taxonomy = load_taxonomy()
    peers, missing = available_peers()
    for package, why in missing.items():
        print(f"peer missing: {package}: {why}", file=sys.stderr)
    rows = {key: method_study(study_frames(preds), threshold=THRESHOLD, protected=taxonomy.protected_ids,
                              peers=peers)[0] for key, preds in data.items()}
    picked = choose([((sz, r.method), r) for sz in TILE_IMGSZ for r in rows[("val", sz)] if r.kind == "rule"],
                    prior=(INCUMBENT[0], rule_name(INCUMBENT[1])))
    sz, method = picked["chosen"]
    val_rows = {(s_, r.method): r for s_ in TILE_IMGSZ for r in rows[("val", s_)]}
    choice = {**picked, "chosen_on_val": val_rows[picked["chosen"]].figures(),
              "top_on_val": val_rows[picked["top"]].figures()}
    test = rows[("test", sz)]
    chosen = next(r for r in test if r.method == method)
    best_peer = max((r for r in test if r.kind == "peer" and r.figures()["duplicates_per_object"] <= MAX_DUPLICATES),
                    key=lambda r: r.figures()["recall"], default=None)
    fewest_peer = min((r for r in test if r.kind == "peer"), key=lambda r: r.figures()["corrections_per_frame"],
                      default=None)
    versus = {}
    if best_peer is not None:
        versus["recall_minus_best_peer"] = {"peer": best_peer.method,
                                            "interval": paired_bootstrap(chosen, best_peer, "recall")}
    if fewest_peer is not None:
        versus["corrections_minus_fewest_peer"] = {"peer": fewest_peer.method, "interval": paired_bootstrap(
            chosen, fewest_peer, "corrections_per_frame")}
    result = {"model": str(MODEL.relative_to(ROOT)), "conf": CONF, "threshold": THRESHOLD,
              "parts": {part: {"frames": len(data[(part, sz)]), "objects": rows[(part, sz)][0].total("objects")}
                        for part in HELDOUT_PARTS},
              "peers_missing": missing, "choice_on_val": choice, "test_vs_peers": versus,
              "tables": {f"{part}-tiles{s_}": [{k: v for k, v in r.as_dict().items() if k != "per_frame"}
                                               for r in rows[(part, s_)]] for part, s_ in rows},
              "test_intervals": intervals(test)}
    for part, s_ in rows:
        print(f"\n### {part}, tiles at imgsz {s_} ({len(data[(part, s_)])} frames, "
              f"{rows[(part, s_)][0].total('objects')} objects)\n")
        print("\n".join(markdown_table(rows[(part, s_)], intervals(rows[(part, s_)]) if (part, s_) == ("test", sz)
                                        else None)))
    print(f"\nchosen on val: {json.dumps(choice)}\non test: {json.dumps(versus)}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"written {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
