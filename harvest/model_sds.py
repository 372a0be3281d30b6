"""Build ``models/harvest-sds.pt``, a model for real drone footage, with the commands a user has.

``make model-sds`` runs, in a scratch workspace (seed 0 throughout):

1. ``harvest ingest`` the shared SeaDronesSee frames with their labels (jetski -> boat,
   life_saving_appliances -> buoy);
2. ``harvest export`` with a grouped train/val split (consecutive video frames stay together) --
   once as 640-px tiles (``--tile 640``) and once as whole frames;
3. ``harvest train`` each recipe from the demo weights;
4. ``harvest evaluate`` each model on the same held-out frames (the val groups), tiled or whole as
   it was trained, and keep the one with the higher recall at conf 0.1 after the merge.

The weights, their JSON card (written by ``harvest train``) and a Markdown card naming the data's
source and licence land in ``models/``. With the default 12 epochs it takes about 35 minutes on 2
CPU cores (15 min for the tile recipe, 12 for the whole-frame one, the rest exports and evaluation).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from harvest.resources import SOURCE_ROOT

SDS = SOURCE_ROOT.parent / "shared" / "realdata" / "seadronessee" / "val"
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
    out = subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"harvest {' '.join(map(str, args))} failed:\n{out.stdout}\n{out.stderr}")
    return out.stdout


def held_out_folder(export: Path, ws: Path, dest: Path) -> Path:
    """The export's val frames as an image folder with their YOLO labels (a mission to evaluate on)."""
    from harvest.store import MissionStore

    view = MissionStore.open(ws / "missions" / "sds").view()
    val = {f["frame_id"] for f in json.loads((export / "manifest.json").read_text())["files"] if f["split"] == "val"}
    for sub in ("images", "labels"):
        (dest / sub).mkdir(parents=True, exist_ok=True)
    for fid in sorted(val):
        src = Path(view.frame(fid).source_names[0])
        shutil.copy(src, dest / "images" / src.name)
        shutil.copy(src.parent.parent / "labels" / f"{src.stem}.txt", dest / "labels" / f"{src.stem}.txt")
    return dest


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--recipes", nargs="+", default=list(RECIPES), choices=list(RECIPES))
    p.add_argument("--work", type=Path, default=Path("/tmp/harvest-model-sds"))
    p.add_argument("--out", type=Path, default=SOURCE_ROOT / "models" / "harvest-sds.pt")
    a = p.parse_args(argv)
    if not SDS.is_dir():
        print(f"error: {SDS}: the shared SeaDronesSee frames are missing", file=sys.stderr)
        return 2
    shutil.rmtree(a.work, ignore_errors=True)
    ws = a.work / "ws"
    harvest("ingest", SDS, "--mission", "sds", "--workspace", ws, "--quiet", "--names", NAMES, "--class-map", CLASS_MAP)
    # the held-out frames: the val groups of a whole-frame export (a tiled export leaves out frames
    # whose tiles are all unsampled backgrounds), the same frames for every recipe
    split = a.work / "export-split"
    harvest("export", "--mission", "sds", "--workspace", ws, "--out", split, "--val", "0.25", "--seed", "0", "--quiet")
    held = held_out_folder(split, ws, a.work / "heldout")
    harvest("ingest", held, "--mission", "heldout", "--workspace", ws, "--quiet", "--names", NAMES,
            "--class-map", CLASS_MAP)
    results = {}
    for name in a.recipes:
        r = RECIPES[name]
        export = a.work / f"export-{name}"
        harvest("export", "--mission", "sds", "--workspace", ws, "--out", export, "--val", "0.25", "--seed", "0",
                "--quiet", *r["export"])
        t0 = time.perf_counter()
        harvest("train", export, "--model", SOURCE_ROOT / "models" / "harvest-demo.pt", "--epochs", a.epochs,
                "--imgsz", r["imgsz"], "--seed", "0", "--out-dir", a.work / "models", "--name", name, "--quiet")
        minutes = (time.perf_counter() - t0) / 60
        weights = a.work / "models" / f"{name}.pt"
        harvest("evaluate", "--model", weights, "--mission", "heldout", "--workspace", ws, "--imgsz", "640",
                "--out", a.work / f"eval-{name}", "--quiet", *r["infer"])
        report = json.loads((a.work / f"eval-{name}" / "report.json").read_text())
        m = report["models"][str(weights)]
        geometry = {g["rule"]: g for g in m["merge_geometry"] if g["size"] == "all"}
        results[name] = {"minutes": round(minutes, 1), "frames": report["frames"], "objects": report["objects"],
                         "map50": m["map50"], "recall_class_aware": m["recall"],
                         "found_after_merge": geometry["enclose"]["found_after"],
                         "recall_after_merge": geometry["enclose"]["found_after"] / max(1, report["objects"]),
                         "infer": r["infer"], "imgsz": r["imgsz"]}
        print(f"{name}: {json.dumps(results[name])}", flush=True)
    best = max(results, key=lambda k: (results[k]["recall_after_merge"], results[k]["map50"]))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    for ext in (".pt", ".json"):
        shutil.copy(a.work / "models" / f"{best}{ext}", a.out.with_suffix(ext))
    card = json.loads(a.out.with_suffix(".json").read_text())
    card.update({"weights": a.out.name, "recipe": best, "recording": RECIPES[best]["recording"], "comparison": results,
                 "data": "SeaDronesSee ODv2 (Varga et al., WACV 2022), the 160 validation frames in ../shared/realdata"})
    a.out.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    rows = "\n".join(f"| {k} | {v['minutes']} | {v['frames']} | {v['objects']} | {v['map50']:.3f} | "
                     f"{v['recall_after_merge']:.3f} |" for k, v in results.items())
    a.out.with_suffix(".md").write_text(f"""# {a.out.name}: a model for real drone footage

- **Data**: SeaDronesSee Object Detection v2 (Varga, Kiefer, Messmer, Zell, "SeaDronesSee: A Maritime
  Benchmark for Detecting Humans in Open Water", WACV 2022), the 160 validation frames in
  `../shared/realdata/seadronessee`. **No licence from the authors**: research use only.
- **Classes**: swimmer; boat (includes jetski); buoy (includes life-saving appliances). The taxonomy's
  other classes (ship, drowning_person, garbage) have no training data here.
- **Recipe** (`make model-sds`, seed 0): `harvest export` with a grouped split (val 0.25), then
  `harvest train` from `models/harvest-demo.pt` for {a.epochs} epochs; kept: **{best}**.
- **Record with**: `harvest record FRAMES --model models/{a.out.name} {' '.join(RECIPES[best]['infer'])}`.
- **sha256**: `{card['sha256']}`

Held-out frames: the val groups of the split, evaluated by `harvest evaluate` at conf 0.1, merged (IoS 0.8).

| recipe | train minutes | held-out frames | objects | mAP50 | recall after the merge (IoU 0.5, any class) |
| --- | --- | --- | --- | --- | --- |
{rows}

Limits: 160 frames are few, most come from one flight, and the held-out frames are few too.
""")
    print(f"kept {best}: {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
