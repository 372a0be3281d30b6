"""``harvest evaluate``: how good a model is on a mission's reviewed frames, and what merging does.

Ground truth is what people made or confirmed on reviewed frames (human boxes, and the merged
boxes an operator accepted, moved or relabelled: :func:`harvest.dataset.export.label_boxes`); a prediction
nobody confirmed is never truth, so a model is never scored against its own boxes. Each model runs once per frame at the lowest confidence of the study; every
other setting filters those predictions, so models and settings are compared on the same boxes.

The report (report.md, report.json, PNG plots) holds:

* per-class P / R (at the mission's conf 0.1, after the 0.8 merge), AP50, AP50-95 (harvest.evaluate.metrics);
* a confusion matrix (with background) and precision-recall curves;
* the merge study of the method: for conf in {0.05, 0.1, 0.25, 0.5} and merge threshold in
  {0.5 .. 0.95}, duplicates per object, recall, precision and objects lost, before and after
  merging, and the cut-off read from it: the threshold with the fewest duplicates that loses no
  more than 1 % of the objects the raw predictions found;
* the merged box's geometry per rule and object size (harvest.evaluate.geometry_study), and every rule
  beside the merge's peers on the same raw boxes at conf 0.1 (harvest.evaluate.method_study: recall,
  duplicates, boxes and the simulated operator's corrections per frame); a peer not installed is named.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from harvest.atomic import atomic_write_text
from harvest.classes import Taxonomy
from harvest.dataset.export import label_boxes
from harvest.evaluate.geometry_study import geometry_study, plot_geometry_study
from harvest.evaluate.method_study import MethodRow, markdown_table, method_study
from harvest.evaluate.metrics import ImageResult, confusion_matrix, evaluate, match_predictions, merge_effect
from harvest.evaluate.pass_study import pass_study
from harvest.evaluate.peers import available_peers
from harvest.evaluate.plots import plot_confusion, plot_pr, plot_study
from harvest.media import read_image
from harvest.merge.box_rules import DEFAULT_BOX_RULE
from harvest.merge.filter import merge_boxes
from harvest.onboard.detect import Detector
from harvest.onboard.options import RecordOptions
from harvest.onboard.run import card_choices, load_model
from harvest.onboard.tiles import TiledDetections
from harvest.store import MissionStore
from harvest.types import Frame, FrameStatus

CONFS = (0.05, 0.1, 0.25, 0.5)
THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
MISSION_CONF, MISSION_THRESHOLD = 0.1, 0.8
MAX_LOSS = 0.01


class EvaluateError(RuntimeError):
    """Nothing to evaluate, or a model that cannot run; the message says why."""


@dataclass(frozen=True)
class EvaluateOptions:
    """How the models run on the ground-truth frames: whole at ``imgsz``, or tiled (harvest.onboard.tiles).

    What is left open (``tile`` None, ``tile_imgsz`` None, ``merge_box`` None) is what each model's
    card says, as ``harvest record`` runs the model (harvest.onboard.run.load_model); ``tile`` 0 is
    whole frames whatever the card says. Evaluating a model otherwise than it records measured
    something nobody flies (``harvest evaluate --model models/harvest-sds.pt`` ran whole frames at
    640 while the card's tiles were what recorded)."""

    imgsz: int = 640
    device: str = "cpu"
    tile: int | None = None
    tile_overlap: float = 0.2
    full_frame: bool = True
    tile_imgsz: int | None = None
    merge_box: str | None = None
    tile_batch: int | None = None
    imgsz_given: bool = False  # the user chose imgsz: a fixed-size export then refuses another (as record does)

    def record_options(self) -> RecordOptions:
        """These settings as ``harvest record`` takes them, at the study's lowest confidence."""
        return RecordOptions(conf=CONFS[0], imgsz=self.imgsz, tile=self.tile, tile_overlap=self.tile_overlap,
                             full_frame=self.full_frame, tile_imgsz=self.tile_imgsz, merge_box=self.merge_box,
                             tile_batch=self.tile_batch)

    def runs(self, models) -> dict[str, ModelRun]:
        """One run per model (weights or an export), each loaded as harvest record loads it
        (harvest.onboard.run.load_model): the card's settings where these leave them open.
        DetectorError / TileError name what is wrong."""
        out = {}
        for m in models:
            loaded = load_model(Path(m), self.record_options(), device=self.device, imgsz_given=self.imgsz_given)
            out[str(m)] = ModelRun(loaded.detector, self._settled(loaded.options), loaded.from_card, str(loaded.card))
        return out

    def settled(self, model) -> tuple[EvaluateOptions, tuple[str, ...]]:
        """These settings for ``model`` with nothing left open, and which its card gave, without
        loading it (harvest.onboard.run.card_choices, what :meth:`runs` and record apply): what the
        app shows before it runs. A fixed-size export's own imgsz is known only once it is loaded."""
        options, from_card = card_choices(Path(model), self.record_options())
        return self._settled(options), from_card

    def _settled(self, o: RecordOptions) -> EvaluateOptions:
        """``o`` (record's options, card applied) back as settings with nothing open: tile 0 is whole
        frames, so that running them again gives the same, whatever the card says."""
        return replace(self, imgsz=o.imgsz, tile=o.tile or 0, tile_overlap=o.tile_overlap, full_frame=o.full_frame,
                       tile_imgsz=(o.tile_imgsz or o.tile) if o.tile else None, merge_box=o.box_rule)

    def detectors(self, models) -> dict[str, Detector]:
        """The detectors of :meth:`runs` alone, for callers that do their own study."""
        return {name: run.detector for name, run in self.runs(models).items()}

    def describe(self) -> dict:
        tiles = {"tile": self.tile, "overlap": self.tile_overlap, "full_frame": self.full_frame,
                 "tile_imgsz": self.tile_imgsz or self.tile} if self.tile else None
        return {"imgsz": self.imgsz, "tiles": tiles, "merge_box": self.merge_box or DEFAULT_BOX_RULE}


@dataclass(frozen=True)
class ModelRun:
    """One model as an evaluation runs it: its detector, its settings with nothing left open, and
    which of them its card gave (harvest.onboard.run.CARD_FIELDS), for the report's first line."""

    detector: Detector
    options: EvaluateOptions
    from_card: tuple[str, ...] = ()
    card: str = ""


@dataclass(frozen=True)
class FramePredictions:
    gt_boxes: np.ndarray
    gt_classes: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray
    windows: np.ndarray | None = None  # per raw box, its tile (NaN: full frame); None: untiled


def ground_truth(store: MissionStore, taxonomy: Taxonomy) -> list[tuple[Frame, np.ndarray, np.ndarray]]:
    view = store.view()
    out = []
    for frame in view.frames(FrameStatus.REVIEWED):
        dets = label_boxes(view, frame.frame_id)  # never a prediction nobody confirmed
        boxes = np.array([d.box for d in dets], dtype=np.float64).reshape(-1, 4)
        classes = np.array([taxonomy.resolve(d.class_name) for d in dets], dtype=np.int64)
        out.append((frame, boxes, classes))
    if not out:
        raise EvaluateError(f"{store.name}: no reviewed frames to use as ground truth")
    return out


def predict_frames(store: MissionStore, frames, detector: Detector, taxonomy: Taxonomy, batch: int = 8,
                   progress=None) -> list[FramePredictions]:
    mapping = taxonomy.map_names(detector.names)
    out = []
    for start in range(0, len(frames), batch):
        chunk = frames[start : start + batch]
        images = [read_image(store.root / f.original).rgb for f, _, _ in chunk]
        for (_frame, gb, gc), raw in zip(chunk, detector.predict(images), strict=True):
            ids = [mapping[detector.names[c]] for c in raw.class_ids.tolist()]
            keep = [k for k, c in enumerate(ids) if c is not None]
            windows = raw.windows[keep] if isinstance(raw, TiledDetections) else None
            out.append(FramePredictions(gb, gc, raw.boxes[keep], raw.scores[keep],
                                        np.array([ids[k] for k in keep], dtype=np.int64), windows))
        if progress is not None:
            progress(len(chunk))
    return out


def _filtered(p: FramePredictions, conf: float):
    m = p.scores >= conf
    return p.boxes[m], p.scores[m], p.classes[m]


def _tiled(p: FramePredictions, conf: float) -> np.ndarray | None:
    """Which of the boxes at ``conf`` a tile pass found (None: untiled), for the ``tiles`` box."""
    return None if p.windows is None else ~np.isnan(p.windows[p.scores >= conf, 0])


def _merged(p: FramePredictions, conf: float, threshold: float, taxonomy: Taxonomy, box: str = DEFAULT_BOX_RULE):
    b, s, c = _filtered(p, conf)
    m = merge_boxes(b, s, c, threshold=threshold, protected=taxonomy.protected_ids, box=box, tiled=_tiled(p, conf))
    return m.boxes, m.scores, m.class_ids


def _pr(preds: list[tuple[np.ndarray, np.ndarray, np.ndarray]], gts) -> tuple[float, float]:
    """Class-aware precision and recall at IoU 0.5."""
    tp = n_pred = n_gt = 0
    for (b, s, c), (gb, gc) in zip(preds, gts, strict=True):
        t = match_predictions(b, s, c, gb, gc, [0.5])[:, 0]
        tp += int(t.sum())
        n_pred += len(b)
        n_gt += len(gb)
    return (tp / n_pred if n_pred else 0.0), (tp / n_gt if n_gt else 0.0)


def merge_study(preds: list[FramePredictions], taxonomy: Taxonomy, box: str = DEFAULT_BOX_RULE) -> list[dict]:
    rows = []
    gts = [(p.gt_boxes, p.gt_classes) for p in preds]
    for conf in CONFS:
        before = [_filtered(p, conf) for p in preds]
        p_before, r_before = _pr(before, gts)
        for thr in THRESHOLDS:
            after = [_merged(p, conf, thr, taxonomy, box) for p in preds]
            eff = merge_effect([(p.gt_boxes, b[0], a[0]) for p, b, a in zip(preds, before, after, strict=True)])
            p_after, r_after = _pr(after, gts)
            rows.append({
                "conf": conf, "threshold": thr, "objects": eff.n_objects,
                "boxes_before": eff.boxes_before, "boxes_after": eff.boxes_after,
                "duplicates_per_object_before": eff.duplicates_per_object_before,
                "duplicates_per_object_after": eff.duplicates_per_object_after,
                "recall_before": r_before, "recall_after": r_after,
                "precision_before": p_before, "precision_after": p_after,
                "found_before": eff.found_before, "found_after": eff.found_after, "objects_lost": eff.lost,
            })
    return rows


def best_threshold(rows: list[dict], conf: float) -> float | None:
    """Fewest duplicates per object among thresholds that lose at most 1 % of what raw boxes found."""
    ok = [r for r in rows if r["conf"] == conf and r["objects_lost"] <= MAX_LOSS * max(1, r["found_before"])]
    if not ok:
        return None
    return min(ok, key=lambda r: (r["duplicates_per_object_after"], -r["threshold"]))["threshold"]


def evaluate_models(store: MissionStore, detectors: dict[str, ModelRun | Detector], taxonomy: Taxonomy, out: Path,
                    progress=None, options: EvaluateOptions | None = None) -> dict:
    """Run each model over the mission's ground-truth frames and write the report (see above).

    ``detectors``: :meth:`EvaluateOptions.runs` (each model at its own settings, the card's where
    ``options`` left them open; the report says which), or bare detectors, which all run at ``options``."""
    frames = ground_truth(store, taxonomy)
    report = {"mission": store.name, "frames": len(frames),
              "objects": int(sum(len(g) for _, g, _ in frames)), "models": {}}
    runs = {name: d if isinstance(d, ModelRun) else ModelRun(d, options or EvaluateOptions())
            for name, d in detectors.items()}
    known = {name: isinstance(d, ModelRun) or options is not None for name, d in detectors.items()}
    if runs and all(known.values()):  # the first model's, as reports before per-model settings had it
        report["inference"] = next(iter(runs.values())).options.describe()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    slugs = _slugs(list(runs))
    peers, report["peers_missing"] = available_peers()
    for name, run in runs.items():
        preds = predict_frames(store, frames, run.detector, taxonomy, progress=progress)
        box = run.options.merge_box or DEFAULT_BOX_RULE
        merged = [_merged(p, MISSION_CONF, MISSION_THRESHOLD, taxonomy, box) for p in preds]
        images = [ImageResult.of(b, s, c, p.gt_boxes, p.gt_classes) for p, (b, s, c) in zip(preds, merged, strict=True)]
        lowconf = [ImageResult.of(*_merged(p, CONFS[0], MISSION_THRESHOLD, taxonomy, box), p.gt_boxes, p.gt_classes)
                   for p in preds]
        table = evaluate(lowconf, taxonomy.names, conf=MISSION_CONF)
        at_conf = evaluate(images, taxonomy.names, conf=MISSION_CONF)
        cm = confusion_matrix(images, len(taxonomy), conf=MISSION_CONF)
        study = merge_study(preds, taxonomy, box)
        geometry = geometry_study([(p.gt_boxes, *_filtered(p, MISSION_CONF), _tiled(p, MISSION_CONF)) for p in preds],
                                  threshold=MISSION_THRESHOLD, protected=taxonomy.protected_ids)
        methods, failed = method_study([(p.gt_boxes, p.gt_classes, *_filtered(p, MISSION_CONF), _tiled(p, MISSION_CONF))
                                   for p in preds], threshold=MISSION_THRESHOLD, protected=taxonomy.protected_ids,
                                  peers=peers)
        report["peers_missing"].update(failed)  # a peer that broke on these frames is said with the missing
        slug = slugs[name]
        plot_geometry_study(geometry, out / f"merge_geometry_{slug}.png", name)
        plot_confusion(cm, taxonomy.names, out / f"confusion_{slug}.png", name)
        plot_pr(lowconf, taxonomy.names, out / f"pr_{slug}.png", name)
        plot_study(study, out / f"merge_study_{slug}.png", name)
        if all(p.windows is not None for p in preds):
            passes = pass_study([(p.gt_boxes, p.boxes[p.scores >= MISSION_CONF], p.windows[p.scores >= MISSION_CONF])
                                 for p in preds])
        else:
            passes = None
        report["models"][name] = {
            "inference": run.options.describe() if known[name] else None,
            "from_card": list(run.from_card),
            "card": run.card if run.from_card else None,
            "passes": passes,
            "map50": table.map50, "map50_95": table.map50_95,
            "precision": at_conf.precision, "recall": at_conf.recall,
            "classes": [{**r.__dict__, "precision": a.precision, "recall": a.recall}
                        for r, a in zip(table.rows, at_conf.rows, strict=True)],
            "confusion": cm.tolist(),
            "merge_study": study,
            "merge_box": box,
            "merge_geometry": geometry,
            "methods": [r.as_dict() for r in methods],
            "best_threshold": {str(c): best_threshold(study, c) for c in CONFS},
        }
    atomic_write_text(out / "report.json", json.dumps(report, indent=2) + "\n")
    atomic_write_text(out / "report.md", _markdown(report, taxonomy))
    return report


def load_report(folder: Path) -> dict:
    """The report.json of an evaluation folder (EvaluateError if there is none or it is broken)."""
    path = Path(folder) / "report.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise EvaluateError(f"{path}: not a readable evaluation report ({exc})") from None


def report_blocks(report: dict, taxonomy: Taxonomy) -> list[tuple[str, object]]:
    """The report as the app shows it: ("markdown", text) and ("images", [file names]) blocks, in
    the order of report.md (which is the same blocks joined)."""
    blocks: list[tuple[str, object]] = []
    for block in _markdown(report, taxonomy).split("\n\n"):
        if block.startswith("!["):
            blocks.append(("images", [part.split("(")[1].rstrip(")") for part in block.split(" ") if "](" in part]))
        elif block.strip():
            blocks.append(("markdown", block))
    return blocks


CARD_WORDS = {"tile": "tiles", "tile_imgsz": "tile imgsz", "tile_overlap": "tile overlap",
              "full_frame": "full-frame pass", "merge_box": "merged box"}
"""How the report names each setting a model card may give (harvest.onboard.run.CARD_FIELDS)."""


def _inference_line(inf: dict | None) -> str:
    if not inf:
        return ""
    t = inf.get("tiles")
    if not t:
        return f"Whole frames at imgsz {inf['imgsz']}"
    full = f" plus the full frame at imgsz {inf['imgsz']}" if t["full_frame"] else ""
    return f"Tiles of {t['tile']} px (overlap {t['overlap']}, imgsz {t['tile_imgsz']}){full}"


def settings_lines(report: dict) -> list[str]:
    """Per model, how it ran and which of those settings its card gave: the report's first line (and
    the first thing ``harvest evaluate`` prints), since a number means nothing without how it was
    run, and a setting taken from a card is one nobody typed. Reports written before say only the
    settings, once."""
    lines = []
    for name, m in report["models"].items():
        inf = m.get("inference")
        if inf is None:  # a report written before per-model settings, or of bare detectors
            return [f"{_inference_line(report.get('inference'))}."] if report.get("inference") else []
        lines.append(settings_line(name, inf, m.get("from_card") or [], m.get("card")))
    return lines


def settings_line(name: str, inference: dict, from_card, card: str | None) -> str:
    """One model's settings (:meth:`EvaluateOptions.describe`) and which its card gave, in words."""
    how = f"{_inference_line(inference)}, merged box {inference['merge_box']}"
    whence = (f"from its card {card}: {', '.join(CARD_WORDS.get(k, k) for k in from_card)}" if from_card
              else "nothing from a model card")
    return f"`{Path(name).name}`: {how} ({whence})."


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in Path(name).stem) or "model"


def _slugs(names: list[str]) -> dict[str, str]:
    """A plot-file name per model, unique: two exports of one model (an FP32 and an FP16 OpenVINO
    folder, say) share a stem, and the second must not overwrite the first's plots."""
    out: dict[str, str] = {}
    for name in names:
        slug, k = _slug(name), 2
        while slug in out.values():
            slug, k = f"{_slug(name)}-{k}", k + 1
        out[name] = slug
    return out


def _markdown(report: dict, taxonomy: Taxonomy) -> str:
    lines = [f"# Evaluation of mission `{report['mission']}`", ""]
    settings = settings_lines(report)
    if settings:
        lines += ["Settings: " + " ".join(settings), ""]
    lines += [f"{report['frames']} reviewed frames, {report['objects']} ground-truth objects "
              f"(human boxes and confirmed predictions only). "
              f"P and R at conf {MISSION_CONF} after the IoS {MISSION_THRESHOLD} merge; AP over all boxes "
              f"from conf {CONFS[0]}, merged.", ""]
    names = list(report["models"])
    lines += ["| model | mAP50 | mAP50-95 | P | R | best merge threshold at conf 0.1 |", "|---|---|---|---|---|---|"]
    for n in names:
        m = report["models"][n]
        lines.append(f"| {n} | {m['map50']:.3f} | {m['map50_95']:.3f} | {m['precision']:.3f} | {m['recall']:.3f} "
                     f"| {m['best_threshold'][str(MISSION_CONF)]} |")
    slugs = _slugs(names)
    for n in names:
        m = report["models"][n]
        slug = slugs[n]
        lines += ["", f"## {n}", "", "| class | gt | pred | P | R | AP50 | AP50-95 |", "|---|---|---|---|---|---|---|"]
        for r in m["classes"]:
            lines.append(f"| {r['name']} | {r['n_gt']} | {r['n_pred']} | {r['precision']:.3f} | {r['recall']:.3f} "
                         f"| {r['ap50']:.3f} | {r['ap50_95']:.3f} |")
        lines += ["", f"![confusion](confusion_{slug}.png) ![PR](pr_{slug}.png)", "",
                  "### Merge study", "",
                  "| conf | threshold | boxes before → after | dup/object before → after | recall before → after "
                  "| precision before → after | objects lost |", "|---|---|---|---|---|---|---|"]
        for r in m["merge_study"]:
            lines.append(
                f"| {r['conf']} | {r['threshold']} | {r['boxes_before']} → {r['boxes_after']} "
                f"| {r['duplicates_per_object_before']:.3f} → {r['duplicates_per_object_after']:.3f} "
                f"| {r['recall_before']:.3f} → {r['recall_after']:.3f} "
                f"| {r['precision_before']:.3f} → {r['precision_after']:.3f} | {r['objects_lost']} |")
        if m.get("passes"):
            ps = m["passes"]
            lines += ["", f"### Where boxes come from (tiled, conf {MISSION_CONF}, before the merge)", "",
                      "| objects | found by full frame only | tiles only | both | missed | recall full / tiles / any "
                      "| duplicates within a pass | across passes | seam fragments |", "|---|---|---|---|---|---|---|---|---|",
                      f"| {ps['objects']} | {ps['found_full_only']} | {ps['found_tiles_only']} | {ps['found_both']} "
                      f"| {ps['missed']} | {ps['recall_full']:.3f} / {ps['recall_tiles']:.3f} / {ps['recall_any']:.3f} "
                      f"| {ps['duplicates_within_pass']} | {ps['duplicates_across_passes']} | {ps['seam_fragments']} |"]
        if m.get("merge_geometry"):  # reports written before the geometry study have none
            lines += ["", f"### The merged box's geometry (conf {MISSION_CONF}, IoS {MISSION_THRESHOLD}; this report "
                      f"uses `{m.get('merge_box', 'enclose')}`)", "",
                      "| rule | size | objects | found before → after | lost (joined with another object / by the box) "
                      "| of them near misses (IoU ≥ 0.4) | dup/object | mean IoU of the kept box |",
                      "|---|---|---|---|---|---|---|---|"]
            for r in m["merge_geometry"]:
                why = f" ({r['lost_joined']} / {r['lost_geometry']})" if "lost_joined" in r else ""
                lines.append(f"| {r['rule']} | {r['size']} | {r['objects']} | {r['found_before']} → {r['found_after']} "
                             f"| {r['lost']}{why} | {r.get('lost_near', '')} | {r['duplicates_per_object']:.3f} "
                             f"| {r['mean_iou']:.3f} |")
            lines += ["", f"![merge geometry](merge_geometry_{slug}.png)"]
        if m.get("methods"):  # reports written before the peers came have none
            lines += ["", f"### The merge against its peers (the same raw boxes at conf {MISSION_CONF}; IoU 0.5, any "
                      "class; corrections: the simulated operator's, harvest.evaluate.operator)", "",
                      *markdown_table([MethodRow.from_dict(r) for r in m["methods"]])]
            missing = report.get("peers_missing") or {}
            if missing:
                lines += ["", "Peers missing: " + "; ".join(f"{k}: {v}" for k, v in missing.items()) + "."]
        best = ", ".join(f"conf {c}: {t}" for c, t in m["best_threshold"].items())
        lines += ["", f"Best cut-off (fewest duplicates, at most 1 % of objects lost): {best}.", "",
                  f"![merge study](merge_study_{slug}.png)"]
    return "\n".join(lines) + "\n"
