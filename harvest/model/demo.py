"""Build the bundled demo model: a small YOLO trained on procedural water scenes by harvest itself.

``make model`` runs this. The model is deliberately weak (little, synthetic, off-domain data), like the
on-board models the method starts from: it fires several boxes of mixed classes on one object at
conf 0.1, which is what the merge filter and the review step are for.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from harvest.atomic import atomic_write_text
from harvest.classes import load_taxonomy
from harvest.model.train import train_yolo
from harvest.resources import DEMO_WEIGHTS
from harvest.synth import write_yolo_dataset


def build(out: Path, *, n_train: int, n_val: int, epochs: int, imgsz: int, seed: int) -> Path:
    taxonomy = load_taxonomy()
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="harvest-demo-data-") as tmp:
        # objects at the pixel size they have in the 640 px demo frames, so a model trained fast on
        # small frames finds them at full resolution (YOLO works in pixels, not in image fractions)
        data = write_yolo_dataset(Path(tmp), taxonomy.names, n_train=n_train, n_val=n_val,
                                  width=imgsz, height=imgsz * 3 // 4, seed=seed, object_scale=1.0)
        result = train_yolo(
            data, out, model="yolov8n.yaml", epochs=epochs, imgsz=imgsz, seed=seed,
            card_extra={"data": f"harvest.synth procedural water scenes: {n_train} train / {n_val} val, seed {seed}",
                        "built_by": "python -m harvest.model.demo (make model)"},
        )
    minutes = (time.perf_counter() - started) / 60
    card = result.card.read_text()
    atomic_write_text(out.with_suffix(".md"), _model_card_md(out, taxonomy.names, n_train, n_val, epochs,
                                                              imgsz, seed, result.metrics, minutes, card))
    return out


def _model_card_md(out, names, n_train, n_val, epochs, imgsz, seed, metrics, minutes, card_json) -> str:
    import json

    sha = json.loads(card_json)["sha256"]
    rows = "\n".join(f"| {k} | {v} |" for k, v in metrics.items())
    return f"""# {out.name} — the bundled demo model

- **What**: YOLOv8n (built from Ultralytics' own `yolov8n.yaml`, no pretrained weights), trained by
  `make model` (`python -m harvest.model.demo`) on CPU in about {minutes:.0f} min.
- **Classes** (ids 0..{len(names) - 1}, labels/classes.yaml): {", ".join(names)}.
- **Data**: {n_train} train / {n_val} val procedural water scenes from `harvest.synth` (waves, glint,
  boats with wakes, ships, buoys, swimmers, drowning people, floating garbage), seed {seed};
  {imgsz} px frames with objects at their size in 640 px frames, so it runs best at imgsz 640.
- **Training**: {epochs} epochs, imgsz {imgsz}, amp off, offline.
- **sha256**: `{sha}`
- **Intended use**: the demo mission and tests. It has never seen a real drone frame; on real
  footage it is as weak as the method's starting models, which is the point of the review loop.

| final validation metric (synthetic val set) | value |
| --- | --- |
{rows}
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", type=Path, default=DEMO_WEIGHTS)
    p.add_argument("--train", type=int, default=200)
    p.add_argument("--val", type=int, default=40)
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--imgsz", type=int, default=320)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    out = build(a.out, n_train=a.train, n_val=a.val, epochs=a.epochs, imgsz=a.imgsz, seed=a.seed)
    print(f"demo model: {out} (card: {out.with_suffix('.md')})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
