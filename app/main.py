"""harvest review app: `harvest app` starts it (Streamlit, offline; loopback unless there are accounts).

Nothing of the workspace is rendered before :func:`auth.signed_in_user` returns: with accounts, a
client that has not logged in gets the login form and nothing else.
"""

from __future__ import annotations

from pathlib import Path

import streamlit as st

HERE = Path(__file__).resolve().parent

st.set_page_config(page_title="harvest", page_icon=":material/sailing:", layout="wide")

import common  # noqa: E402,F401  (puts the clone on sys.path)
from auth import logout_button, signed_in, signed_in_user  # noqa: E402

PAGES = [
    st.Page(str(HERE / "page_missions.py"), title="Missions", icon=":material/folder:", default=True, url_path="missions"),
    st.Page(str(HERE / "page_review.py"), title="Review", icon=":material/edit:", url_path="review"),
    st.Page(str(HERE / "page_tracks.py"), title="Tracks", icon=":material/timeline:", url_path="tracks"),
    st.Page(str(HERE / "page_gallery.py"), title="Gallery", icon=":material/photo_library:", url_path="gallery"),
    st.Page(str(HERE / "page_map.py"), title="Map", icon=":material/map:", url_path="map"),
]
ADMIN_PAGES = [
    st.Page(str(HERE / "page_export.py"), title="Export", icon=":material/dataset:", url_path="export"),
    st.Page(str(HERE / "page_evaluate.py"), title="Evaluate", icon=":material/monitoring:", url_path="evaluate"),
]

if not signed_in():
    # the pages are known (hidden, none of them runs), so the address asked for survives the login
    st.navigation(PAGES + ADMIN_PAGES, position="hidden")
    signed_in_user()  # the login form; stops the script until someone has logged in
    st.rerun()
user = signed_in_user()
st.session_state["user"] = user
logout_button(user)
# the pages check the role again (harvest.accounts.authorize): hiding a page is not enforcing
st.navigation(PAGES + (ADMIN_PAGES if user.may("export") else [])).run()
