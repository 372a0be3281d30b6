"""Map: the flight track and the detections of a mission by class, drawn without any tile server
(points on a plain canvas, so it works offline); clicking a detection opens its frame in review."""

from __future__ import annotations

import pydeck as pdk
import streamlit as st
from common import chosen_mission, friendly_errors, taxonomy

from harvest import catalog
from harvest.geo import Camera
from harvest.review import open_boxes

st.title("Map")


def _rgb(hex_colour: str) -> list[int]:
    h = hex_colour.lstrip("#")
    return [int(h[i : i + 2], 16) for i in (0, 2, 4)]


def main() -> None:
    chosen = chosen_mission()
    if chosen is None:
        return
    name, _, view = chosen
    tax = taxonomy()
    colours = {c.name: _rgb(c.colour) for c in tax.classes}
    camera = Camera.from_mission(view.mission)
    track = [list(p) for p in catalog.track(view)]
    frames = [(f, open_boxes(view, f.frame_id)) for f in view.frames() if f.position]
    points = [{"lon": p.lon, "lat": p.lat, "cls": p.class_name, "score": round(p.score, 2), "frame": p.frame_id,
               "colour": colours.get(p.class_name, [200, 200, 200])}
              for p in catalog.placed_detections(name, view, frames, camera) if p.lat is not None]
    if not track:
        st.info("No frame of this mission has a position. Record or ingest with `--telemetry LOG`, or ingest a "
                "COCO file whose images carry GPS `meta`.")
        return
    st.caption(f"{len(track)} positioned frames, {len(points)} detections placed (camera: {camera.hfov_deg:g}° "
               f"field of view, pitch {camera.pitch_deg:g}°)")
    everything = track + [[p["lon"], p["lat"]] for p in points]
    view_state = pdk.data_utils.compute_view(everything, view_proportion=0.95)  # fit the track and the detections
    view_state.zoom = min(float(view_state.zoom), 19.0)
    layers = [
        pdk.Layer("PathLayer", [{"path": track}], get_path="path", get_color=[60, 60, 60], width_min_pixels=2),
        pdk.Layer("ScatterplotLayer", points, id="detections", get_position=["lon", "lat"], get_fill_color="colour",
                  get_radius=0.6, radius_min_pixels=5, radius_max_pixels=10, pickable=True),
    ]
    deck = pdk.Deck(layers=layers, initial_view_state=view_state, map_style=None,
                    tooltip={"text": "{cls} {score}"})
    event = st.pydeck_chart(deck, on_select="rerun", selection_mode="single-object", key="map")
    chosen_points = (getattr(event, "selection", None) or {}).get("objects", {}).get("detections", [])
    if chosen_points:
        frame = chosen_points[0]["frame"]
        st.query_params.update({"mission": name, "frame": frame})
        st.switch_page("page_review.py")
    st.dataframe([{k: p[k] for k in ("cls", "score", "lat", "lon")} for p in points], hide_index=True,
                 width="stretch")


with friendly_errors():
    main()
