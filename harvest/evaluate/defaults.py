"""Which model, at which settings, an evaluation of a mission starts from, and a sentence saying why.

A mission notes the model that recorded it (``mission.model.sha256``, harvest.onboard.notes) and how
it ran (``parameters``: imgsz, the merged box, the tiles). Evaluating with another model or other
settings measures something nobody flew (the Evaluate page used to start from harvest-demo.pt on
whole frames, whatever the mission). So the start is that model, found by its sha256 among the
models here (the workspace's ``models/``, ``harvest train``'s folder and the bundled ones, weights
and exports), at the recorded settings. A mission whose model is not here (recorded on a drone with
an export left there, or ingested labels, which name no model) starts from the bundled real-footage
model at the settings its card names, as ``harvest record`` would run it, and the reason says so.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

from harvest.evaluate.report import EvaluateOptions
from harvest.merge.box_rules import BOX_RULES, DEFAULT_BOX_RULE
from harvest.resources import bundled
from harvest.store import MissionStore
from harvest.workspace import models_dir


@dataclass(frozen=True)
class EvaluateDefault:
    model: Path
    label: str  # the model's name among :func:`available_models`
    options: EvaluateOptions
    recorded: bool  # the mission's own model at its recorded settings (False: the fallback)
    reason: str


def model_folders(workspace: Path) -> list[Path]:
    """Where models are looked for: the workspace's models/, harvest train's default, the bundled."""
    folders: list[Path] = []
    for folder in (Path(workspace) / "models", models_dir(), bundled("models")):
        if folder.is_dir() and all(folder.resolve() != f.resolve() for f in folders):
            folders.append(folder)
    return folders


def available_models(workspace: Path) -> dict[str, Path]:
    """label -> model (a .pt, an .onnx, an OpenVINO or NCNN folder) in :func:`model_folders`; the
    label is the file name, with its folder's name before it where two folders hold the same name."""
    from harvest.onboard.detect import EXPORT_FOLDERS

    found: list[Path] = []
    for folder in model_folders(workspace):
        found += sorted(p for p in folder.iterdir() if (p.is_file() and p.suffix.lower() in (".pt", ".onnx"))
                        or (p.is_dir() and p.name.endswith(tuple(EXPORT_FOLDERS))))
    names = [p.name for p in found]
    return {(p.name if names.count(p.name) == 1 else f"{p.parent.name}/{p.name}"): p for p in found}


def evaluation_default(store: MissionStore, workspace: Path) -> EvaluateDefault:
    """The model and settings to evaluate ``store`` with first (see the module docstring)."""
    mission = store.view().mission
    noted = mission.get("model") if isinstance(mission.get("model"), dict) else {}
    sha = noted.get("sha256") if isinstance(noted.get("sha256"), str) else None
    models = available_models(workspace)
    name = store.name
    for label, path in models.items():
        if sha and _sha256(path) == sha:
            options = _recorded_options(mission.get("parameters"), path)
            return EvaluateDefault(path, label, options, True,
                                   f"{name} was recorded with {label} (found by its sha256 in {path.parent}), and "
                                   f"is evaluated as it recorded: {describe(options)}.")
    path, options = _fallback()
    label = next((k for k, p in models.items() if p == path), path.name)
    if sha:
        why = (f"{name} was recorded with {Path(str(noted.get('path') or '?')).name} (sha256 {sha[:12]}), which "
               f"is not among the models here (recorded on a drone, or brought in from elsewhere)")
    elif noted:
        why = f"{name} does not say which weights recorded it (its model note has no sha256)"
    else:
        why = f"{name} names no model that recorded it (its frames came in through harvest ingest)"
    return EvaluateDefault(path, label, options, False,
                           f"{why}: the bundled real-footage model {label} is chosen instead, as harvest record runs "
                           f"it: {describe(options)}.")


def describe(options: EvaluateOptions) -> str:
    """The settings in words, as ``harvest record`` prints them."""
    if options.tile:
        how = f"tiles of {options.tile} px at imgsz {options.tile_imgsz or options.tile}"
        how += f" plus the whole frame at {options.imgsz}" if options.full_frame else " (no whole-frame pass)"
    else:
        how = f"whole frames at imgsz {options.imgsz}"
    return f"{how}, merged box {options.merge_box}"


def _recorded_options(parameters, model: Path) -> EvaluateOptions:
    """The settings a mission's ``parameters`` say it recorded with, nothing left open: no ``tiles``
    is whole frames (record notes tiles only when it tiled); what is malformed is what ``model``'s
    card says, as harvest record would run it, else the defaults."""
    base = EvaluateOptions()
    if not isinstance(parameters, dict):
        return _settled(base, model)
    p = parameters
    tiles = p.get("tiles")
    merge = p.get("merge") if isinstance(p.get("merge"), dict) else {}
    box = merge.get("box")
    noted = tiles if isinstance(tiles, dict) else {}
    tile = 0 if tiles is None else _whole(noted.get("tile"))  # None: malformed, the card's
    return _settled(EvaluateOptions(
        imgsz=_whole(p.get("imgsz")) or base.imgsz,
        tile=tile,
        tile_overlap=_fraction(noted.get("overlap"), base.tile_overlap),
        full_frame=bool(noted.get("full_frame", base.full_frame)),
        tile_imgsz=_whole(noted.get("tile_imgsz")),
        merge_box=box if box in BOX_RULES else None,
    ), model)


def _fallback() -> tuple[Path, EvaluateOptions]:
    """The bundled real-footage model (else the demo model) at the settings harvest record gives it."""
    from harvest.onboard.run import model_path

    weights = model_path(None)  # DetectorError when neither is there
    return weights, _settled(EvaluateOptions(), weights)


def _settled(options: EvaluateOptions, model: Path) -> EvaluateOptions:
    """``options`` with the card's settings where they are open (EvaluateOptions.settled); a card whose
    merged-box rule is not one still gives its tiles, with the default rule (the page must open)."""
    from harvest.onboard.detect import DetectorError

    try:
        return options.settled(model)[0]
    except DetectorError:
        return replace(options, merge_box=options.merge_box or DEFAULT_BOX_RULE).settled(model)[0]


def _whole(value) -> int | None:
    return int(value) if isinstance(value, (int, float)) and not isinstance(value, bool) and value >= 1 else None


def _fraction(value, default: float) -> float:
    return float(value) if isinstance(value, (int, float)) and 0 <= value < 1 else default


def _sha256(path: Path) -> str:
    files = [path] if path.is_file() else sorted(q for q in path.rglob("*") if q.is_file())
    return _sha256_of(str(path.resolve()), tuple((str(f), f.stat().st_size, f.stat().st_mtime_ns) for f in files))


@lru_cache(maxsize=256)
def _sha256_of(path: str, state: tuple) -> str:
    """A model's sha256 (harvest.onboard.detect.model_sha256), once per file state: the page asks
    again at every rerun."""
    from harvest.onboard.detect import model_sha256

    return model_sha256(Path(path))
