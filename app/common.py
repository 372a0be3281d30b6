"""What every page shares: the workspace, the chosen mission, cached stores, errors as messages.

Pages only render and call harvest: store queries for reading, harvest.review actions for writing.
The workspace and the stores live in app/stores.py (auth.py needs them too, and this module asks
auth.py who the user is); they are named here as well, so a page imports what it needs from here.
"""

from __future__ import annotations

import base64
import mimetypes
import os
import sys
from contextlib import contextmanager
from pathlib import Path

import streamlit as st

ROOT = Path(__file__).resolve().parent.parent
if (ROOT / "harvest").is_dir() and str(ROOT) not in sys.path:  # `streamlit run app/main.py` from a clone
    sys.path.insert(0, str(ROOT))

from auth import current_user as _checked_user  # noqa: E402
from stores import local_folder, mission_names, shown_workspace, store, workspace  # noqa: E402,F401  (the pages' names for them)

from harvest.accounts import AccessDenied, User, authorize  # noqa: E402
from harvest.classes import TaxonomyError, load_taxonomy  # noqa: E402
from harvest.media import MediaError  # noqa: E402
from harvest.review import ReviewError  # noqa: E402
from harvest.store import StoreError  # noqa: E402
from harvest.workspace import adding_missions  # noqa: E402

EXPECTED = (StoreError, ReviewError, TaxonomyError, MediaError, AccessDenied, OSError, ValueError)


def current_user() -> User:
    """Who acts now, checked again against the accounts file and the session's age (a widget callback
    runs before app/main.py signs anyone in): AccessDenied when the session is over."""
    return _checked_user()


def require(work: str) -> User:
    """The page's own check of the user's role (hiding a page is not enforcing): stops the page with a
    message when the role does not allow ``work``."""
    user = current_user()
    try:
        authorize(user, work)
    except AccessDenied as exc:
        st.error(str(exc))
        st.stop()
    return user


def inline_image(container, path: Path, *, caption: str = "") -> None:
    """An image sent inside the page (a data URL), never through Streamlit's media route, which serves a
    file by its URL to anyone, logged in or not."""
    inline_jpeg(container, path.read_bytes(), caption=caption, kind=mimetypes.guess_type(path.name)[0] or "image/jpeg")


def inline_jpeg(container, data: bytes, *, caption: str = "", kind: str = "image/jpeg") -> None:
    """Image bytes sent inside the page (see inline_image)."""
    encoded = base64.b64encode(data).decode("ascii")
    note = f"<div style='font-size:0.8em;color:#666'>{caption}</div>" if caption else ""
    container.html(f"<img src='data:{kind};base64,{encoded}' style='width:100%;height:auto' alt=''>{note}")


@st.cache_resource
def taxonomy():
    return load_taxonomy(os.environ.get("HARVEST_CLASSES") or None)


def choose_mission() -> str | None:
    """The mission picked in the sidebar; kept in the URL (?mission=) so a reload shows the same one."""
    names = mission_names()
    if not names:
        st.info(f"No missions in {shown_workspace()} yet: {adding_missions(workspace())}.")
        return None
    wanted = st.query_params.get("mission") or st.session_state.get("mission") or names[0]
    index = names.index(wanted) if wanted in names else 0
    name = st.sidebar.selectbox("Mission", names, index=index, key="mission_select")
    if st.query_params.get("mission") != name:
        st.query_params["mission"] = name
    st.session_state["mission"] = name
    return name


def chosen_mission():
    """(name, store, committed view) of the mission picked in the sidebar, or None when there is none."""
    name = choose_mission()
    if name is None:
        return None
    s = store(name)
    return name, s, s.view()


@contextmanager
def friendly_errors():
    """Expected problems become a message on the page, never a traceback."""
    try:
        yield
    except EXPECTED as exc:
        st.error(str(exc))
