"""Gallery: crops of the merged boxes, one class at a time; tick several and relabel or reject them
together -- the fastest way to fix a class the model keeps confusing."""

from __future__ import annotations

import streamlit as st
from common import chosen_mission, current_user, friendly_errors, inline_jpeg, taxonomy

from harvest import review
from harvest.review.crops import crop_jpegs
from harvest.types import Detection, Provenance, provenance

PAGE = 48
COLUMNS = 8

st.title("Gallery")


def main() -> None:
    chosen = chosen_mission()
    if chosen is None:
        return
    _, s, view = chosen
    tax = taxonomy()
    dets = review.open_boxes(view)
    by_class: dict[str, list[Detection]] = {}
    for d in dets:
        by_class.setdefault(d.class_name, []).append(d)
    if not by_class:
        st.info("No boxes in this mission yet.")
        return
    names = [n for n in tax.names if n in by_class]
    cls = st.sidebar.radio("Class", names, format_func=lambda n: f"{n} ({len(by_class[n])})", key="gallery_class")
    crops = sorted(by_class[cls], key=lambda d: float(d.score))  # doubtful ones first
    pages = max(1, (len(crops) + PAGE - 1) // PAGE)
    page = st.sidebar.number_input("Page", 1, pages, 1, key="gallery_page") - 1
    shown = crops[page * PAGE : (page + 1) * PAGE]
    colour = next((c.colour for c in tax.classes if c.name == cls), "#888")
    st.html(f"<div style='border-left:6px solid {colour};padding-left:8px'>{len(crops)} {cls} boxes, lowest score "
            f"first · page {page + 1} of {pages} · each crop says who stands behind it (human, confirmed, or a "
            "prediction with its score)</div>")

    bar = st.columns([2, 1, 1, 2])
    target = bar[0].selectbox("Relabel selected as", tax.names, key="gallery_target")
    seen = st.session_state.get("gallery_seen", [])  # the crops as this page last showed them
    # a ticked crop someone else changed meanwhile still counts, so the action is refused with their name
    # rather than silently dropped
    ids = {d.det_id for d in shown}
    gone = [d for d in seen if d.det_id not in ids and d.class_name == cls]
    picked = [d.det_id for d in [*shown, *gone] if st.session_state.get(f"pick-{d.det_id}")]
    user = current_user()
    if message := st.session_state.pop("gallery_message", None):
        st.warning(message)
    if bar[1].button(f"Relabel {len(picked)}", disabled=not picked, key="gallery_relabel"):
        _act(s, review.relabel, picked, tax.resolve(target), tax, user=user, seen=_seen(seen))
        _clear(picked)
        st.rerun()
    if bar[2].button(f"Reject {len(picked)}", disabled=not picked, key="gallery_reject"):
        _act(s, review.delete, picked, user=user, seen=_seen(seen))
        _clear(picked)
        st.rerun()
    if bar[3].button("Undo my last", key="gallery_undo"):
        _act(s, review.undo, user=user)
        st.rerun()
    st.session_state["gallery_seen"] = shown

    jpegs = crop_jpegs(s, shown)  # cut from the originals on first view when the drone wrote none
    for start in range(0, len(shown), COLUMNS):
        cols = st.columns(COLUMNS)
        for col, d in zip(cols, shown[start : start + COLUMNS], strict=False):
            if jpegs.get(d.det_id):
                inline_jpeg(col, jpegs[d.det_id])
            else:
                col.caption("(no crop)")
            prov = provenance(d)
            label = f"{d.score:.2f} · {prov}" if prov == Provenance.PREDICTION else str(prov)
            col.checkbox(label, key=f"pick-{d.det_id}")


def _act(mission_store, action, *args, **kwargs) -> None:
    """A review action as this user; a refusal (a role, a stale box) is a message, the page redraws."""
    try:
        review.apply(mission_store, action, *args, **kwargs)
    except (review.ReviewError, review.AccessDenied) as exc:
        st.session_state["gallery_message"] = str(exc)


def _seen(shown) -> review.Seen:
    return review.Seen.of({d.frame_id for d in shown}, shown)


def _clear(ids) -> None:
    for det_id in ids:
        st.session_state.pop(f"pick-{det_id}", None)


with friendly_errors():
    main()
