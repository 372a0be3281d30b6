"""Evaluate: the reports of `harvest evaluate` (metrics, confusion matrix, PR curves, merge study),
and a form to run one on a mission's reviewed frames."""

from __future__ import annotations

from pathlib import Path

import streamlit as st
from common import friendly_errors, inline_image, mission_names, require, store, taxonomy, workspace

from harvest.evaluate.report import (
    EvaluateError,
    EvaluateOptions,
    evaluate_models,
    load_report,
    report_blocks,
)
from harvest.onboard.detect import DetectorError
from harvest.onboard.tiles import TileError
from harvest.resources import bundled

st.title("Evaluate")


def main() -> None:
    require("evaluate")
    names = mission_names()
    folder = bundled("models")
    models = sorted(p.name for p in folder.glob("*.pt"))
    with st.expander("Run an evaluation", expanded=not list((workspace() / "evaluations").glob("*/report.md"))):
        mission = st.selectbox("Mission (reviewed frames are the ground truth)", names, key="eval_mission")
        chosen = st.multiselect("Models (several: side by side)", models, default=models[:1], key="eval_models")
        imgsz = st.number_input("imgsz (whole frame)", 64, 3840, 640, 32, key="eval_imgsz")
        cols = st.columns(4)
        tiled = cols[0].toggle("Tiles (small objects in large frames)", key="eval_tiled")
        tile = cols[1].number_input("tile px", 64, 3840, 640, 32, key="eval_tile", disabled=not tiled)
        overlap = cols[2].number_input("tile overlap", 0.0, 0.9, 0.2, 0.05, key="eval_overlap", disabled=not tiled)
        full = cols[3].toggle("plus the full frame", value=True, key="eval_full", disabled=not tiled)
        options = EvaluateOptions(imgsz=int(imgsz), tile=int(tile) if tiled else None, tile_overlap=float(overlap),
                                  full_frame=bool(full))
        if st.button("Evaluate", type="primary", disabled=not (mission and chosen), key="eval_run"):
            with st.spinner("running the models on every reviewed frame ..."):
                try:
                    dets = options.detectors([folder / m for m in chosen])
                    evaluate_models(store(mission), dets, taxonomy(), workspace() / "evaluations" / mission,
                                    options=options)
                except (EvaluateError, DetectorError, TileError) as exc:
                    st.error(str(exc))
    reports = sorted((workspace() / "evaluations").glob("*/report.json"))
    if not reports:
        st.info("No evaluations yet: run one above, or `harvest evaluate --model M --mission M`.")
        return
    pick = st.selectbox("Report", [r.parent.name for r in reports], key="eval_report")
    folder = workspace() / "evaluations" / pick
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
