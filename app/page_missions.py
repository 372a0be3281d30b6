"""Missions: every mission of the workspace with its counts, classes, review progress and model."""

from __future__ import annotations

import streamlit as st
from common import friendly_errors, mission_names, store, workspace

st.title("Missions")
st.caption(f"Workspace: {workspace().resolve()}")
names = mission_names()
if not names:
    st.info("No missions yet. `harvest demo` records a demo mission; `harvest record FRAMES` records yours.")
rows = []
with friendly_errors():
    for name in names:
        try:
            view = store(name).view()
        except Exception as exc:  # one broken mission must not hide the others
            st.error(f"{name}: {exc}")
            continue
        c = view.counts()
        model = (view.mission.get("model") or {}).get("path", "")
        rows.append({
            "mission": name,
            "frames": c["frames"],
            "reviewed": f"{c['reviewed']} / {c['frames']}",
            "raw": c["raw"],
            "merged": c["merged"],
            "human": c["human"],
            "skipped": c["skipped"],
            "classes": ", ".join(f"{k} {v}" for k, v in c["by_class"].items()),
            "model": model.rsplit("/", 1)[-1] or "-",
        })
if rows:
    st.dataframe(rows, hide_index=True, width="stretch")
    for r in rows:
        done, total = (int(x) for x in r["reviewed"].split(" / "))
        st.progress(done / total if total else 0.0, text=f"{r['mission']}: {r['reviewed']} frames reviewed")
