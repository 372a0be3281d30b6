"""The merge on a generated scene, drawn as in the method's figures (raw red, merged green).

A fixed layout that shows each case the filter must get right: duplicates of mixed classes on one
boat, two boats close together that must stay two, a swimmer beside a boat that must keep its own
box, a ship, buoys, a drowning person and floating garbage.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harvest.classes import Taxonomy
from harvest.merge import Merged, merge_boxes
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


def run_demo(out: str | Path, taxonomy: Taxonomy, *, threshold: float = 0.8, seed: int = 7) -> DemoResult:
    """Generate the scene, merge its raw predictions, write the PNG to ``out``."""
    scene = demo_scene(taxonomy, seed)
    merged = merge_boxes(
        scene.boxes, scene.scores, scene.class_ids, threshold=threshold, protected=taxonomy.protected_ids
    )
    picture = paint_objects(
        water_image(scene.width, scene.height, seed=seed),
        scene.objects,
        [taxonomy.name(c) for c in scene.object_classes],
    )
    labels = [f"{taxonomy.name(c)} {s:.2f}" for c, s in zip(merged.class_ids, merged.scores, strict=True)]
    drawn = draw_detections(picture, scene.boxes, merged.boxes, labels)
    return DemoResult(path=save_png(drawn, out), scene=scene, merged=merged)
