"""The demo: a generated mission recorded with the bundled model, and pictures of the merge.

``harvest demo`` writes procedural water frames, records them with models/harvest-demo.pt at conf 0.1
(the method's setting) into the workspace mission ``demo``, and draws one recorded frame with the raw
predictions red and the merged boxes green, as in the method's figures.

``harvest demo --merge-scene`` needs no model: a fixed layout that shows each case the filter must get
right: duplicates of mixed classes on one boat, two boats close together that must stay two, a
swimmer by a boat that must keep its own box, a ship, buoys, a drowning person, floating garbage.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harvest.classes import Taxonomy
from harvest.merge.box_rules import DEFAULT_BOX_RULE
from harvest.merge.filter import Merged, merge_boxes
from harvest.synth import Scene, paint_objects, simulate_detections, water_image
from harvest.viz import draw_detections, save_png

# (class name, x1, y1, x2, y2, raw boxes the detector fires on it) in a 1280 x 720 frame
DEMO_LAYOUT = [
    ("boat", 120, 140, 330, 230, 6),
    ("swimmer", 296, 144, 326, 172, 3),  # by the bow, inside the boat's box: must keep its own box
    ("boat", 520, 120, 680, 190, 4),
    ("boat", 710, 120, 870, 190, 4),  # 30 px from the previous one: stays a separate boat
    ("ship", 900, 380, 1220, 520, 7),
    ("buoy", 300, 460, 330, 490, 2),
    ("buoy", 620, 560, 648, 588, 1),
    ("drowning_person", 180, 560, 214, 594, 4),
    ("garbage", 460, 300, 530, 330, 3),
    ("swimmer", 760, 600, 790, 630, 2),
]


# the mistakes a weak model makes: what each class is also called
CONFUSIONS = {
    "boat": ["ship"],
    "ship": ["boat"],
    "buoy": ["garbage"],
    "swimmer": ["drowning_person", "boat"],
    "drowning_person": ["swimmer"],
    "garbage": ["buoy"],
}


@dataclass(frozen=True)
class DemoResult:
    path: Path
    scene: Scene
    merged: Merged


def demo_scene(taxonomy: Taxonomy, seed: int = 7) -> Scene:
    rng = np.random.default_rng(seed)
    objects = np.array([row[1:5] for row in DEMO_LAYOUT], dtype=np.float64)
    classes = np.array([taxonomy.resolve(row[0]) for row in DEMO_LAYOUT])
    counts = np.array([row[5] for row in DEMO_LAYOUT])
    confusions = {taxonomy.resolve(k): [taxonomy.resolve(v) for v in vs] for k, vs in CONFUSIONS.items()}
    return simulate_detections(
        1280, 720, objects, classes, counts, rng, n_classes=len(taxonomy), confusions=confusions,
        min_part_size=40,
    )


def run_demo(out: str | Path, taxonomy: Taxonomy, *, threshold: float = 0.8, seed: int = 7,
             box: str = DEFAULT_BOX_RULE) -> DemoResult:
    """Generate the scene, merge its raw predictions (``box``: the merged box's geometry), write the PNG."""
    scene = demo_scene(taxonomy, seed)
    merged = merge_boxes(
        scene.boxes, scene.scores, scene.class_ids, threshold=threshold, protected=taxonomy.protected_ids, box=box
    )
    picture = paint_objects(
        water_image(scene.width, scene.height, seed=seed),
        scene.objects,
        [taxonomy.name(c) for c in scene.object_classes],
    )
    labels = [f"{taxonomy.name(c)} {s:.2f}" for c, s in zip(merged.class_ids, merged.scores, strict=True)]
    drawn = draw_detections(picture, scene.boxes, merged.boxes, labels)
    return DemoResult(path=save_png(drawn, out), scene=scene, merged=merged)


DEMO_FRAMES = 24


def write_demo_frames(folder: Path, taxonomy: Taxonomy, n: int = DEMO_FRAMES, seed: int = 100) -> list[Path]:
    """Procedural water frames (640 x 480 JPEG), written once; the same seed gives the same bytes."""
    import io

    from harvest.atomic import atomic_write_bytes
    from harvest.synth import labelled_scene

    paths = []
    for k in range(n):
        path = folder / f"demo_{k:03d}.jpg"
        if not path.exists():
            scene = labelled_scene(taxonomy.names, 640, 480, seed=seed + k, max_objects=7)
            buf = io.BytesIO()
            scene.image.save(buf, format="JPEG", quality=92)
            atomic_write_bytes(path, buf.getvalue())
        paths.append(path)
    return paths


def draw_recorded_frame(store, out: str | Path) -> Path | None:
    """The recorded frame with the most raw boxes: raw red, merged green with class and score."""
    from harvest.media import open_upright

    view = store.view()
    frames = view.frames()
    if not frames:
        return None
    best = max(frames, key=lambda f: len(view.detections(f.frame_id, kind="raw")))
    raw = [d.box for d in view.detections(best.frame_id, kind="raw")]
    merged = view.detections(best.frame_id, kind="merged")
    image = open_upright(store.root / best.original)
    drawn = draw_detections(image, np.array(raw).reshape(-1, 4), np.array([d.box for d in merged]).reshape(-1, 4),
                            [f"{d.class_name} {d.score:.2f}" for d in merged])
    return save_png(drawn, out)
