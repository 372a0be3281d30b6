"""Evaluate: the reports of `harvest evaluate` (metrics, confusion matrix, PR curves, merge study),
and a form to run one on a mission's reviewed frames, starting from the model and settings that
recorded the mission (harvest.evaluate.defaults). "As each model's card says" runs every chosen model
as `harvest evaluate` without settings does (and `harvest record`): the tiles, tile imgsz, full-frame
pass and merged box of its card (EvaluateOptions with those left open); off, the fields below apply
to every model."""

from __future__ import annotations

from pathlib import Path

import streamlit as st
from common import friendly_errors, inline_image, local_folder, mission_names, require, store, taxonomy

from harvest.evaluate.defaults import EvaluateDefault, available_models, evaluation_default
from harvest.evaluate.report import (
    EvaluateError,
    EvaluateOptions,
    evaluate_models,
    load_report,
    report_blocks,
    settings_line,
)
from harvest.merge.box_rules import BOX_RULES, DEFAULT_BOX_RULE
from harvest.onboard.detect import DetectorError, card_path
from harvest.onboard.tiles import TileError

st.title("Evaluate")


def start_from(default: EvaluateDefault) -> None:
    """The form's fields set to a mission's default (when the mission is picked, not at every rerun)."""
    st.session_state.update({"eval_models": [default.label], "eval_imgsz": default.options.imgsz,
                             # a mission no model here recorded starts from the bundled model as its card says
                             "eval_card": not default.recorded})
    start_fields(default.options)


def start_fields(o: EvaluateOptions) -> None:
    """The tile and box fields set to ``o`` (settings with nothing left open)."""
    st.session_state.update({
        "eval_tiled": bool(o.tile), "eval_tile": o.tile or 640, "eval_tile_imgsz": o.tile_imgsz or o.tile or 640,
        "eval_overlap": o.tile_overlap, "eval_full": o.full_frame, "eval_box": o.merge_box or DEFAULT_BOX_RULE,
    })


def main() -> None:
    require("evaluate")
    names = mission_names()
    models = available_models(local_folder())
    with st.expander("Run an evaluation", expanded=not list((local_folder() / "evaluations").glob("*/report.md"))):
        mission = st.selectbox("Mission (reviewed frames are the ground truth)", names, key="eval_mission")
        if mission:
            default = evaluation_default(store(mission), local_folder())
            if st.session_state.get("eval_defaults_of") != mission:
                start_from(default)
                st.session_state["eval_defaults_of"] = mission
            (st.caption if default.recorded else st.warning)(default.reason)
        chosen = st.multiselect("Models (several: side by side)", list(models), key="eval_models")
        imgsz = st.number_input("imgsz (whole frame)", 32, 3840, step=32, key="eval_imgsz")
        as_card = st.toggle("As each model's card says (tiles, tile imgsz, full frame, merged box), as harvest record "
                            "runs it", key="eval_card")
        if as_card:
            shown = None
            for m in chosen:
                try:
                    settled, from_card = EvaluateOptions(imgsz=int(imgsz)).settled(models[m])
                except DetectorError as exc:  # a card that names no rule: said here, and again if run
                    st.warning(str(exc))
                    continue
                shown = shown or settled
                st.caption(settings_line(m, settled.describe(), from_card, str(card_path(models[m]))))
            if shown is not None:  # the fields show the first model's (and start from them when turned off)
                start_fields(shown)
        cols = st.columns(6)
        fixed = as_card  # the card's settings, shown: editable once the toggle is off
        tiled = cols[0].toggle("Tiles (small objects in large frames)", key="eval_tiled", disabled=fixed)
        tile = cols[1].number_input("tile px", 16, 3840, step=32, key="eval_tile", disabled=fixed or not tiled)
        tile_imgsz = cols[2].number_input("tile imgsz", 16, 3840, step=32, key="eval_tile_imgsz",
                                          disabled=fixed or not tiled)
        overlap = cols[3].number_input("tile overlap", 0.0, 0.9, step=0.05, key="eval_overlap",
                                       disabled=fixed or not tiled)
        full = cols[4].toggle("plus the full frame", key="eval_full", disabled=fixed or not tiled)
        box = cols[5].selectbox("merged box", list(BOX_RULES), key="eval_box", disabled=fixed)
        if as_card:  # tiles and box left open: each model's card decides, as in harvest evaluate
            options = EvaluateOptions(imgsz=int(imgsz))
        else:  # tile 0: whole frames, whatever a card says (None would be the card's)
            options = EvaluateOptions(imgsz=int(imgsz), tile=int(tile) if tiled else 0, tile_overlap=float(overlap),
                                      full_frame=bool(full), tile_imgsz=int(tile_imgsz) if tiled else None,
                                      merge_box=box)
        if st.button("Evaluate", type="primary", disabled=not (mission and chosen), key="eval_run"):
            with st.spinner("running the models on every reviewed frame ..."):
                try:
                    runs = options.runs([models[m] for m in chosen])
                    evaluate_models(store(mission), runs, taxonomy(), local_folder() / "evaluations" / mission,
                                    options=options)
                except (EvaluateError, DetectorError, TileError) as exc:
                    st.error(str(exc))
    reports = sorted((local_folder() / "evaluations").glob("*/report.json"))
    if not reports:
        st.info("No evaluations yet: run one above, or `harvest evaluate --model M --mission M`.")
        return
    pick = st.selectbox("Report", [r.parent.name for r in reports], key="eval_report")
    folder = local_folder() / "evaluations" / pick
    try:
        report = load_report(folder)
    except EvaluateError as exc:
        st.error(str(exc))
        return
    for kind, content in report_blocks(report, taxonomy()):
        if kind == "images":
            for col, img in zip(st.columns(len(content)), content, strict=True):
                if (folder / img).is_file():
                    inline_image(col, folder / Path(img).name)
        else:
            st.markdown(content)


with friendly_errors():
    main()
