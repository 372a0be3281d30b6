"""Tracks: a mission's objects across its video frames, longest and least certain first (where one
action on the Review page saves most). Each row opens the track's first frame on the Review page,
where the strip under the frame shows it whole and C / Shift+1-9 / X / S act on it."""

from __future__ import annotations

import streamlit as st
from common import chosen_mission, friendly_errors

from harvest.review.tracks import link_in_background, mission_tracks

st.title("Tracks")


def main() -> None:
    chosen = chosen_mission()
    if chosen is None:
        return
    name, s, view = chosen
    if link_in_background(s):
        st.info("Linking this mission's boxes into tracks (Ultralytics' BoT-SORT, from the log): reload in a moment.")
    tracks = mission_tracks(view)
    if not tracks:
        st.info("No tracks yet: the mission's frames are in no sequence (a video, numbered stills, frames that look "
                "alike), or hold no boxes.")
        return
    long = [t for t in tracks if t.frames > 1]
    st.caption(f"{len(tracks)} tracks · {len(long)} across more than one frame · "
               f"{sum(t.pending for t in tracks)} unconfirmed boxes in them")
    rows = [{"track": t.track_id.rsplit("-", 1)[1], "class": t.class_name, "frames": t.frames,
             "unconfirmed": t.pending, "mean score": round(t.mean_score, 2),
             "open": f"/review?mission={name}&frame={t.boxes[0].frame_id}"} for t in tracks]
    st.dataframe(rows, hide_index=True, width="stretch",
                 column_config={"open": st.column_config.LinkColumn("first frame", display_text="review")})


with friendly_errors():
    main()
