"""harvest review app: `harvest app` starts it (Streamlit on 127.0.0.1, offline)."""

from __future__ import annotations

from pathlib import Path

import streamlit as st

HERE = Path(__file__).resolve().parent

st.set_page_config(page_title="harvest", page_icon=":material/sailing:", layout="wide")
pages = [
    st.Page(str(HERE / "page_missions.py"), title="Missions", icon=":material/folder:", default=True, url_path="missions"),
    st.Page(str(HERE / "page_review.py"), title="Review", icon=":material/edit:", url_path="review"),
    st.Page(str(HERE / "page_gallery.py"), title="Gallery", icon=":material/photo_library:", url_path="gallery"),
    st.Page(str(HERE / "page_map.py"), title="Map", icon=":material/map:", url_path="map"),
    st.Page(str(HERE / "page_export.py"), title="Export", icon=":material/dataset:", url_path="export"),
    st.Page(str(HERE / "page_evaluate.py"), title="Evaluate", icon=":material/monitoring:", url_path="evaluate"),
]
st.navigation(pages).run()
