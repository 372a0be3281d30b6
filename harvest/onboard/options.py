"""What one recording is asked to do (``RecordOptions``) and what it did (``RecordSummary``).

They live apart from the recorder so that the mission's notes (harvest.onboard.notes), the CLI's
parser and the recorder can all name them without importing each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from harvest.merge.box_rules import DEFAULT_BOX_RULE
from harvest.onboard.sources import SourceProblem

if TYPE_CHECKING:
    from harvest.onboard.live import LiveStats

CROPS = ("ground", "onboard")
"""Where the merged boxes' crops are cut: on the ground (the gallery and the notebook cut them from the
originals on first use, harvest.review.crops) or on board (the recorder writes them beside the originals)."""
DEFAULT_CROPS = "ground"
"""Measured (bench/record_cost.py, README "On the drone"): with crops on the ground, recording stayed
within +10 % of Ultralytics predict / SAHI for every format (one row's +25 % was -37 % run again);
cutting and encoding crops on board missed it on OpenVINO whole frames (+42 % at 640)."""
REDUCED_DECODE_MARGIN = 2.0
"""With crops on the ground, a whole-frame run decodes a JPEG reduced (libjpeg's DCT scaling, by 2, 4
or 8) while its long side stays at least this many times imgsz. Chosen on the SeaDronesSee frames of
the split's seed and new parts so that the merged boxes match a whole decode's (>= 95 % at IoU 0.5,
counts within 5 %); reported on the held-out part (bench/reduced_decode.py)."""


@dataclass(frozen=True)
class RecordOptions:
    conf: float = 0.1
    imgsz: int = 640
    merge_threshold: float = 0.8
    metric: str = "ios"
    merge_box: str | None = None  # how a cluster becomes one box (harvest.merge.box_rules); None: the model
    # card's recording.merge_box where harvest.onboard.run reads one, else DEFAULT_BOX_RULE
    every: int = 1
    batch: int = 8
    strict: bool = False
    max_frames: int | None = None
    tile: int | None = None  # tiled inference (harvest.onboard.tiles): tile side in px; None: the whole frame only
    tile_overlap: float = 0.2
    full_frame: bool = True  # with tiles, also a pass over the whole frame at imgsz
    tile_imgsz: int | None = None  # inference size of a tile (default: the tile size)
    tile_batch: int | None = None  # tiles per model call (default: 1 on a CPU, 16 on a GPU)
    crops: str = DEFAULT_CROPS  # one of CROPS

    def __post_init__(self):
        if self.crops not in CROPS:
            raise ValueError(f"crops must be one of {', '.join(CROPS)}, not {self.crops!r}")

    @property
    def decode_at_least(self) -> int | None:
        """The long side a frame may be decoded down to (harvest.media.decode_image ``at_least``);
        None: whole. Only whole-frame runs with crops on the ground: tiles and crops want every pixel."""
        if self.crops != "ground" or self.tile:
            return None
        return math.ceil(REDUCED_DECODE_MARGIN * self.imgsz)

    @property
    def box_rule(self) -> str:
        """The merged-box rule a run with these options uses: ``merge_box``, else the default."""
        return self.merge_box or DEFAULT_BOX_RULE

    def detector(self, base):
        """``base`` (a YoloDetector at ``imgsz``) as these options run it: tiled or whole."""
        from harvest.onboard.tiles import make_detector

        return make_detector(base, tile=self.tile, overlap=self.tile_overlap, full_frame=self.full_frame,
                             tile_imgsz=self.tile_imgsz, tile_batch=self.tile_batch)


@dataclass
class RecordSummary:
    frames: int = 0  # new frames recorded
    already: int = 0  # frames the mission had already
    raw: int = 0
    merged: int = 0
    skipped: list[SourceProblem] = field(default_factory=list)
    seconds: float = 0.0
    model_seconds: float = 0.0
    commits: int = 0
    orphans_removed: int = 0  # files a killed run had written but never committed
    ground_truth: int = 0  # of the frames recorded, those that were in the mission as labelled ground truth
    interrupted: bool = False  # stopped by Ctrl-C or SIGTERM; everything taken so far is committed
    placed: int = 0  # frames recorded with a position (telemetry, a live link or EXIF GPS)
    link: dict | None = None  # the state of a live MAVLink link (harvest.onboard.mavlink_live)
    live: LiveStats | None = None  # the counts of a live capture
    model: str = ""  # the weights file's name
    tiles: dict | None = None  # the tile settings used (harvest.onboard.tiles.TiledDetector.settings), None: whole frames
    merge_box: str | None = None  # the merged-box rule used (harvest.merge.box_rules)
    telemetry: str | None = None  # the flight log joined, as the summary names it ("DJI_0001.SRT (found beside the video)")

    def line(self) -> str:
        rate = self.frames / self.seconds if self.seconds > 0 else 0.0
        truth = f"; {self.ground_truth} of them ingested ground truth, now with predictions" if self.ground_truth else ""
        if self.live is not None:
            truth += f"; {self.live.line()}"
        if self.link is not None:
            truth += (f"; mavlink: {self.link['messages']} messages, {self.link['positions']} positions, "
                      f"{self.link['gaps']} gaps, {self.frames - self.placed} frames without a position")
        if self.telemetry is not None:
            truth += f"; positions from {self.telemetry}: {self.placed} of {self.frames} frames placed"
        if self.interrupted:
            truth += "; interrupted, all taken frames committed"
        return (
            f"{self.frames} frames recorded ({self.already} already in the mission{truth}), {self.raw} raw boxes -> "
            f"{self.merged} merged, {len(self.skipped)} skipped, {rate:.1f} frames/s"
        )
