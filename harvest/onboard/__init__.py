"""The on-board stage: frames from files, video, a camera or a stream -> YOLO at conf 0.1 (whole, or
tiles plus the full frame) -> the merge filter -> the mission log.

``record(RecordRun, RecordOptions, taxonomy)`` (harvest.onboard.run) is the one entry point the CLI,
the app and the notebook call; ``Recorder`` (harvest.onboard.recorder) is the pipeline it drives;
``YoloDetector`` (harvest.onboard.detect) is the only Ultralytics import; ``TiledDetector``
(harvest.onboard.tiles) slices frames; harvest.onboard.sources, .live and .mavlink_live read the inputs.
"""

from harvest.onboard.detect import Detector, DetectorError, YoloDetector, card_path, source_card
from harvest.onboard.options import RecordOptions, RecordSummary
from harvest.onboard.recorder import Recorder
from harvest.onboard.run import RecordRun, record
from harvest.onboard.sources import RecordError
from harvest.onboard.tiles import TiledDetector, TileError, tile_windows

__all__ = ["Detector", "DetectorError", "RecordError", "RecordOptions", "RecordRun", "RecordSummary", "Recorder",
           "TileError", "TiledDetector", "YoloDetector", "card_path", "record", "source_card", "tile_windows"]
