"""``harvest model export``: a trained .pt as ONNX, OpenVINO or NCNN for inference on the drone.

Ultralytics' exporter does the conversion. Left alone it would reach the network: it pip-installs a
missing converter (``check_requirements``) and older releases fetch a PNNX binary from GitHub for
NCNN. With ``YOLO_AUTOINSTALL=false`` it only warns and then fails deep inside with an ImportError,
so every format is checked here first, offline: the packages it needs are importable at the
versions the exporter accepts, and for NCNN the ``pnnx`` executable that the ``pnnx`` wheel ships
is on disk. A format that cannot export offline is refused with :class:`ExportError`, naming the
format, what is missing and ``pip install -e '.[edge]'``, before Ultralytics is asked.

Shapes. ONNX and OpenVINO are exported with dynamic input shapes, so the recorder letterboxes a
frame to the same minimal rectangle as with the .pt (a 16:9 frame at 320 is 320x192, not a padded
320x320 square) and records the same boxes; any ``--imgsz`` works at record time. NCNN (through
PNNX) bakes the input size into the graph: it takes its export size only, and full frames are
padded to a square, which is where its boxes can differ from the .pt's (tiles are square anyway).

Half precision. ``--half`` is FP16 weights for OpenVINO (and lets OpenVINO compute in bf16/fp16
where the CPU has it) and for NCNN (fp16 storage, the ARM norm). ONNX Runtime's CPU provider has
no FP16 kernels for most of these layers, so an FP16 ONNX is refused: on a CPU it is slower.

INT8. ``--int8 --data DATA`` (OpenVINO only) quantizes weights and activations with NNCF's
post-training quantization, calibrated on up to ``CALIBRATION_IMAGES`` images of the train split of
DATA, a ``harvest export`` (its folder or data.yaml): frames like the ones it will see, at the size it
is exported at (a tiled export for a tiled model; the same graph then also runs the full-frame pass,
which it was not calibrated on). NNCF comes with the ``int8`` extra (it is for the ground: the drone
only runs the result). It is the least exact form: on the 51 held-out real frames the bundled model's
INT8 export (300 tiles of the tiled training export) scored mAP50 0.254 against the .pt's 0.304
(``--half``: 0.286) and found 174 objects after the merge against 184 (both ``weighted``); its speed
is in README "On the drone". NCNN calibrates with its own tool and ONNX INT8 is not measured here,
so both are refused.

The card goes with the export, like ``models/*.json`` beside the .pt: the source weights' sha256,
the format, imgsz, half, the classes, and the source card's ``recording`` tile settings, so that
``harvest record --model`` on the export records as it would with the .pt (see :func:`card_path`).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from harvest.atomic import atomic_write_text
from harvest.onboard.detect import card_path, file_sha256, import_ultralytics, model_format, source_card
from harvest.resources import portable_path

FORMATS = ("onnx", "openvino", "ncnn")
HALF_FORMATS = ("openvino", "ncnn")
INT8_FORMATS = ("openvino",)
INT8_REQUIREMENTS = ("nncf>=2.14.0",)  # what the exporter checks before an INT8 OpenVINO export
CALIBRATION_IMAGES = 300
"""INT8 calibration images at most: NNCF's default subset size, and what Ultralytics asks for."""
EDGE_HINT = "pip install -e '.[edge]'"

REQUIREMENTS: dict[str, tuple[str, ...]] = {
    # what ultralytics/engine/exporter.py (8.4) checks before each export, onnxslim and onnxruntime
    # because simplify is on; NCNN's pnnx pin (==20260526) is Ultralytics' caution about one release,
    # any pnnx that ships its executable converts (checked in tests/test_model_export.py)
    "onnx": ("onnx>=1.12.0,<2.0.0", "onnxslim>=0.1.82", "onnxruntime|onnxruntime-gpu|onnxruntime-openvino"),
    "openvino": ("openvino>=2024.0.0",),
    "ncnn": ("ncnn", "pnnx!=20260704"),  # 20260704 segfaults NCNN inference (pnnx issue 293)
}


class ExportError(ValueError):
    """A model that cannot be exported here (a missing package, an unknown format, bad weights)."""


@dataclass(frozen=True)
class ExportResult:
    """One export: where the model and its card went, and what the card says."""

    model: Path  # X.onnx, or the X_openvino_model/ / X_ncnn_model/ folder
    card: Path
    format: str
    imgsz: int
    half: bool
    dynamic: bool
    source: Path
    source_sha256: str
    classes: list[str]
    seconds: float
    int8: bool = False
    calibration: dict | None = None  # INT8: the data.yaml and how many of its images calibrated it

    @property
    def precision(self) -> str:
        return "INT8" if self.int8 else "FP16" if self.half else "FP32"

    def line(self) -> str:
        shape = "dynamic shapes" if self.dynamic else f"fixed {self.imgsz}x{self.imgsz} input"
        calibrated = f", calibrated on {self.calibration['images']} images" if self.calibration else ""
        return (f"{self.format} model {self.model} ({self.precision}{calibrated}, {shape}, exported at "
                f"imgsz {self.imgsz}, {len(self.classes)} classes) in {self.seconds:.1f} s; card {self.card}")




def missing_requirements(fmt: str, int8: bool = False) -> list[str]:
    """The requirements of ``fmt`` (and of INT8 with ``int8``) that are not installed here (empty: it
    exports offline)."""
    from importlib import metadata

    from packaging.requirements import Requirement

    missing = []
    for text in REQUIREMENTS[fmt] + (INT8_REQUIREMENTS if int8 else ()):  # "a|b": any one of them (the exporter takes any onnxruntime build)
        problems = []
        for option in text.split("|"):
            req = Requirement(option)
            try:
                version = metadata.version(req.name)
            except metadata.PackageNotFoundError:
                problems.append(option)
                continue
            if req.specifier and not req.specifier.contains(version, prereleases=True):
                problems.append(f"{option} (found {version})")
                continue
            problems = []
            break
        if problems:
            missing.append(" or ".join(problems))
    if fmt == "ncnn" and "pnnx" not in " ".join(missing) and pnnx_executable() is None:
        missing.append("the pnnx executable (the pnnx wheel ships it; Ultralytics would download one)")
    return missing


def pnnx_executable() -> Path | None:
    """The PNNX converter the ``pnnx`` wheel carries, if it is there and runnable."""
    try:
        import pnnx
    except ImportError:
        return None
    exe = Path(getattr(pnnx, "EXEC_PATH", ""))
    return exe if exe.is_file() and os.access(exe, os.X_OK) else None


def preflight(fmt: str, half: bool = False, device: str = "cpu", int8: bool = False) -> None:
    """Raise ExportError unless ``fmt`` exports here without the network, with a reason."""
    if fmt not in FORMATS:
        raise ExportError(f"--format {fmt}: choose one of {', '.join(FORMATS)}")
    if int8 and half:
        raise ExportError("--int8 and --half: choose one precision")
    if int8 and fmt not in INT8_FORMATS:
        why = "NCNN calibrates with its own tool" if fmt == "ncnn" else "ONNX INT8 is not measured here"
        raise ExportError(f"--format {fmt} --int8: INT8 is exported for OpenVINO only ({why}); use --format "
                          f"openvino --int8, or --half")
    if half and fmt not in HALF_FORMATS and str(device).lower() == "cpu":
        raise ExportError(f"--format {fmt} --half: ONNX Runtime on a CPU has no FP16 kernels for this model (it "
                          f"would run slower, not faster); export FP32, or use --format openvino --half")
    missing = missing_requirements(fmt, int8)
    if missing:
        hint = f"{EDGE_HINT} (and '.[int8]' for --int8)" if int8 else EDGE_HINT
        raise ExportError(f"--format {fmt}{' --int8' if int8 else ''} cannot export offline: missing "
                          f"{', '.join(missing)}. Ultralytics would try to pip-install or download it; install "
                          f"the extra first: {hint}")




def default_imgsz(fmt: str, card: dict) -> int:
    """The size to export at when none is asked: a fixed-size format (NCNN) runs every pass at it, so
    it is the size the model's card records tiles at (the SDS model: 320), else the trace size 640."""
    recording = card.get("recording") or {}
    if fmt not in ("onnx", "openvino") and recording.get("tile"):
        return int(recording.get("tile_imgsz") or recording["tile"])
    return 640


def calibration_data(data: str | Path | None) -> tuple[Path, int]:
    """The data.yaml of a ``harvest export`` (given as its folder or the yaml) and how many images its
    train split holds; ExportError naming the path when it is not one."""
    if data is None:
        raise ExportError("--int8 needs --data: a `harvest export` (folder or data.yaml) of frames like the ones "
                          "the model will see, to calibrate on")
    path = Path(data)
    yaml_path = path / "data.yaml" if path.is_dir() else path
    if not yaml_path.is_file():
        raise ExportError(f"{path}: no data.yaml (give a `harvest export` folder or its data.yaml)")
    import yaml

    try:
        spec = yaml.safe_load(yaml_path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ExportError(f"{yaml_path}: not a readable data.yaml ({exc})") from None
    if not isinstance(spec, dict) or not all(k in spec for k in ("train", "val", "names")):
        raise ExportError(f"{yaml_path}: not a YOLO data.yaml (it needs train:, val: and names:)")
    root = Path(spec.get("path") or yaml_path.parent)
    root = root if root.is_absolute() else yaml_path.parent / root
    train = root / str(spec["train"])
    images = [p for p in train.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png")] if train.is_dir() else []
    if not images:
        raise ExportError(f"{yaml_path}: its train split {train} has no images to calibrate on")
    return yaml_path, len(images)


def export_model(weights: str | Path, fmt: str, *, imgsz: int | None = None, half: bool = False,
                 device: str = "cpu", int8: bool = False, data: str | Path | None = None) -> ExportResult:
    """Export ``weights`` (a local .pt) to ``fmt`` beside it, with its card; see the module docstring.
    ``imgsz`` None: :func:`default_imgsz`. ``int8``: calibrated on ``data`` (:func:`calibration_data`)."""
    weights = Path(weights)
    if data is not None and not int8:
        raise ExportError("--data is the calibration set of an --int8 export; add --int8, or leave --data out")
    preflight(fmt, half, device, int8)
    calibration, quantize, extra = None, 16 if half else None, {}
    if int8:
        yaml_path, count = calibration_data(data)
        calibration = {"data": portable_path(yaml_path), "data_sha256": file_sha256(yaml_path),
                       "images": min(count, CALIBRATION_IMAGES)}
        # the train split (an export's val is a fifth of it), CALIBRATION_IMAGES of it at most
        quantize = 8
        extra = {"data": str(yaml_path.resolve()), "split": "train", "fraction": min(1.0, CALIBRATION_IMAGES / count)}
    if not weights.is_file() or model_format(weights) != "pt":
        raise ExportError(f"{weights}: not a local .pt weights file")
    if imgsz is None:
        imgsz = default_imgsz(fmt, source_card(weights))
    if imgsz < 32 or imgsz % 32:
        raise ExportError(f"--imgsz {imgsz}: the model's stride is 32; choose a multiple of 32, e.g. 320 or 640")
    try:
        import_ultralytics()
        from ultralytics import YOLO
    except ImportError as exc:  # the edge extra alone does not bring the detector
        raise ExportError(f"{exc}; the exporter needs Ultralytics: pip install -e '.[yolo,edge]'") from None

    dynamic = fmt in ("onnx", "openvino")
    started = time.perf_counter()
    try:
        model = YOLO(str(weights), task="detect")
        names = model.names
        out = model.export(format=fmt, imgsz=imgsz, quantize=quantize, dynamic=dynamic,
                           simplify=True, device=device, batch=1, verbose=False, **extra)
    except (ImportError, ModuleNotFoundError) as exc:
        raise ExportError(f"--format {fmt}: {exc}; install the edge extra: {EDGE_HINT}") from None
    except Exception as exc:  # the exporter raises many kinds
        raise ExportError(f"{weights}: {fmt} export failed ({type(exc).__name__}: {exc})") from None
    seconds = time.perf_counter() - started
    model_out = Path(str(out).rstrip("/\\"))
    if fmt == "ncnn":  # PNNX leaves its TorchScript trace and debug files behind
        for junk in ("model.pt", "model_pnnx.py", "model.pnnx.param", "model.pnnx.bin", "model.pnnx.onnx"):
            (model_out / junk).unlink(missing_ok=True)
    classes = [str(names[i]) for i in sorted(names)]
    result = ExportResult(model=model_out, card=card_path(model_out), format=fmt, imgsz=int(imgsz), half=bool(half),
                          dynamic=dynamic, source=weights, source_sha256=file_sha256(weights), classes=classes,
                          seconds=seconds, int8=bool(int8), calibration=calibration)
    write_card(result, source_card(weights))
    return result


def write_card(result: ExportResult, source: dict) -> None:
    """The card, in the style of models/*.json. The source card's ``recording`` settings are kept,
    so record tiles as with the .pt; a fixed-size export runs its tiles at its own size."""
    recording = dict(source.get("recording") or {})
    if recording.get("tile") and not result.dynamic:
        recording["tile_imgsz"] = result.imgsz
    card = {
        "weights": result.model.name,
        "format": result.format,
        "imgsz": result.imgsz,
        "half": result.half,
        "precision": result.precision.lower(),
        "dynamic": result.dynamic,
        "classes": result.classes,
        "source_weights": result.source.name,
        "source_sha256": result.source_sha256,
        "exported_seconds": round(result.seconds, 1),
        "built_by": f"harvest model export {result.source.name} --format {result.format} --imgsz {result.imgsz}"
                    + (" --half" if result.half else "")
                    + (f" --int8 --data {result.calibration['data'] or 'DATA'}" if result.calibration else ""),
    }
    if result.calibration:
        card["calibration"] = result.calibration
    for key in ("base_model", "data"):
        if key in source:
            card[key] = source[key]
    if "metrics" in source:  # the .pt's validation: an FP16 or INT8 export scores its own (harvest evaluate)
        card["source_metrics"] = source["metrics"]
    if recording:
        card["recording"] = recording
    atomic_write_text(result.card, json.dumps(card, indent=2) + "\n")


__all__ = ["CALIBRATION_IMAGES", "EDGE_HINT", "FORMATS", "INT8_FORMATS", "ExportError", "ExportResult",
           "calibration_data", "card_path", "export_model", "missing_requirements", "preflight"]
