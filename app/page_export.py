"""Export: reviewed missions as a YOLO dataset for the Ultralytics trainer, or as COCO for RF-DETR and other
COCO trainers (same as `harvest export [--format coco]`)."""

from __future__ import annotations

import streamlit as st
from common import friendly_errors, mission_names, require, store, taxonomy, workspace

from harvest.catalog import export_rows
from harvest.dataset.export import FORMATS, ExportError, ExportOptions, export_dataset
from harvest.store import StoreError
from harvest.workspace import adding_missions, export_dir

st.title("Export")


def main() -> None:
    require("export")
    names = mission_names()
    if not names:
        st.info(f"No missions yet: {adding_missions(workspace())}.")
        return
    chosen = st.multiselect("Missions", names, default=names[:1], key="export_missions")
    cols = st.columns(5)
    fmt = cols[0].radio("format", FORMATS, horizontal=True, key="export_format",
                        help="yolo: for `harvest train` (Ultralytics); coco: train/, valid/ with _annotations.coco.json "
                        "(RF-DETR, Roboflow, MMDetection, Detectron2)")
    val = cols[1].number_input("val share", 0.0, 0.9, 0.2, 0.05, key="export_val")
    unreviewed = cols[2].checkbox("include unreviewed (pseudo-labels)", key="export_unreviewed")
    force = cols[3].checkbox("replace an existing export", key="export_force")
    name = cols[4].text_input("export name", value="-".join(chosen) or "export", key="export_name")
    tiles = st.columns(4)
    tiled = tiles[0].toggle("Tiles (for a model that records with --tile)", key="export_tiled")
    tile = tiles[1].number_input("tile px", 64, 3840, 640, 32, key="export_tile", disabled=not tiled)
    overlap = tiles[2].number_input("tile overlap", 0.0, 0.9, 0.2, 0.05, key="export_overlap", disabled=not tiled)
    backgrounds = tiles[3].number_input("background tiles per labelled tile", 0.0, 10.0, 0.1, 0.05,
                                        key="export_backgrounds", disabled=not tiled)
    if st.button("Export", type="primary", disabled=not chosen, key="export_run"):
        options = ExportOptions(format=fmt, val=val, include_unreviewed=unreviewed, force=force, tile=int(tile) if tiled else None,
                                tile_overlap=float(overlap), background_ratio=float(backgrounds))
        try:  # one name component: the page never writes or replaces anything outside the exports
            summary = export_dataset([store(m) for m in chosen], export_dir(workspace(), name), taxonomy(), options)
        except (ExportError, StoreError) as exc:
            st.error(str(exc))
        else:
            st.success(f"{summary.path}: {summary.line()}")
            st.code(summary.next_step(), language="sh")
    st.subheader("Exports")
    exports = export_rows(workspace())
    if not exports:
        st.caption("none yet")
    rows = [{"export": e.export, "format": e.format, "images": e.images, "split": ", ".join(f"{k} {v}" for k, v in e.splits.items()),
             "boxes": e.boxes, "pseudo-labelled": e.pseudo_labelled, "tiles": e.tile, "missions": ", ".join(e.missions),
             "hash": e.export_hash[:12]} for e in exports]
    if rows:
        st.dataframe(rows, hide_index=True, width="stretch")


with friendly_errors():
    main()
