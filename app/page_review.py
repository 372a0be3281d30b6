"""Review: the learned review order of frames (harvest.review_order: each says why); fix each box, accept the frame, move on.

Reading goes through store queries, writing through harvest.review actions (each one an audit
event, naming the user). The frame and the queue position live in the URL (?mission=&frame=), so a
reload comes back to the same frame.

Several reviewers share a mission through claims (harvest.store.claims): each one's queue leaves out
the frames others are working on, and the frame shown is claimed for this reviewer. Each action says
which boxes this page showed, so a box someone changed meanwhile is refused, never overwritten.
"""

from __future__ import annotations

import streamlit as st
from common import chosen_mission, current_user, friendly_errors, mission_names, store, taxonomy
from editor import box_editor

from harvest import review
from harvest.review_order import review_order
from harvest.store.claims import claim_first, held_by_others, read_claims
from harvest.types import FrameStatus, provenance
from harvest.viz import legend_html

STATUS_FILTERS = {"to review": FrameStatus.PENDING.value, "reviewed": FrameStatus.REVIEWED.value, "all": None}

st.title("Review")


def act(mission_store, shown: tuple, action, *args) -> None:
    """Run a review action as this user on ``shown`` (the frame id and boxes this page showed when the
    user acted); a refusal (a role, a box someone changed meanwhile) shows as a message, and the page
    redraws from the store."""
    shown_frame, boxes = shown
    try:  # a frame other than the one shown (it left the queue meanwhile) is refused by apply
        review.apply(mission_store, action, *args, user=current_user(),
                     seen=review.Seen.of([shown_frame] if shown_frame else [], boxes))
    except (review.ReviewError, review.AccessDenied) as exc:
        st.session_state["review_message"] = str(exc)


def main() -> None:
    shown = st.session_state.get("review_seen", (None, []))  # the last run's boxes: what the user acted on
    chosen = chosen_mission()
    if chosen is None:
        return
    _, s, view = chosen
    tax = taxonomy()
    st.sidebar.radio("Frames", list(STATUS_FILTERS), key="status_filter", horizontal=True)
    st.sidebar.selectbox("Class", ["all classes", *tax.names], key="class_filter")
    st.sidebar.toggle("Show raw predictions (red)", key="show_raw", value=False)
    status = STATUS_FILTERS[st.session_state.get("status_filter", "to review")]
    cls = st.session_state.get("class_filter", "all classes")
    user = current_user()
    others = held_by_others(read_claims(s), user.name)
    if status == FrameStatus.PENDING:  # the learned order, refitted off this page's path; others' claims left out
        queue = review_order(s, tax, others=[store(n) for n in mission_names()], user=user.name,
                             cls=None if cls == "all classes" else cls, refit="background")
    else:
        queue = review.review_queue(view, tax, cls=None if cls == "all classes" else cls, status=status)
        queue = [q for q in queue if q.frame_id not in others]  # frames others are working on
    counts = view.counts()
    st.caption(f"{counts['reviewed']} of {counts['frames']} frames reviewed · {len(queue)} in this queue"
               + (f" · {len(others)} with other reviewers" if others else ""))
    if message := st.session_state.pop("review_message", None):
        st.warning(message)
    if not queue:
        st.success("Nothing left in this queue.")
        return

    ids = [q.frame_id for q in queue]
    wanted = st.query_params.get("frame")
    pos = ids.index(wanted) if wanted in ids else min(st.session_state.get("queue_pos", 0), len(ids) - 1)
    if user.may("review"):  # claim it; someone may have claimed it a moment ago: then the next free one
        claimed = claim_first(s, user.name, ids[pos:] + ids[:pos])
        if claimed is None:
            st.info("Every frame left in this queue is with another reviewer.")
            return
        pos = ids.index(claimed)
    item = queue[pos]
    frame = view.frame(item.frame_id)
    st.query_params["frame"] = item.frame_id
    st.session_state["queue_pos"] = pos

    nav = st.columns([1, 1, 3, 1, 1])
    if nav[0].button("Previous", disabled=pos == 0, width="stretch"):
        st.query_params["frame"] = ids[pos - 1]
        st.rerun()
    if nav[1].button("Next", disabled=pos + 1 >= len(ids), width="stretch"):
        st.query_params["frame"] = ids[pos + 1]
        st.rerun()
    nav[2].progress((pos + 1) / len(ids), text=f"frame {pos + 1} of {len(ids)} · {item.reason}")
    if nav[3].button("Undo", width="stretch", key="undo"):
        act(s, shown, review.undo, item.frame_id)
        st.rerun()
    if nav[4].button("Accept frame", type="primary", width="stretch", key="accept"):
        act(s, shown, review.accept_frame, item.frame_id)
        st.rerun()

    boxes = sorted(review.open_boxes(view, item.frame_id), key=lambda d: -float(d.score))  # list order
    st.session_state["review_seen"] = (item.frame_id, boxes)  # what the next action was made on
    raw = view.detections(item.frame_id, kind="raw") if st.session_state.get("show_raw") else []
    left, right = st.columns([7, 3])
    with left:
        current = st.selectbox("Class for new boxes", range(len(tax.names)), format_func=lambda i: f"{i + 1} {tax.names[i]}",
                               key="draw_class")
        st.html(legend_html(tax))
        action = box_editor(frame=frame, image_path=str(s.root / frame.original), boxes=boxes, raw=raw,
                            classes=tax.names, colours={c.name: c.colour for c in tax.classes},
                            current_class=current, show_raw=bool(raw),
                            selected=st.session_state.get("selected"), key=f"editor-{item.frame_id}")
        st.caption(f"{frame.width}x{frame.height} px · {', '.join(frame.source_names)[:200]}")
    if action and action.get("frame_id") == item.frame_id:
        kind = action.get("type")
        if kind == "select":
            st.session_state["selected"] = action.get("det_id")
        elif kind == "relabel":
            act(s, shown, review.relabel, action["det_id"], int(action["class_id"]), tax)
        elif kind == "move":
            act(s, shown, review.move, action["det_id"], action["box"])
        elif kind == "add":
            act(s, shown, review.add_box, item.frame_id, action["box"], int(action["class_id"]), tax)
        elif kind == "delete":
            act(s, shown, review.delete, action["det_id"])
        if kind != "select":
            st.rerun()

    with right:
        st.subheader(f"{len(boxes)} boxes")
        if frame.status == FrameStatus.REVIEWED:
            st.caption("This frame is reviewed.")
        for k, d in enumerate(boxes):
            others = " / ".join(f"{c} {v:.2f}" for c, v in d.class_scores.items())
            flag = " :material/warning:" if review.detection_risk(d, frozenset(tax.names[i] for i in tax.protected_ids)) == 0 else ""
            row = st.columns([5, 4, 2, 2], vertical_alignment="center", gap="small")
            score = f" {float(d.score):.2f}" if provenance(d) == "prediction" else ""
            row[0].markdown(f"**{k + 1}. {d.class_name}**{score} · {provenance(d)}{flag}",
                            help=f"{d.kind} · {d.status}" + (f" · members: {others}" if others else ""))
            if st.session_state.get(f"cls-{d.det_id}") != int(d.class_id):
                st.session_state[f"cls-{d.det_id}"] = int(d.class_id)  # the store is the truth
            row[1].selectbox("class", range(len(tax.names)), key=f"cls-{d.det_id}",
                             format_func=lambda i: tax.names[i], label_visibility="collapsed",
                             on_change=_relabel_from_select, args=(s, d.det_id))
            if row[2].button(":material/delete:", key=f"del-{d.det_id}", help="delete (reject) this box"):
                act(s, shown, review.delete, d.det_id)
                st.rerun()
            if len(d.members) > 1 and row[3].button(":material/call_split:", key=f"split-{d.det_id}",
                                                                 help="split the merge back into its raw boxes"):
                act(s, shown, review.split, d.det_id)
                st.rerun()


def _relabel_from_select(mission_store, det_id: str) -> None:
    act(mission_store, st.session_state.get("review_seen", (None, [])), review.relabel, det_id,
        int(st.session_state[f"cls-{det_id}"]), taxonomy())


with friendly_errors():
    main()
