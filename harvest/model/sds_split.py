"""The SeaDronesSee frames split by group: one split for the bundled model and for the loop.

``harvest.model.sds`` (``make model-sds``) trains on the seed and new-mission parts and reports its
figures on the held-out part; ``bench/loop_real.py`` (``make loop``) trains model A on the seed part,
records and corrects the new mission, and evaluates A and B on the same held-out part. So the bundled
model's figures and the loop's compare frame for frame.

A group is what must not straddle parts, or near-identical frames would sit on both sides: a video's
frames are cut where the frame number jumps by more than ``harvest.dataset.export.VIDEO_GAP``, then into clips
of about ``clip`` consecutive frames (the 101-frame North Sea video would otherwise be one group, two
thirds of the data); the fixed-wing stills are cut into flights where two shots are more than
``FLIGHT_GAP_S`` apart. The groups come from the data's COCO metadata (``coco/instances_val_subset.json``).
"""

from __future__ import annotations

import json
import math
import random
import shutil
from collections import defaultdict
from datetime import datetime
from pathlib import Path

import numpy as np

from harvest.dataset.export import VIDEO_GAP
from harvest.resources import SOURCE_ROOT

SDS = SOURCE_ROOT.parent / "shared" / "realdata" / "seadronessee" / "val"
COCO = SDS.parent / "coco" / "instances_val_subset.json"
PARTS = ("seed", "new", "heldout")
SHARES = (0.4, 0.3, 0.3)
"""The parts' default shares of the frames (with split seed 0: 57 / 52 / 51 frames)."""
HELDOUT_PARTS, HELDOUT_SHARES = ("val", "test"), (0.5, 0.5)
"""The held-out part's halves (``heldout_parts``): where choices are made, and where they are reported."""
FLIGHT_GAP_S = 300.0
"""Two stills more than this many seconds apart belong to different flights."""


def frame_groups(coco_json: Path = COCO, clip: int = 10, flight_gap_s: float = FLIGHT_GAP_S) -> dict[str, dict]:
    """file name -> {"group", "kind" (video/stills), "source" (the video or drone), "order"} for every
    image of the COCO file (see the module docstring for what a group is)."""
    images = json.loads(Path(coco_json).read_text())["images"]
    videos, stills = defaultdict(list), defaultdict(list)
    for im in images:
        src = im.get("source") or {}
        if "video" in src:
            videos[src["video"]].append((int(src["frame_no"]), im["file_name"]))
        else:
            meta = im.get("meta") or {}
            when = im.get("date_time") or meta.get("date_time") or meta.get("datetime(utc)")
            stills[str(src.get("drone", "stills"))].append((_seconds(when), im["file_name"]))
    out: dict[str, dict] = {}
    for video, frames in sorted(videos.items()):
        frames.sort()
        runs: list[list[tuple[int, str]]] = []
        for no, name in frames:
            if not runs or no - runs[-1][-1][0] > VIDEO_GAP:
                runs.append([])
            runs[-1].append((no, name))
        for r, run in enumerate(runs):
            n_clips = max(1, round(len(run) / clip))  # clips of about ``clip`` frames, evenly cut
            for k, (no, name) in enumerate(run):
                out[name] = {"group": f"video:{video}:{r}:{k * n_clips // len(run)}", "kind": "video",
                             "source": video, "order": no}
    for drone, shots in sorted(stills.items()):
        shots.sort()
        flight, prev = 0, None
        for t, name in shots:
            if prev is not None and t - prev > flight_gap_s:
                flight += 1
            out[name] = {"group": f"stills:{drone}:{flight}", "kind": "stills", "source": drone, "order": t}
            prev = t
    return out


def _seconds(when) -> float:
    if not when:
        return math.inf
    return datetime.fromisoformat(str(when).replace(" ", "T")).timestamp()


def split_parts(groups: dict[str, dict], seed: int = 0, shares=SHARES, parts=PARTS) -> dict[str, str]:
    """file name -> part (seed / new / heldout, or ``parts``), whole groups only, deterministic for a seed."""
    parts = tuple(parts)
    if len(shares) != len(parts):
        raise ValueError(f"{len(shares)} shares for {len(parts)} parts")
    total = sum(shares)
    shares = [s / total for s in shares]
    members = defaultdict(list)
    for name, g in groups.items():
        members[g["group"]].append(name)
    part_of_group: dict[str, str] = {}
    count = dict.fromkeys(parts, 0)
    # videos: contiguous runs of clips along the timeline, the parts' order along it drawn per video
    by_video = defaultdict(list)
    for gid, names in members.items():
        g = groups[names[0]]
        if g["kind"] == "video":
            by_video[g["source"]].append((min(groups[n]["order"] for n in names), gid))
    for video, clips in sorted(by_video.items()):
        clips.sort()
        order = list(range(len(parts)))
        random.Random(f"{seed}:{video}").shuffle(order)
        edges = np.cumsum([shares[i] for i in order])
        for k, (_, gid) in enumerate(clips):
            pos = (k + 0.5) / len(clips)
            part = parts[order[min(int(np.searchsorted(edges, pos)), len(order) - 1)]]
            part_of_group[gid] = part
            count[part] += len(members[gid])
    # stills: whole flights, each to the part furthest below its share
    flights = sorted(gid for gid in members if gid not in part_of_group)
    random.Random(f"{seed}:stills").shuffle(flights)
    n = len(groups)
    for gid in flights:
        part = max(parts, key=lambda p: (shares[parts.index(p)] * n - count[p], -parts.index(p)))
        part_of_group[gid] = part
        count[part] += len(members[gid])
    return {name: part_of_group[g["group"]] for name, g in groups.items()}


def heldout_parts(part_of: dict[str, str], groups: dict[str, dict], seed: int = 0) -> dict[str, str]:
    """The held-out part cut again by group, in halves: file name -> ``val`` or ``test``.

    The bundled model (``make model-sds``) trained on the seed and new parts only, so both halves are
    frames it never saw: ``val`` is where the tile size and the merged-box rule are chosen, ``test``
    is where they are reported, and no choice has seen it (the merge study, ``bench/merge_peers.py``).
    The video clips go in two contiguous runs along the timeline, the stills' flights whole."""
    held = {n: groups[n] for n, p in part_of.items() if p == "heldout"}
    return split_parts(held, seed=seed, shares=HELDOUT_SHARES, parts=HELDOUT_PARTS)


def limit_part(names: list[str], groups: dict[str, dict], limit: int | None) -> list[str]:
    """The first ``limit`` frames of a part, whole groups first (in group order), for smoke runs."""
    ordered = sorted(names, key=lambda n: (groups[n]["group"], groups[n]["order"], n))
    return ordered if limit is None else ordered[:limit]


def write_part(names: list[str], dest: Path, sds: Path = SDS) -> Path:
    """The frames as an image folder with their YOLO labels (what ``harvest ingest`` takes)."""
    for sub in ("images", "labels"):
        (dest / sub).mkdir(parents=True, exist_ok=True)
    for name in names:
        stem = Path(name).stem
        shutil.copy(sds / "images" / name, dest / "images" / name)
        shutil.copy(sds / "labels" / f"{stem}.txt", dest / "labels" / f"{stem}.txt")
    return dest


def part_names(part_of: dict[str, str], part: str) -> list[str]:
    """The file names of one part, sorted."""
    return sorted(n for n, q in part_of.items() if q == part)
