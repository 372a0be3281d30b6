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
from auth import logout_button, signed_in_user  # noqa: E402

user = signed_in_user()
st.session_state["user"] = user
logout_button(user)
pages = [
    st.Page(str(HERE / "page_missions.py"), title="Missions", icon=":material/folder:", default=True, url_path="missions"),
    st.Page(str(HERE / "page_review.py"), title="Review", icon=":material/edit:", url_path="review"),
    st.Page(str(HERE / "page_gallery.py"), title="Gallery", icon=":material/photo_library:", url_path="gallery"),
    st.Page(str(HERE / "page_map.py"), title="Map", icon=":material/map:", url_path="map"),
]
if user.may("export"):  # the pages check again (harvest.accounts.authorize): hiding is not enforcing
    pages += [
        st.Page(str(HERE / "page_export.py"), title="Export", icon=":material/dataset:", url_path="export"),
        st.Page(str(HERE / "page_evaluate.py"), title="Evaluate", icon=":material/monitoring:", url_path="evaluate"),
    ]
st.navigation(pages).run()
