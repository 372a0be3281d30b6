"""One ``harvest record`` as a library call: :func:`record` takes a :class:`RecordRun` (what to
record, into which mission, with which model, telemetry and camera) and :class:`RecordOptions`
(how), and does what the CLI does: load the model (tiled or whole), check its classes against the
taxonomy before creating anything, read the flight log, note the camera and the model in the
mission, record, and note the run. The CLI calls this and only prints; the notebook's example
records with the Recorder itself, on frames it has just made.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from harvest.classes import Taxonomy, parse_class_map
from harvest.onboard.detect import Detector
from harvest.onboard.live import STALL_S
from harvest.onboard.notes import note_model, note_run, open_or_create
from harvest.onboard.recorder import Recorder, RecordOptions, RecordSummary, iter_source
from harvest.onboard.sources import check_camera, describe_source
from harvest.resources import DEMO_WEIGHTS, REAL_WEIGHTS
from harvest.store import MissionStore

DEFAULT_HFOV_DEG, DEFAULT_PITCH_DEG = 82.0, -90.0


@dataclass(frozen=True)
class RecordRun:
    source: str  # an image folder, a glob, a video file or a camera index
    mission_root: Path
    model: Path | None = None  # None: the bundled demo model
    device: str = "cpu"
    class_map: str | None = None  # "person=swimmer,vessel=boat"
    telemetry: str | None = None  # a .tlog, .bin or DJI .SRT (None: a video's own .SRT beside it, if any)
    offset: float = 0.0  # seconds added to frame times before the telemetry join
    start: str | None = None  # a video's first frame time (ISO 8601)
    hfov: float | None = None  # camera field of view (degrees)
    camera_pitch: float | None = None  # degrees, -90 = straight down
    live: bool = False  # newest frame only (harvest.onboard.live): a camera or stream that may outrun the model
    max_fps: float | None = None  # with live: at most this many frames a second are taken
    speed: float = 1.0  # with live and a video file: play it at this many times its frame rate
    stall_s: float = STALL_S  # with live: a camera or stream this many seconds without a frame is said (and awaited)
    mavlink: str | None = None  # a pymavlink connection: udpin:0.0.0.0:14550, /dev/ttyACM0, tcp:host:port
    baud: int = 57600  # for a serial MAVLink link
    imgsz_given: bool = False  # the user chose options.imgsz (a fixed-size export then refuses another size)




def model_path(value: str | Path | None) -> Path:
    """The weights to load: the given path, else the bundled real-footage model, else the demo model
    (DetectorError if none is there)."""
    from harvest.onboard.detect import DetectorError

    if value:
        return Path(value)
    for weights in (REAL_WEIGHTS, DEMO_WEIGHTS):
        if weights.is_file():
            return weights
    raise DetectorError(f"{DEMO_WEIGHTS}: the bundled demo model is missing; `make model` rebuilds it")


CARD_FIELDS = ("tile", "tile_imgsz", "tile_overlap", "full_frame", "merge_box")
"""The settings a model card's ``recording`` may give (harvest.onboard.run.card_choices)."""


def card_settings(weights: Path, options: RecordOptions) -> RecordOptions:
    """``options`` with what the model card leaves to it filled in (:func:`card_choices`)."""
    return card_choices(weights, options)[0]


def card_choices(weights: Path, options: RecordOptions) -> tuple[RecordOptions, tuple[str, ...]]:
    """A model card may say how its model records (``recording``: the tile settings it was trained
    for, and the merged-box rule measured best for it); the tiles apply unless ``--tile`` was given
    (``--tile 0``: whole frames), with the card's tile imgsz unless ``--tile-imgsz`` was given and its
    full-frame pass unless ``--no-full-frame`` turned it off; the rule applies unless
    ``options.merge_box`` names one. An exported model's card (harvest.onboard.detect.card_path)
    carries the settings of the .pt it came from. Returns the options and which of
    :data:`CARD_FIELDS` came from the card, so whoever prints the settings can say so."""
    from harvest.merge.box_rules import BOX_RULES, DEFAULT_BOX_RULE
    from harvest.onboard.detect import source_card

    recording = source_card(weights).get("recording") or {}
    taken: list[str] = []
    if options.tile is None and "tile" in recording:
        taken.append("tile")  # a card's tile 0 says whole frames
    if options.tile is None and recording.get("tile"):
        changes = {"tile": _card_value(weights, recording, "tile", int)}
        if options.tile_imgsz is None and recording.get("tile_imgsz"):
            changes["tile_imgsz"] = _card_value(weights, recording, "tile_imgsz", int)
            taken.append("tile_imgsz")
        if "tile_overlap" in recording:
            changes["tile_overlap"] = _card_value(weights, recording, "tile_overlap", float)
            taken.append("tile_overlap")
        if "full_frame" in recording and options.full_frame:
            changes["full_frame"] = _card_value(weights, recording, "full_frame", bool)
            taken.append("full_frame")
        options = replace(options, **changes)
    if options.merge_box is None:
        box = recording.get("merge_box", DEFAULT_BOX_RULE)
        if box not in BOX_RULES:
            from harvest.onboard.detect import DetectorError, card_path

            raise DetectorError(f"{card_path(weights)}: recording.merge_box {box!r} is not a merged-box rule "
                                f"(one of {', '.join(BOX_RULES)}); fix the card or pass --merge-box")
        if "merge_box" in recording:
            taken.append("merge_box")
        options = replace(options, merge_box=box)
    return options, tuple(taken)


def _card_value(weights: Path, recording: dict, key: str, kind: type):
    """``recording[key]`` as ``kind`` (a whole number, a fraction or a yes/no); a value of another type
    is a DetectorError naming the card, not a crash halfway through loading the model."""
    value = recording[key]
    ok = isinstance(value, bool) if kind is bool else (
        isinstance(value, (int, float)) and not isinstance(value, bool) and (kind is float or value == int(value)))
    if not ok:
        from harvest.onboard.detect import DetectorError, card_path

        raise DetectorError(f"{card_path(weights)}: recording.{key} {value!r} is not a {kind.__name__}; fix the card "
                            "or pass the setting")
    return kind(value)


@dataclass(frozen=True)
class LoadedModel:
    """A model as it runs: the detector (tiled or whole), the options it runs with (the card's where
    the caller left them open, a fixed-size export's imgsz) and which of them its card gave."""

    weights: Path
    detector: Detector
    options: RecordOptions
    from_card: tuple[str, ...]

    @property
    def card(self) -> Path:
        from harvest.onboard.detect import card_path

        return card_path(self.weights)


def load_model(weights: Path, options: RecordOptions, *, device: str = "cpu",
               imgsz_given: bool = False) -> LoadedModel:
    """Load ``weights`` as ``harvest record`` runs them: the card's settings where ``options`` leave
    them open (:func:`card_choices`), the tile settings checked, the model at ``options.conf`` and
    ``options.imgsz``, a fixed-size export fitted (:func:`fit_fixed_size`), then tiled or whole.
    ``harvest record`` and ``harvest evaluate`` (and the app's Evaluate page) both build their
    detector here, so a model is evaluated exactly as it records. DetectorError / TileError name
    what is wrong."""
    from harvest.onboard.detect import YoloDetector
    from harvest.onboard.tiles import check_tile_settings

    options, from_card = card_choices(weights, options)
    if options.tile:
        check_tile_settings(options.tile, options.tile_overlap)
    base = YoloDetector(weights, conf=options.conf, imgsz=options.imgsz, device=device)
    options = fit_fixed_size(base, options, imgsz_given)
    return LoadedModel(Path(weights), options.detector(base.with_imgsz(options.imgsz)), options, from_card)


def fit_fixed_size(detector, options: RecordOptions, imgsz_given: bool) -> RecordOptions:
    """An export that takes one input size (NCNN) runs every pass at that size: the full frame and
    the tiles. A size the user asked for that it cannot take is an error that says what to do."""
    from harvest.onboard.detect import DetectorError

    size = getattr(detector, "fixed_imgsz", None)
    if size is None:
        return options
    hint = "export it again with --imgsz N, or record without --imgsz / --tile-imgsz"
    if imgsz_given and options.imgsz != size:
        raise DetectorError(f"{detector.path}: exported for imgsz {size} only, --imgsz {options.imgsz} asked; {hint}")
    if options.tile and options.tile_imgsz not in (None, size):
        raise DetectorError(f"{detector.path}: exported for imgsz {size} only, --tile-imgsz {options.tile_imgsz} "
                            f"asked; {hint}")
    return replace(options, imgsz=size, tile_imgsz=size if options.tile else options.tile_imgsz)


def read_track(path: str | Path | None, *, video: bool = False):
    """A flight log's track (harvest.telemetry.Track), or None without a log. A DJI .SRT is timed by
    its video: ``video`` when the frames are a video file's, else it joins on the drone's own clock
    in its cues (TelemetryError when they have none)."""
    if not path:
        return None
    from harvest.telemetry import read_log

    track = read_log(path)
    return track if video else track.by_date()


def telemetry_of(run: RecordRun) -> tuple[str | None, bool]:
    """The log to join and whether it was found rather than given: ``--telemetry``, else a video
    file's own DJI .SRT beside it (same stem), which DJI drones write with every video."""
    if run.telemetry or run.mavlink or run.live or describe_source(run.source)[0] != "video":
        return run.telemetry, False
    from harvest.telemetry_dji import srt_beside

    found = srt_beside(run.source)
    return (str(found), True) if found else (None, False)


def note_camera(store: MissionStore, hfov: float | None = None, pitch: float | None = None) -> None:
    """The camera goes into the mission once (ground positions of detections need it); given
    values replace what is there."""
    if hfov is None and pitch is None and "camera" in store.view().mission:
        return
    camera = {"hfov_deg": DEFAULT_HFOV_DEG if hfov is None else hfov,
              "pitch_deg": DEFAULT_PITCH_DEG if pitch is None else pitch}
    with store.transaction() as tx:
        tx.update_mission(camera=camera)


def record(run: RecordRun, options: RecordOptions, taxonomy: Taxonomy, *, progress=None,
           on_problem=None, on_notice=None) -> tuple[MissionStore, RecordSummary]:
    """Record ``run.source`` into ``run.mission_root``. Raises RecordError, DetectorError,
    StoreError, TelemetryError or TileError, each naming what is wrong; nothing is created before
    the model, its classes, the tile settings and the flight log have been checked. ``on_notice``
    gets what a person watching should know while it runs (a live link that went quiet, and back)."""
    from harvest.telemetry import TelemetryError, parse_time

    live = link = None
    if run.live:  # opened first: a camera or stream that cannot be opened creates nothing
        from harvest.onboard.live import LiveSource

        live = LiveSource(run.source, max_fps=run.max_fps, speed=run.speed, max_frames=options.max_frames,
                          stall_s=run.stall_s, on_notice=on_notice)
        options = replace(options, batch=1)  # the newest frame goes straight to the model
    else:
        check_camera(run.source)  # before the model loads (it imports OpenCV) and before any mission exists
    try:
        weights = model_path(run.model)
        loaded = load_model(weights, options, device=run.device, imgsz_given=run.imgsz_given)
        detector, options = loaded.detector, loaded.options
        class_map = parse_class_map(run.class_map)
        taxonomy.map_names(detector.names, class_map)  # unknown model classes: fail before creating anything
        telemetry, found = telemetry_of(run)
        try:
            track = read_track(telemetry, video=not run.live and describe_source(run.source)[0] == "video")
        except TelemetryError as exc:
            if not found:
                raise
            raise TelemetryError(f"{exc} (found beside the video: move it away to record without it)") from None
        start = parse_time(run.start) if run.start else None
        store = open_or_create(run.mission_root)
        note_camera(store, run.hfov, run.camera_pitch)
        if run.mavlink:  # positions from the flight controller, its raw stream kept beside the mission
            from harvest.onboard.mavlink_live import MavlinkLink

            track = link = MavlinkLink(run.mavlink, baud=run.baud, tlog=store.root / "mavlink.tlog")
        recorder = Recorder(store, detector, taxonomy, options, class_map=class_map, track=track, offset=run.offset,
                            on_problem=on_problem)
        note_model(store, detector, options)
        items = live.frames() if live is not None else iter_source(run.source, options.every, options.max_frames, start)
        summary = recorder.run(items, progress=progress, stop_source=live.stop if live is not None else None)
    finally:
        if live is not None:
            live.close()
        if link is not None:
            link.close()
    summary.live = live.stats if live is not None else None
    if link is not None:
        summary.link = link.state()
        with store.transaction() as tx:  # the link as it was, for whoever reviews the mission
            tx.update_mission(links=[*tx.mission.get("links", []), summary.link])
    summary.model = weights.name
    if telemetry:
        summary.telemetry = f"{Path(telemetry).name}{' (found beside the video)' if found else ''}"
    # the full-frame size too: a fixed-size export runs at its own size, not the one asked for
    summary.tiles = {**detector.settings(), "imgsz": options.imgsz} if hasattr(detector, "settings") else None
    note_run(store, detector, options, run.source, summary)
    return store, summary
