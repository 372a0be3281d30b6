"""Build ``models/harvest-sds.pt``, a model for real drone footage, with the commands a user has.

``make model-sds`` runs, in a scratch workspace (seed 0 throughout):

1. split the shared SeaDronesSee frames by group with ``harvest.model.sds_split`` (the split ``make loop``
   uses): the seed and new-mission parts (109 frames, 706 objects) are the training pool; the held-out
   part (51 frames, 250 objects, never trained on) is cut again by group into a validation half (23
   frames) and a test half (28 frames), ``heldout_parts``: a three-way grouped split;
2. ``harvest ingest`` the three with their labels (jetski -> boat, life_saving_appliances -> buoy);
3. ``harvest export`` the pool with a grouped train/val split (Ultralytics' val, which picks the best
   epoch) -- once as 640-px tiles (``--tile 640``) and once as whole frames;
4. ``harvest train`` each recipe from the demo weights;
5. **choose on the validation half**: ``harvest evaluate`` each model there, a tiled one at each tile
   imgsz of ``TILE_IMGSZ``; among every (recipe, tile imgsz, ``--merge-box`` rule) at <= 0.05
   duplicates per object, the most recall at IoU 0.5 (ties: fewer simulated-operator corrections),
   which replaces the earlier study's choice (``PRIOR_RULE``) only when its paired bootstrap interval
   over frames lies above it (``harvest.evaluate.method_study.choose``);
6. **report on the test half**, which no choice saw: ``harvest evaluate`` of the chosen model, tiles and
   rule, every rule and peer beside it, with a 95 % bootstrap interval over frames. The card's
   ``recording`` (tiles, tile imgsz, ``merge_box``) is what ``harvest record`` uses unless told.

``--evaluate-only`` redoes steps 5 and 6 on the weights a previous run left in ``--work`` (after a change
to the merge, say) without training again.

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
from harvest.evaluate.method_study import MethodRow, bootstrap, choose, rule_name
from harvest.merge.box_rules import DEFAULT_BOX_RULE
from harvest.model.sds_split import (
    COCO,
    SDS,
    frame_groups,
    heldout_parts,
    part_names,
    split_parts,
    write_part,
)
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


FIGURES = ("recall", "duplicates_per_object", "boxes_per_frame", "corrections_per_frame")
TILE_IMGSZ = (320, 640)
"""The tile imgsz a tiled recipe is evaluated at on the validation half (the card's ``tile_imgsz``)."""
PRIOR_RULE = {"tiles-320": "tiles"}
"""The rule the earlier study chose per recipe: a choice on val replaces it only beyond its interval."""


def variants(recipe: dict) -> list[tuple[str, list[str]]]:
    """(name, ``harvest evaluate`` arguments) per way the recipe may record: each tile imgsz if tiled."""
    if recipe["recording"].get("tile"):
        tile = str(recipe["recording"]["tile"])
        return [(f"tiles-{tile}-at-{sz}", ["--tile", tile, "--tile-imgsz", str(sz)]) for sz in TILE_IMGSZ]
    return [("full-640", list(recipe["infer"]))]


def variant_recording(variant: str) -> dict:
    return {"tile_imgsz": int(variant.rsplit("-", 1)[1])} if variant.startswith("tiles-") else {}


def earlier_note(earlier: dict | None) -> str:
    """The card's line on how the training run chose its recipe (before issue 23: on the whole held-out
    part, both halves), from its comparison by recipe."""
    if not earlier:
        return ""
    old = {k: v for k, v in earlier.items() if isinstance(v, dict) and "recall_after_merge" in v}
    if not old:
        return ""
    parts = ", ".join(f"{k} {v['recall_after_merge']:.3f}" for k, v in old.items())
    return (f"\n- **The recipe** was chosen by the run that trained these weights, on the whole held-out part "
            f"(both halves, the test half included): recall after the merge {parts}.")


def evaluate(weights: Path, ws: Path, mission: str, out: Path, infer: list[str], box: str | None = None):
    """``harvest evaluate`` of one model on one mission; its report's model entry and the report."""
    harvest("evaluate", "--model", weights, "--mission", mission, "--workspace", ws, "--imgsz", "640",
            "--out", out, "--quiet", *infer, *(["--merge-box", box] if box else []))
    report = json.loads((out / "report.json").read_text())
    return report["models"][str(weights)], report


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
    previous, earlier = {}, None
    if a.evaluate_only and a.out.with_suffix(".json").is_file():
        try:  # the minutes and epochs of the run that trained these weights, and its recipe comparison
            old_card = json.loads(a.out.with_suffix(".json").read_text())
            previous = old_card.get("comparison") or {}
            earlier = old_card.get("training_run_comparison") or old_card.get("comparison")
        except ValueError as exc:
            print(f"warning: {a.out.with_suffix('.json')}: unreadable card ({exc}); minutes and epochs unknown",
                  file=sys.stderr)
    if a.evaluate_only:
        missing = [n for n in a.recipes if not (a.work / "models" / f"{n}.pt").is_file()] + \
            [f"the {m} mission" for m in ("val", "test") if not (ws / "missions" / m).is_dir()]
        if missing:
            print(f"error: --evaluate-only: {a.work} lacks {', '.join(map(str, missing))} (run without it)",
                  file=sys.stderr)
            return 2
    else:
        shutil.rmtree(a.work, ignore_errors=True)
        groups = frame_groups(COCO)
        part_of = split_parts(groups, seed=0)
        halves = heldout_parts(part_of, groups)
        pool = write_part(part_names(part_of, "seed") + part_names(part_of, "new"), a.work / "pool")
        val = write_part(part_names(halves, "val"), a.work / "val")
        test = write_part(part_names(halves, "test"), a.work / "test")
        for mission, folder in (("sds", pool), ("val", val), ("test", test)):
            harvest("ingest", folder, "--mission", mission, "--workspace", ws, "--quiet", "--names", NAMES,
                    "--class-map", CLASS_MAP)
    results, candidates, rows_of = {}, [], {}
    for name in a.recipes:
        r = RECIPES[name]
        epochs = a.epochs
        if a.evaluate_only:  # the card's comparison: by recipe (before issue 23) or by variant (its "recipe")
            before = previous.get(name) or next((v for v in previous.values()
                                                 if isinstance(v, dict) and v.get("recipe") == name), {})
            minutes, epochs = before.get("minutes", "-"), before.get("epochs", "-")
        else:
            export = a.work / f"export-{name}"
            harvest("export", "--mission", "sds", "--workspace", ws, "--out", export, "--val", "0.2", "--seed", "0",
                    "--quiet", *r["export"])
            t0 = time.perf_counter()
            harvest("train", export, "--model", SOURCE_ROOT / "models" / "harvest-demo.pt", "--epochs", a.epochs,
                    "--imgsz", r["imgsz"], "--seed", "0", "--out-dir", a.work / "models", "--name", name, "--quiet")
            minutes = round((time.perf_counter() - t0) / 60, 1)
        weights = a.work / "models" / f"{name}.pt"
        for variant, infer in variants(r):
            m, report = evaluate(weights, ws, "val", a.work / f"eval-val-{variant}", infer)
            for row in m["methods"]:
                if row["kind"] == "rule":
                    key = (name, variant, row["method"])
                    rows_of[key] = MethodRow.from_dict(row)
                    candidates.append((key, rows_of[key]))
            geometry = {g["rule"]: g for g in m["merge_geometry"] if g["size"] == "all"}
            results[variant] = {"recipe": name, "minutes": minutes, "epochs": epochs, "infer": infer,
                                "imgsz": r["imgsz"], "val_frames": report["frames"], "val_objects": report["objects"],
                                "val_map50": m["map50"],
                                "val_by_rule": {row["method"]: {k: row[k] for k in FIGURES} for row in m["methods"]},
                                "lost_by_rule": {rule: {k: g.get(k) for k in ("lost", "lost_joined", "lost_geometry")}
                                                 for rule, g in geometry.items()}}
            print(f"{variant} on val: {json.dumps(results[variant]['val_by_rule'])}", flush=True)
    first_recipe = a.recipes[0]
    prior = (first_recipe, next(v for v, _ in variants(RECIPES[first_recipe])),
             rule_name(PRIOR_RULE.get(first_recipe, DEFAULT_BOX_RULE)))
    picked = choose(candidates, prior)
    best_recipe, best_variant, best_method = picked["chosen"]
    rule = best_method.split("`")[1]
    m, report = evaluate(a.work / "models" / f"{best_recipe}.pt", ws, "test", a.work / "eval-test",
                         results[best_variant]["infer"], box=rule)
    test_rows = [MethodRow.from_dict(row) for row in m["methods"]]
    chosen_row = next(t for t in test_rows if t.method == best_method)
    test = {"frames": report["frames"], "objects": report["objects"], "map50": m["map50"],
            "recall_class_aware": m["recall"], **chosen_row.figures(),
            "intervals": {f: bootstrap(chosen_row, f) for f in ("recall", "corrections_per_frame")},
            "methods": {t.method: t.figures() for t in test_rows}, "peers_missing": report.get("peers_missing")}
    recipes_seen = "the recipe, " if len(a.recipes) > 1 else ""
    selection = {"on": "val", "chosen": {"recipe": best_recipe, "variant": best_variant, "box_rule": rule},
                 "chosen_here": f"{recipes_seen}the tile imgsz and the merged box",
                 "top_on_val": list(picked["top"]), "gain": picked["gain"], "gain_interval": picked["gain_interval"],
                 "why": picked["why"]}
    print(f"chosen on val: {json.dumps(selection)}\non test: {json.dumps({k: test[k] for k in FIGURES})}", flush=True)
    best = best_recipe
    a.out.parent.mkdir(parents=True, exist_ok=True)
    for ext in (".pt", ".json"):
        shutil.copy(a.work / "models" / f"{best}{ext}", a.out.with_suffix(ext))
    card = json.loads(a.out.with_suffix(".json").read_text())  # the training run's card, as harvest train wrote it
    if earlier:  # --evaluate-only keeps what the training run measured (its recipe choice among them)
        card["training_run_comparison"] = earlier
    recording = {**RECIPES[best]["recording"], **variant_recording(best_variant), "merge_box": rule}
    card.update({"weights": a.out.name, "base_model": "models/harvest-demo.pt", "recipe": best, "recording": recording,
                 "comparison": results, "selection": selection, "test": test,
                 "data": "SeaDronesSee ODv2 (Varga et al., WACV 2022), the 160 validation frames in ../shared/realdata"})
    a.out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    rows = "\n".join(f"| {t.method} | {t.figures()['recall']:.3f} | {t.figures()['duplicates_per_object']:.3f} | "
                     f"{t.figures()['boxes_per_frame']:.1f} | {t.figures()['corrections_per_frame']:.2f} |"
                     for t in test_rows)
    lo, hi = test["intervals"]["recall"]
    infer = " ".join(results[best_variant]["infer"])
    a.out.with_suffix(".md").write_text(f"""# {a.out.name}: a model for real drone footage

- **Data**: SeaDronesSee Object Detection v2 (Varga, Kiefer, Messmer, Zell, "SeaDronesSee: A Maritime
  Benchmark for Detecting Humans in Open Water", WACV 2022), the 160 validation frames in
  `../shared/realdata/seadronessee`. **No licence from the authors**: research use only.
- **Classes**: swimmer; boat (includes jetski); buoy (includes life-saving appliances). The taxonomy's
  other classes (ship, drowning_person, garbage) have no training data here.
- **Recipe** (`make model-sds`, seed 0): the frames split by group (`harvest.model.sds_split`, the split of
  `make loop`); the seed and new-mission parts are ingested, `harvest export` cuts them (a grouped
  train/val split, val 0.2), and `harvest train` fine-tunes `models/harvest-demo.pt` for {results[best_variant]['epochs']} epochs.
- **Chosen on the validation half** of the held-out part ({results[best_variant]['val_frames']} frames, never
  trained on): {selection['chosen_here']}: **{best_variant}** with `{rule}` ({selection['why']}).{
  "" if recipes_seen else " The recipe was not chosen here: only it was evaluated (--recipes)."}{earlier_note(earlier)}
- **Record with**: `harvest record FRAMES --model models/{a.out.name}`: the card's `recording` says how
  (`{infer} --merge-box {rule}`).
- **sha256**: `{card['sha256']}`

Test: the held-out part's other half ({test['frames']} frames, {test['objects']} objects), which {
"no choice saw" if not earlier else "neither the tile imgsz nor the box choice saw (the recipe's did, above)"}, by `harvest evaluate` at conf 0.1, merged at IoS 0.8. An object is found when a box overlaps it at
IoU >= 0.5, whatever its class. Recall after the merge **{test['recall']:.3f}** (95 % bootstrap interval over
frames {lo:.3f}-{hi:.3f}), {test['duplicates_per_object']:.3f} duplicates per object; mAP50 {test['map50']:.3f}.
Every rule and peer on the same raw boxes:

| method | recall | duplicates per object | boxes per frame | operator corrections per frame |
| --- | --- | --- | --- | --- |
{rows}

Limits: 160 frames are few, most come from one North Sea flight, and each held-out half is about 25 frames.
""")
    print(f"kept {best}: {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(children.exit_code(main))
