"""Missions: every mission of the workspace with its counts, classes, review progress and model."""

from __future__ import annotations

import streamlit as st
from common import friendly_errors, shown_workspace, workspace

from harvest.catalog import mission_rows
from harvest.workspace import adding_missions

st.title("Missions")
st.caption(f"Workspace: {shown_workspace()}")
with friendly_errors():
    missions, problems = mission_rows(workspace())
    for problem in problems:  # one broken mission must not hide the others
        st.error(problem)
    if not missions and not problems:
        st.info(f"No missions yet. {adding_missions(workspace())}.")
    if missions:
        st.dataframe([{
            "mission": m.mission, "frames": m.frames, "reviewed": f"{m.reviewed} / {m.frames}", "raw": m.raw,
            "merged": m.merged, "human": m.human, "skipped": m.skipped,
            "classes": ", ".join(f"{k} {v}" for k, v in m.by_class.items()), "model": m.model or "-",
            "reviewed by": ", ".join(f"{u} {n}" for u, n in m.reviewers.items()) or "-",
        } for m in missions], hide_index=True, width="stretch")
        for m in missions:
            st.progress(m.reviewed_share, text=f"{m.mission}: {m.reviewed} / {m.frames} frames reviewed")
