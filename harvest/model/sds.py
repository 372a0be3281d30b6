"""Build ``models/harvest-sds.pt``, a model for real drone footage, with the commands a user has.

``make model-sds`` runs, in a scratch workspace (seed 0 throughout):

1. split the shared SeaDronesSee frames by group with ``harvest.model.sds_split`` (the split ``make loop``
   uses): the seed and new-mission parts (109 frames, 706 objects) are the training pool, the held-out
   part (51 frames, 250 objects) is never trained on;
2. ``harvest ingest`` both with their labels (jetski -> boat, life_saving_appliances -> buoy);
3. ``harvest export`` the pool with a grouped train/val split (Ultralytics' val, which picks the best
   epoch) -- once as 640-px tiles (``--tile 640``) and once as whole frames;
4. ``harvest train`` each recipe from the demo weights;
5. ``harvest evaluate`` each model on the held-out part, recording as its card will say (tiled or
   whole); per recipe, the merged-box rule that loses the fewest found objects there (the evaluation's
   geometry study; ties go to the default rule) is its card's ``recording.merge_box``, which
   ``harvest record`` uses unless ``--merge-box`` is given; keep the recipe that finds more objects at
   conf 0.1 after the merge with its rule.

The rule is chosen on the frames it is then measured on: one pick among the rules of
``harvest.merge.box_rules``, a small optimism the card states. ``--evaluate-only`` redoes steps 5 on the
weights a previous run left in ``--work`` (after a change to the merge, say) without training again.

The weights, their JSON card (written by ``harvest train``) and a Markdown card naming the data's
source and licence land in ``models/``. With the default 20 epochs it took 32 minutes on 2 CPU
cores (16 min to train each recipe).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

from harvest import children
from harvest.merge.box_rules import BOX_RULES, DEFAULT_BOX_RULE
from harvest.model.sds_split import COCO, SDS, frame_groups, part_names, split_parts, write_part
from harvest.resources import SOURCE_ROOT

NAMES = "swimmer,boat,jetski,life_saving_appliances,buoy"
CLASS_MAP = "jetski=boat,life_saving_appliances=buoy"
RECIPES = {
    "tiles-320": {"export": ["--tile", "640", "--background-ratio", "0.1"], "imgsz": 320,
                  "infer": ["--tile", "640", "--tile-imgsz", "320"], "recording": {"tile": 640, "tile_imgsz": 320}},
    "full-640": {"export": [], "imgsz": 640, "infer": ["--tile", "0"], "recording": {"tile": 0}},
}
"""Each recipe: how its export is cut, the training size, and how its model records (the card's
``recording``, which ``harvest record`` applies unless ``--tile`` is given)."""


def harvest(*args) -> str:
    out = children.run([sys.executable, "-m", "harvest.cli.main", *map(str, args)], cwd=SOURCE_ROOT)
    if out.returncode != 0:
        raise SystemExit(f"harvest {' '.join(map(str, args))} failed:\n{out.stdout}\n{out.stderr}")
    return out.stdout


def fewest_lost_rule(geometry: dict[str, dict]) -> str:
    """The rule of the geometry study (``size`` "all" rows by rule) that loses the fewest found
    objects; ties: the default rule, then the order of BOX_RULES."""
    order = [DEFAULT_BOX_RULE, *(r for r in BOX_RULES if r != DEFAULT_BOX_RULE)]
    return min((r for r in order if r in geometry), key=lambda r: geometry[r]["lost"])  # min keeps the first


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--recipes", nargs="+", default=list(RECIPES), choices=list(RECIPES))
    p.add_argument("--work", type=Path, default=Path("/tmp/harvest-model-sds"))
    p.add_argument("--out", type=Path, default=SOURCE_ROOT / "models" / "harvest-sds.pt")
    p.add_argument("--evaluate-only", action="store_true",
                   help="evaluate the weights a previous run left in --work again and rewrite the cards (no training)")
    a = p.parse_args(argv)
    if not SDS.is_dir():
        print(f"error: {SDS}: the shared SeaDronesSee frames are missing", file=sys.stderr)
        return 2
    ws = a.work / "ws"
    previous = {}
    if a.evaluate_only and a.out.with_suffix(".json").is_file():
        try:  # the minutes and epochs of the run that trained these weights
            previous = json.loads(a.out.with_suffix(".json").read_text()).get("comparison") or {}
        except ValueError as exc:
            print(f"warning: {a.out.with_suffix('.json')}: unreadable card ({exc}); minutes and epochs unknown",
                  file=sys.stderr)
    if a.evaluate_only:
        missing = [n for n in a.recipes if not (a.work / "models" / f"{n}.pt").is_file()] + \
            ([] if (ws / "missions" / "heldout").is_dir() else ["the heldout mission"])
        if missing:
            print(f"error: --evaluate-only: {a.work} lacks {', '.join(map(str, missing))} (run without it)",
                  file=sys.stderr)
            return 2
    else:
        shutil.rmtree(a.work, ignore_errors=True)
        part_of = split_parts(frame_groups(COCO), seed=0)
        pool = write_part(part_names(part_of, "seed") + part_names(part_of, "new"), a.work / "pool")
        held = write_part(part_names(part_of, "heldout"), a.work / "heldout")
        for mission, folder in (("sds", pool), ("heldout", held)):
            harvest("ingest", folder, "--mission", mission, "--workspace", ws, "--quiet", "--names", NAMES,
                    "--class-map", CLASS_MAP)
    results = {}
    for name in a.recipes:
        r = RECIPES[name]
        epochs = a.epochs
        if a.evaluate_only:
            minutes = (previous.get(name) or {}).get("minutes", "-")
            epochs = (previous.get(name) or {}).get("epochs", "-")
        else:
            export = a.work / f"export-{name}"
            harvest("export", "--mission", "sds", "--workspace", ws, "--out", export, "--val", "0.2", "--seed", "0",
                    "--quiet", *r["export"])
            t0 = time.perf_counter()
            harvest("train", export, "--model", SOURCE_ROOT / "models" / "harvest-demo.pt", "--epochs", a.epochs,
                    "--imgsz", r["imgsz"], "--seed", "0", "--out-dir", a.work / "models", "--name", name, "--quiet")
            minutes = round((time.perf_counter() - t0) / 60, 1)
        weights = a.work / "models" / f"{name}.pt"
        harvest("evaluate", "--model", weights, "--mission", "heldout", "--workspace", ws, "--imgsz", "640",
                "--out", a.work / f"eval-{name}", "--quiet", *r["infer"])
        report = json.loads((a.work / f"eval-{name}" / "report.json").read_text())
        m = report["models"][str(weights)]
        geometry = {g["rule"]: g for g in m["merge_geometry"] if g["size"] == "all"}
        rule = fewest_lost_rule(geometry)
        kept = geometry[rule]
        results[name] = {"minutes": minutes, "frames": report["frames"], "objects": report["objects"],
                         "map50": m["map50"], "recall_class_aware": m["recall"],
                         "found_before_merge": kept["found_before"], "found_after_merge": kept["found_after"],
                         "recall_after_merge": kept["found_after"] / max(1, report["objects"]),
                         "duplicates_per_object": kept["duplicates_per_object"],
                         "lost_by_rule": {rule: {k: g.get(k) for k in ("lost", "lost_joined", "lost_geometry")}
                                          for rule, g in geometry.items()},
                         "box_rule": rule, "infer": r["infer"], "imgsz": r["imgsz"],
                         "epochs": epochs}
        print(f"{name}: {json.dumps(results[name])}", flush=True)
    best = max(results, key=lambda k: (results[k]["recall_after_merge"], results[k]["map50"]))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    for ext in (".pt", ".json"):
        shutil.copy(a.work / "models" / f"{best}{ext}", a.out.with_suffix(ext))
    card = json.loads(a.out.with_suffix(".json").read_text())
    recording = {**RECIPES[best]["recording"], "merge_box": results[best]["box_rule"]}
    card.update({"weights": a.out.name, "base_model": "models/harvest-demo.pt", "recipe": best, "recording": recording,
                 "comparison": results,
                 "data": "SeaDronesSee ODv2 (Varga et al., WACV 2022), the 160 validation frames in ../shared/realdata"})
    a.out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    rows = "\n".join(f"| {k} | {v['minutes']} | {v['objects']} | {v['map50']:.3f} | {v['found_before_merge']} | "
                     f"`{v['box_rule']}` | {v['found_after_merge']} ({v['recall_after_merge']:.3f}) | "
                     f"{v['lost_by_rule'].get(DEFAULT_BOX_RULE, {}).get('lost')} | {v['duplicates_per_object']:.3f} |"
                     for k, v in results.items())
    first = next(iter(results.values()))
    a.out.with_suffix(".md").write_text(f"""# {a.out.name}: a model for real drone footage

- **Data**: SeaDronesSee Object Detection v2 (Varga, Kiefer, Messmer, Zell, "SeaDronesSee: A Maritime
  Benchmark for Detecting Humans in Open Water", WACV 2022), the 160 validation frames in
  `../shared/realdata/seadronessee`. **No licence from the authors**: research use only.
- **Classes**: swimmer; boat (includes jetski); buoy (includes life-saving appliances). The taxonomy's
  other classes (ship, drowning_person, garbage) have no training data here.
- **Recipe** (`make model-sds`, seed 0): the frames split by group (`harvest.model.sds_split`, the split of
  `make loop`); the seed and new-mission parts are ingested, `harvest export` cuts them (a grouped
  train/val split, val 0.2), and `harvest train` fine-tunes `models/harvest-demo.pt` for {results[best]['epochs']} epochs.
  Kept: **{best}**, the recipe that finds more held-out objects after the merge.
- **Record with**: `harvest record FRAMES --model models/{a.out.name}`: the card's `recording` says how
  (`{' '.join(RECIPES[best]['infer'])} --merge-box {results[best]['box_rule']}`).
- **sha256**: `{card['sha256']}`

Held-out: the split's held-out part ({first['frames']} frames, never trained on), evaluated by
`harvest evaluate` at conf 0.1, recorded as the recipe records, merged at IoS 0.8 with the box rule
that loses the fewest found objects there (chosen on these frames: one pick among
{len(BOX_RULES)} rules, so slightly optimistic). An object is found when a box overlaps it at IoU >= 0.5,
whatever its class.

| recipe | train minutes | objects | mAP50 (`{DEFAULT_BOX_RULE}` box) | found before the merge | merged box | found after (recall) | lost with `{DEFAULT_BOX_RULE}` | duplicates per object |
| --- | --- | --- | --- | --- | --- | --- | --- | --- |
{rows}

Limits: 160 frames are few, most come from one North Sea flight, and the held-out part is 51 frames.
""")
    print(f"kept {best}: {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(children.exit_code(main))
