"""The Ultralytics trainer, wrapped so that it never reaches the network and leaves a model card.

Offline rules: settings from harvest.onboard.detect (YOLO_OFFLINE, no autoinstall, local config dir),
``amp=False`` (the AMP check downloads a model), ``plots=False`` (plots download a font), models
built from the yaml that ships with Ultralytics (``yolov8n.yaml``) or loaded from a local ``.pt``.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from harvest.atomic import atomic_write_text
from harvest.onboard.detect import DetectorError, file_sha256, import_ultralytics
from harvest.resources import portable_path


@dataclass(frozen=True)
class TrainOptions:
    """How ``harvest train`` trains (the CLI's defaults come from here)."""

    model: str = "yolov8n.yaml"  # a yaml that ships with Ultralytics, or local .pt weights to fine-tune
    epochs: int = 30
    imgsz: int = 640
    batch: int = 16
    seed: int = 0
    device: str = "cpu"


class TrainError(ValueError):
    """The export cannot be trained on (no data.yaml); the message names the file."""


def train_export(export: str | Path, out_dir: str | Path, options: TrainOptions = TrainOptions(), *,
                 name: str | None = None, verbose: bool = False) -> TrainResult:
    """Train on an export from ``harvest export`` (its folder or data.yaml); the weights go to
    ``out_dir/<name>.pt`` (default name: ``<export>-<model>``) with a card naming the export's hash."""
    export = Path(export)
    data = export if export.suffix in (".yaml", ".yml") else export / "data.yaml"
    if not data.is_file():
        if (export / "train" / "_annotations.coco.json").is_file():
            raise TrainError(f"{export}: a COCO export (for RF-DETR, MMDetection, Detectron2); harvest train takes a "
                             "YOLO one: `harvest export` without --format coco")
        raise TrainError(f"{data}: no data.yaml (pass an export folder made by `harvest export`)")
    manifest = data.parent / "manifest.json"
    export_hash = json.loads(manifest.read_text()).get("export_hash") if manifest.is_file() else None
    out = Path(out_dir) / f"{name or f'{data.parent.name}-{Path(options.model).stem}'}.pt"
    return train_yolo(data, out, model=options.model, epochs=options.epochs, imgsz=options.imgsz,
                      batch=options.batch, device=options.device, seed=options.seed, verbose=verbose,
                      card_extra={"export": portable_path(data.parent), "export_hash": export_hash})


@dataclass(frozen=True)
class TrainResult:
    weights: Path
    card: Path
    metrics: dict


def train_yolo(
    data_yaml: str | Path,
    out_weights: str | Path,
    *,
    model: str = "yolov8n.yaml",
    epochs: int = 10,
    imgsz: int = 320,
    batch: int = 16,
    seed: int = 0,
    device: str = "cpu",
    card_extra: dict | None = None,
    verbose: bool = False,
) -> TrainResult:
    """Train, copy ``best.pt`` to ``out_weights`` and write ``<out_weights>.json`` beside it."""
    import_ultralytics()
    from ultralytics import YOLO

    model_path = Path(model)
    if model.endswith((".pt", ".pth")) and not model_path.is_file():
        raise DetectorError(f"{model}: no such weights file (weights are only loaded from local paths)")
    out_weights = Path(out_weights)
    with tempfile.TemporaryDirectory(prefix="harvest-train-") as tmp:
        try:
            yolo = YOLO(model)
        except Exception as exc:  # Ultralytics raises many kinds for a file that is not a model
            raise DetectorError(f"{model}: not a YOLO model or model yaml ({type(exc).__name__}: {exc})") from None
        yolo.train(
            data=str(data_yaml), epochs=epochs, imgsz=imgsz, batch=batch, device=device, workers=0,
            amp=False, plots=False, project=tmp, name="run", exist_ok=True, seed=seed, deterministic=True,
            verbose=verbose, pretrained=model.endswith(".pt"),
        )
        run = Path(tmp) / "run"
        best = run / "weights" / "best.pt"
        if not best.is_file():
            best = run / "weights" / "last.pt"
        metrics = _checkpoint_metrics(best) or _final_metrics(run / "results.csv")
        out_weights.parent.mkdir(parents=True, exist_ok=True)
        tmp_out = out_weights.with_name(f".{out_weights.name}.tmp")
        shutil.copyfile(best, tmp_out)
        tmp_out.replace(out_weights)
    names = YOLO(str(out_weights)).names
    card = {
        "weights": out_weights.name,
        "sha256": file_sha256(out_weights),
        "base_model": model,
        "classes": [names[i] for i in sorted(names)],
        "data": str(data_yaml),
        "epochs": epochs,
        "imgsz": imgsz,
        "seed": seed,
        "metrics": metrics,
        **(card_extra or {}),
    }
    card_path = out_weights.with_suffix(".json")
    atomic_write_text(card_path, json.dumps(card, indent=2) + "\n")
    return TrainResult(weights=out_weights, card=card_path, metrics=metrics)


WANTED = {"metrics/precision(B)": "precision", "metrics/recall(B)": "recall",
          "metrics/mAP50(B)": "mAP50", "metrics/mAP50-95(B)": "mAP50-95"}


def _checkpoint_metrics(weights: Path) -> dict:
    """The validation metrics stored in the weights themselves (``train_metrics``: the epoch those
    weights are from, which for best.pt is not the last epoch)."""
    from ultralytics.utils.patches import torch_load

    try:
        stored = torch_load(str(weights), map_location="cpu").get("train_metrics") or {}
    except Exception:  # an older checkpoint layout: fall back to results.csv
        return {}
    return {name: round(float(stored[key]), 4) for key, name in WANTED.items() if key in stored}


def _final_metrics(results_csv: Path) -> dict:
    """The last row of Ultralytics' results.csv (mAP50, mAP50-95, P, R of the final epoch): the
    fallback when the weights do not carry their own metrics."""
    if not results_csv.is_file():
        return {}
    lines = [line for line in results_csv.read_text().splitlines() if line.strip()]
    if len(lines) < 2:
        return {}
    head = [h.strip() for h in lines[0].split(",")]
    last = [v.strip() for v in lines[-1].split(",")]
    wanted = WANTED
    out = {}
    for key, value in zip(head, last, strict=False):
        if key in wanted:
            with contextlib.suppress(ValueError):
                out[wanted[key]] = round(float(value), 4)
    return out
