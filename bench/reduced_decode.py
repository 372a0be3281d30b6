"""Study: does the model find the same objects in a frame decoded reduced? (issue 19, part 3)

A whole-frame run with crops on the ground decodes a JPEG at 1/2, 1/4 or 1/8 of its size (libjpeg's
DCT scaling) while its long side stays at least ``margin`` x imgsz (harvest.onboard.options
REDUCED_DECODE_MARGIN). The model then sees a picture averaged down by the decoder instead of
Ultralytics' own linear resize of the whole frame, so its boxes may move. This compares, per frame,
the merged boxes (the bundled model, whole frames, conf 0.1, the recorder's merge) from a whole
decode with those from each candidate margin's reduced decode:

- *matched*: the share of the whole decode's merged boxes that a reduced-decode box matches one to one
  at IoU >= 0.5 (any class, greedy by IoU);
- *count*: reduced-decode boxes / whole-decode boxes.

The margin is chosen on the split's seed and new parts (harvest.model.sds_split): the smallest
margin whose every camera (frame size) keeps >= 95 % matched and counts within 5 %; the held-out
part reports it. Frames a margin does not reduce count as matched (they are the whole decode).

    .venv/bin/python bench/reduced_decode.py
    .venv/bin/python bench/reduced_decode.py --imgsz 640 --margins 1.5 2
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from harvest.media import decode_image, reduction
from harvest.merge.filter import merge_boxes
from harvest.onboard.detect import YoloDetector
from harvest.onboard.options import REDUCED_DECODE_MARGIN, RecordOptions
from harvest.onboard.run import REAL_WEIGHTS, card_settings

MATCHED, COUNT = 0.95, 0.05


def merged(detector, rgb: np.ndarray, scale: tuple[float, float], box_rule: str) -> np.ndarray:
    raw = detector.predict([rgb])[0]
    sx, sy = scale
    boxes = raw.boxes * np.array([sx, sy, sx, sy])
    m = merge_boxes(boxes, raw.scores, raw.class_ids, threshold=0.8, metric="ios", box=box_rule)
    return m.boxes


def matched(a: np.ndarray, b: np.ndarray) -> int:
    """Boxes of ``a`` matched one to one by boxes of ``b`` at IoU >= 0.5, greedy by IoU."""
    if not len(a) or not len(b):
        return 0
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = lambda z: (z[:, 2] - z[:, 0]) * (z[:, 3] - z[:, 1])  # noqa: E731
    iou = inter / (area(a)[:, None] + area(b)[None, :] - inter)
    hits, used_a, used_b = 0, set(), set()
    for i, j in sorted(zip(*np.nonzero(iou >= 0.5), strict=True), key=lambda ij: -iou[ij]):
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            hits += 1
    return hits


def study(names: list[str], images: Path, detector, imgsz: int, margins: list[float], box_rule: str) -> dict:
    """{margin: {frame size: {"frames", "factor", "whole", "reduced", "matched"}}} over ``names``."""
    out: dict = {m: defaultdict(lambda: {"frames": 0, "factors": set(), "whole": 0, "reduced": 0, "matched": 0})
                 for m in margins}
    for name in names:
        data = (images / name).read_bytes()
        whole = decode_image(data, name)
        ref = merged(detector, whole.rgb, (1.0, 1.0), box_rule)
        by_factor: dict[int, np.ndarray] = {1: ref}
        for m in margins:
            factor = reduction(whole.width, whole.height, math.ceil(m * imgsz))
            if factor not in by_factor:
                small = decode_image(data, name, at_least=math.ceil(m * imgsz))
                by_factor[factor] = merged(detector, small.rgb, (small.width / small.rgb.shape[1],
                                                                 small.height / small.rgb.shape[0]), box_rule)
            got = by_factor[factor]
            cell = out[m][f"{whole.width}x{whole.height}"]
            cell["frames"] += 1
            cell["factors"].add(factor)
            cell["whole"] += len(ref)
            cell["reduced"] += len(got)
            cell["matched"] += matched(ref, got)
    return {m: {size: {**c, "factors": sorted(c["factors"])} for size, c in cells.items()} for m, cells in out.items()}


def camera(size: str) -> str:
    w = int(size.split("x")[0])
    return "4K" if w >= 3000 else "full HD" if w >= 1900 else "fixed-wing stills"


def by_camera(cells: dict) -> dict:
    out: dict = defaultdict(lambda: {"frames": 0, "factors": set(), "whole": 0, "reduced": 0, "matched": 0})
    for size, c in cells.items():
        o = out[camera(size)]
        for k in ("frames", "whole", "reduced", "matched"):
            o[k] += c[k]
        o["factors"] |= set(c["factors"])
    return dict(out)


def passes(cell: dict) -> bool:
    if not cell["whole"]:
        return True
    return cell["matched"] / cell["whole"] >= MATCHED and abs(cell["reduced"] / cell["whole"] - 1) <= COUNT


def lines(title: str, result: dict) -> list[str]:
    rows = [f"\n{title}", "| margin x imgsz | camera | frames | decoded at | whole-decode boxes | matched | count |",
            "| ---: | --- | ---: | --- | ---: | ---: | ---: |"]
    for m, cells in result.items():
        for cam, c in sorted(by_camera(cells).items()):
            share = c["matched"] / c["whole"] if c["whole"] else 1.0
            count = c["reduced"] / c["whole"] if c["whole"] else 1.0
            at = ", ".join("whole" if f == 1 else f"1/{f}" for f in sorted(c["factors"]))
            rows.append(f"| {m:g} | {cam} | {c['frames']} | {at} | {c['whole']} | {share:.1%} | {count:.2f} |")
    return rows


def main(argv=None) -> int:
    from harvest.model.sds_split import COCO, SDS, frame_groups, part_names, split_parts

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--imgsz", type=int, nargs="+", default=[640, 320])
    p.add_argument("--margins", type=float, nargs="+", default=[1.0, 1.5, 2.0, 3.0])
    p.add_argument("--model", type=Path, default=REAL_WEIGHTS)
    p.add_argument("--out", default="bench/results/reduced_decode.json")
    a = p.parse_args(argv)
    if not COCO.is_file():
        print(f"no SeaDronesSee frames under {SDS}: this study needs ../shared/realdata", file=sys.stderr)
        return 2
    part_of = split_parts(frame_groups(COCO), seed=0)
    choose = part_names(part_of, "seed") + part_names(part_of, "new")
    report = part_names(part_of, "heldout")
    box_rule = card_settings(a.model, RecordOptions(tile=0)).box_rule
    results, chosen = {}, {}
    for imgsz in a.imgsz:
        detector = YoloDetector(a.model, conf=0.1, imgsz=imgsz)
        picked = study(choose, SDS / "images", detector, imgsz, a.margins, box_rule)
        ok = [m for m in a.margins if all(passes(c) for c in by_camera(picked[m]).values())]
        chosen[imgsz] = min(ok) if ok else None
        print("\n".join(lines(f"imgsz {imgsz}, the seed and new parts ({len(choose)} frames): choosing", picked)))
        margins = [chosen[imgsz]] if chosen[imgsz] else []
        margins += [m for m in [REDUCED_DECODE_MARGIN] if m not in margins]
        held = study(report, SDS / "images", detector, imgsz, margins, box_rule)
        print("\n".join(lines(f"imgsz {imgsz}, the held-out part ({len(report)} frames), never chosen on", held)))
        results[imgsz] = {"choose": picked, "heldout": held}
        print(f"\nimgsz {imgsz}: smallest margin passing on every camera of the choosing part: {chosen[imgsz]} "
              f"(harvest uses {REDUCED_DECODE_MARGIN})", flush=True)
    one = max(chosen.values(), default=None) if None not in chosen.values() else None
    print(f"one margin for every imgsz (the largest chosen): {one}; harvest uses {REDUCED_DECODE_MARGIN}")
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"chosen": chosen, "one": one, "results": results}, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
