"""Review: the learned review order of frames (harvest.review.queue: each says why); fix each box, accept
the frame, move on, from the keyboard.

Reading goes through store queries, writing through harvest.review actions (each one an audit
event, naming the user). The frame and the queue position live in the URL (?mission=&frame=), so a
reload comes back to the same frame.

Several reviewers share a mission through claims (harvest.store.claims): each one's queue leaves out
the frames others are working on, and the frame shown is claimed for this reviewer. Each action says
which boxes this page showed, so a box someone changed meanwhile is refused, never overwritten.

At the operator's pace: the review area is a fragment, so an action reruns it alone (not the sidebar,
not the page); each action is a callback, committed before the fragment draws the new state, so one
run per action; the next two frames of the queue are encoded on a background thread and sent to the
browser ahead of time (app/frame_media.py), and the browser keeps every frame and crop it got.
"""

from __future__ import annotations

import time

import frame_media
import streamlit as st
import track_strip
from common import EXPECTED, choose_mission, current_user, friendly_errors, mission_names, store, taxonomy
from editor import box_editor, frame_meta

from harvest import review
from harvest.store.claims import claim_first, held_by_others, read_claims
from harvest.types import FrameStatus
from harvest.viz import legend_html

STATUS_FILTERS = {"to review": FrameStatus.PENDING.value, "reviewed": FrameStatus.REVIEWED.value, "all": None}
EDITOR_KEY = "review_editor"
PREFETCH = 2
CLAIM_WINDOW = 256
"""The queue frames from the user's position offered to a claim first: one claim per reviewer, so the
first free one is among them unless a team of hundreds works the same queue (then the whole queue)."""

st.title("Review")


def act(mission_store, shown: tuple, action, *args, **kwargs):
    """Run a review action as this user on ``shown`` (the frame id, or the frame ids of a track's strip,
    and the boxes this page showed when the user acted); a refusal (a role, a box someone changed
    meanwhile) shows as a message, and the page redraws from the store. Returns the change, or None
    when it was refused."""
    shown_frames, boxes = shown
    frames = [shown_frames] if isinstance(shown_frames, str) else list(shown_frames or [])
    st.session_state["review_focus"] = time.time()  # the canvas takes the keys back after any action
    try:  # an action on a frame other than the one shown (it left the queue meanwhile) is refused by apply
        return review.apply(mission_store, action, *args, user=current_user(), seen=review.Seen.of(frames, boxes),
                            **kwargs)
    except (review.ReviewError, review.AccessDenied) as exc:
        st.session_state["review_message"] = str(exc)
    except EXPECTED as exc:  # the store could not commit it (a full disk, a broken log): an error, no change
        st.session_state["review_message"] = f"not saved: {type(exc).__name__}: {exc}"
    return None


# --- where the operator goes: the queue, and the frames this user has seen --------------------------


def _history() -> dict:
    return st.session_state.setdefault("review_history", {"frames": [], "at": -1})


def _remember(frame_id: str) -> None:
    """Browser-like: a frame shown after going back drops the frames ahead of it."""
    h = _history()
    if 0 <= h["at"] < len(h["frames"]) and h["frames"][h["at"]] == frame_id:
        return
    h["frames"] = h["frames"][: h["at"] + 1] + [frame_id]
    h["at"] = len(h["frames"]) - 1


def _go(frame_id: str | None, *, anywhere: bool = False) -> None:
    """Show ``frame_id`` next; ``anywhere``: even when it is not in the queue (a frame from this user's
    history, an undo's). A queue frame someone else claimed or reviewed meanwhile is not shown: the
    queue's next free frame is."""
    st.session_state["review_goto"] = frame_id if anywhere else None
    if frame_id is not None:
        st.query_params["frame"] = frame_id
    st.session_state["review_focus"] = time.time()


def go_previous() -> None:
    h = _history()
    if h["at"] > 0:
        h["at"] -= 1
        _go(h["frames"][h["at"]], anywhere=True)


def go_next(ids: list[str], current: str) -> None:
    h = _history()
    if h["at"] + 1 < len(h["frames"]):
        h["at"] += 1
        _go(h["frames"][h["at"]], anywhere=True)
        return
    _go(_after(ids, current))


def _position(ids: list[str], frame_id: str | None) -> int | None:
    """Where ``frame_id`` is in the queue (None: not in it). One scan, from the front, where the frame
    shown usually is: at 100,000 frames a membership test, an index and a rotated copy of the queue took
    several milliseconds each, a few times a run."""
    try:
        return ids.index(frame_id)
    except ValueError:
        return None


def _after(ids: list[str], current: str, wrap: bool = False) -> str | None:
    """The queue's frame after ``current`` (the one at the user's queue position when it left the queue);
    ``wrap``: after the last one, the first."""
    k = _position(ids, current)
    if k is not None:
        if k + 1 < len(ids):
            return ids[k + 1]
        return ids[0] if wrap and k > 0 else None
    return ids[min(st.session_state.get("queue_pos", 0), len(ids) - 1)] if ids else None


def accept_and_next(s, shown, ids: list[str], current: str) -> None:
    if act(s, shown, review.accept_frame, current) is not None:
        _go(_after(ids, current, wrap=True))


def undo_last(s, shown) -> None:
    """This user's last action, wherever it was: its frame is shown (this one, when the action was on
    it too: a track's action spans many frames)."""
    change = act(s, shown, review.undo)
    if change is not None and change.frame_ids and shown[0] not in change.frame_ids:
        _go(change.frame_ids[0], anywhere=True)


def on_editor_action(s, shown, ids: list[str], current: str) -> None:
    """One action from the editor (a key, a drag), as the callback of the run that showed ``shown``."""
    action = (st.session_state.get(EDITOR_KEY) or {}).get("action")
    if not action:
        return
    st.session_state["review_ack"] = action.get("nonce")  # the browser's "saving" ends with the run after this
    kind, tax = action.get("type"), taxonomy()
    if kind == "more":
        return  # the browser asks for what was not ready (the whole picture, the next frames)
    if action.get("frame_id") != current:
        if kind not in ("need_media", "select"):
            st.session_state["review_message"] = "not saved: that key was pressed on a frame this page no longer shows"
        return
    if kind == "relabel":
        act(s, shown, review.relabel, action["det_id"], int(action["class_id"]), tax)
    elif kind == "move":
        act(s, shown, review.move, action["det_id"], action["box"])
    elif kind == "add":
        act(s, shown, review.add_box, current, action["box"], int(action["class_id"]), tax)
    elif kind == "delete":
        act(s, shown, review.delete, action["det_id"])
    elif kind == "accept":
        accept_and_next(s, shown, ids, current)
    elif kind == "next":
        go_next(ids, current)
    elif kind == "prev":
        go_previous()
    elif kind == "undo":
        undo_last(s, shown)
    elif kind in ("confirm_track", "relabel_track", "delete_track", "split_track"):
        track_strip.track_action(act, s, shown, kind, action)
    elif kind == "carry":
        track_strip.request_carry(s, action)
    elif kind == "confirm_carry":
        track_strip.confirm_carry(act, s, shown, action)
    elif kind == "drop_carry":
        st.session_state.pop("review_carry", None)
    elif kind == "need_media":
        st.session_state["review_sent"] = set()  # the browser lost some: send everything again


# --- the page -------------------------------------------------------------------------------------


def main() -> None:
    name = choose_mission()
    if name is None:
        return
    tax = taxonomy()
    st.sidebar.radio("Frames", list(STATUS_FILTERS), key="status_filter", horizontal=True)
    st.sidebar.selectbox("Class", ["all classes", *tax.names], key="class_filter")
    st.sidebar.toggle("Show raw predictions (red)", key="show_raw", value=False)
    review_area(name)


@st.fragment
def review_area(name: str) -> None:
    with friendly_errors():
        _review_area(name)


def _choose_frame(s, view, ids: list[str], user) -> str | None:
    """The frame to show: the URL's, when it is in the queue or this user went to it (previous, next,
    undo: an accepted frame that left the queue can be gone back to), else the one at the user's queue
    position; claimed for a reviewer (someone may have claimed it a moment ago: then the next free one)."""
    wanted = st.query_params.get("frame")
    at = _position(ids, wanted)
    pos = at if at is not None else min(st.session_state.get("queue_pos", 0), max(0, len(ids) - 1))
    status = STATUS_FILTERS[st.session_state.get("status_filter", "to review")]  # a frame that left the queue
    back = bool(wanted and at is None and wanted == st.session_state.get("review_goto") and view.frame(wanted))
    if back:
        status = None  # one this user went back to, whatever it is now

    def candidates(window: int) -> list[str]:
        """The queue's first ``window`` frames from ``pos`` on, wrapping (the frame gone back to first)."""
        n = min(window, len(ids))
        rotated = ids[pos:pos + n] + ids[:max(0, n - (len(ids) - pos))]
        return [wanted, *rotated] if back else rotated

    first = candidates(CLAIM_WINDOW)
    if not first:
        return None
    if not user.may("review"):
        return first[0]
    chosen = claim_first(s, user.name, first, status=status)
    if chosen is None and len(ids) > CLAIM_WINDOW:  # every one of them taken: the whole queue
        chosen = claim_first(s, user.name, candidates(len(ids)), status=status)
    return chosen


def _review_area(name: str) -> None:
    s = store(name)
    view = s.view()
    tax = taxonomy()
    status = STATUS_FILTERS[st.session_state.get("status_filter", "to review")]
    cls = st.session_state.get("class_filter", "all classes")
    user = current_user()
    others = held_by_others(read_claims(s), user.name)
    # the learned order refitted off this page's path (pending frames); others' claims left out
    queue = review.review_queue(s, tax, status=status, cls=None if cls == "all classes" else cls, user=user.name,
                                others=[store(n) for n in mission_names()], refit="background")
    counts = view.counts()
    st.caption(f"{counts['reviewed']} of {counts['frames']} frames reviewed · {len(queue)} in this queue"
               + (f" · {len(others)} with other reviewers" if others else ""))
    message = st.session_state.pop("review_message", None)
    if message:
        st.warning(message)
    ids = queue.frame_ids
    history = _history()
    if not ids and st.query_params.get("frame") != st.session_state.get("review_goto"):
        st.success("Nothing left in this queue.")
        if history["frames"]:
            st.button("Previous", key="prev", on_click=go_previous)
        return
    frame_id = _choose_frame(s, view, ids, user)
    if frame_id is None:
        st.info("Every frame left in this queue is with another reviewer.")
        return
    frame = view.frame(frame_id)
    if st.query_params.get("frame") != frame_id:
        st.query_params["frame"] = frame_id
    pos = _position(ids, frame_id)
    if pos is not None:
        st.session_state["queue_pos"] = pos
    _remember(frame_id)

    boxes = sorted(review.open_boxes(view, frame_id), key=lambda d: -float(d.score))  # list order
    shown = (frame_id, boxes)
    st.session_state["review_seen"] = shown  # what the next action is made on
    nav = st.columns([1, 1, 3, 1, 1])
    nav[0].button("Previous", disabled=history["at"] <= 0, width="stretch", key="prev", on_click=go_previous)
    nav[1].button("Next", disabled=history["at"] + 1 >= len(history["frames"]) and _after(ids, frame_id) is None,
                  width="stretch", key="next", on_click=go_next, args=(ids, frame_id))
    where = (f"frame {pos + 1} of {len(ids)} · {queue[pos].reason}" if pos is not None
             else f"a {frame.status} frame you have seen (not in this queue)")
    nav[2].progress(((pos or 0) + 1) / max(1, len(ids)), text=where)
    readonly = not user.may("review")
    if readonly:  # a viewer sees frames, boxes, crops and the queue, and is offered no action
        nav[3].caption("read-only: your role is viewer")
        st.info("This page is read-only: your role is viewer, so you see the frames, boxes, crops and the queue, "
                "and an admin can make you a reviewer (harvest users role NAME reviewer).")
    else:
        nav[3].button("Undo", width="stretch", key="undo", on_click=undo_last, args=(s, shown))
        nav[4].button("Accept frame", type="primary", width="stretch", key="accept", on_click=accept_and_next,
                      args=(s, shown, ids, frame_id))

    current = st.selectbox("Class for new boxes", range(len(tax.names)), format_func=lambda i: f"{i + 1} {tax.names[i]}",
                           key="draw_class")
    st.html(legend_html(tax))
    raw = view.detections(frame_id, kind="raw") if st.session_state.get("show_raw") else []
    _editor(s, view, frame, boxes, raw, ids, pos, current, message, shown, tax, readonly)
    st.caption(f"{frame.width}x{frame.height} px · {', '.join(frame.source_names)[:200]}")
    if not readonly:
        _mouse_controls(s, shown, boxes, tax)


def _editor(s, view, frame, boxes, raw, ids, pos, current, message, shown, tax, readonly) -> None:
    """The editor with only what the browser lacks: this frame (a small preview first when its whole
    picture is not made yet), new crops, and the next frames of the queue (their pictures once the
    background thread has them, and their boxes) with the frames each key goes to, so the browser
    paints accept, next and previous at once and shows them as saving until this page commits them."""
    sent = st.session_state.setdefault("review_sent", set())
    protected = frozenset(tax.names[i] for i in tax.protected_ids)
    colours = {c.name: c.colour for c in tax.classes}
    path = str(s.root / frame.original)
    whole = frame.frame_id in sent or frame_media.ready(path)
    image, missing = frame_media.frame_image(path) if whole else frame_media.preview(path)
    if frame.frame_id in sent:
        image = None
    if whole:
        crops = frame_media.crops(s, boxes)
    else:  # the whole picture and the crops are made on the background thread; the browser asks again
        frame_media.warm(s, path, boxes)
        crops = frame_media.cached_crops(boxes)[0]
    more = not whole  # the browser asks again for the whole picture (one more run)
    # a run that carries this frame's whole picture (a page just opened, a jump) sends the next frames'
    # pictures with the run the browser asks for once it has painted it: the first frame does not wait
    # for three pictures
    hold, held = image is not None and whole, False
    crops = {k: v for k, v in crops.items() if k not in sent}
    prefetch, ahead = {}, {}
    nav = _nav(ids, frame.frame_id)
    qp = pos + 1 if pos is not None else st.session_state.get("queue_pos", 0)
    upcoming = [f for f in ids[qp:qp + PREFETCH + (pos is None)] if f != frame.frame_id]
    for fid in dict.fromkeys([*upcoming[:PREFETCH], *(f for f in nav.values() if f)]):
        nxt = view.frame(fid)
        if nxt is None:
            continue
        nboxes = review.open_boxes(view, fid)
        ahead[fid] = frame_meta(nxt, sorted(nboxes, key=lambda d: -float(d.score)), colours, protected)
        if fid not in upcoming:
            continue  # a frame of the history: the browser has its picture when it showed it
        npath = str(s.root / nxt.original)
        if not frame_media.ready(npath):  # sent with a later run: one is always ready a frame ahead
            frame_media.warm(s, npath, nboxes)
            continue
        if hold:
            held = held or fid not in sent
            continue
        if fid not in sent and (got := frame_media.frame_image(npath)[0]):
            prefetch[fid] = got
        crops.update({k: v for k, v in frame_media.crops(s, nboxes).items() if k not in sent})
    tracks, strip_crops, strips_pending = track_strip.strips(s, view, frame.frame_id, boxes, colours)
    carried, carrying = track_strip.proposals(s, view, colours, strip_crops)
    crops.update({k: v for k, v in strip_crops.items() if k not in sent})
    more = more or held or strips_pending or carrying
    flagged = {d.det_id for d in boxes if review.detection_risk(d, protected) == 0}
    painted = st.session_state["review_painted"] = st.session_state.get("review_painted", 0) + 1
    box_editor(frame=frame, image=image, preview=not whole, missing=missing, boxes=boxes, raw=raw, crops=crops,
               prefetch=prefetch, ahead=ahead, nav=nav, more=more, more_soon=held, classes=tax.names, colours=colours,
               current_class=current, show_raw=bool(raw), flagged=flagged, painted=painted,
               ack=st.session_state.get("review_ack"), focus=st.session_state.get("review_focus"),
               message=message or "", tracks=tracks, carried=carried, readonly=readonly, key=EDITOR_KEY, on_action=lambda: on_editor_action(s, shown, ids, frame.frame_id))
    if image and whole:
        sent.add(frame.frame_id)
    sent.update(prefetch)
    sent.update(k for k, v in crops.items() if v is not None)


def _nav(ids: list[str], current: str) -> dict[str, str | None]:
    """The frame each key would show (accept and next, next, previous), as the callbacks choose them; the
    browser paints it at once and the run after the commit confirms or corrects it."""
    h = _history()
    ahead = h["frames"][h["at"] + 1] if h["at"] + 1 < len(h["frames"]) else _after(ids, current)
    return {"accept": _after(ids, current, wrap=True), "next": ahead,
            "prev": h["frames"][h["at"] - 1] if h["at"] > 0 else None}


MOUSE_KEY = "review_mouse"


def _mouse_controls(s, shown, boxes, tax) -> None:
    """A select box and buttons per box, in an expander drawn empty until it is opened (its state is a
    widget's: opening it reruns the page). Its 50 widgets of a 12-box frame were drawn, closed, at every
    run, and the browser rendered them with the editor: at 100,000 frames a key's commit came back 13-17 %
    later (bench/review_pace.py), and alternating probes painted the first frame 0.1-0.2 s later (a gain
    the bench's first-frame runs do not tell from their noise)."""
    with st.expander("Class, delete and split with the mouse", key=MOUSE_KEY, on_change="rerun"):
        st.session_state["review_selects"] = set()
        if not st.session_state.get(MOUSE_KEY):
            return
        st.session_state["review_selects"] = {_select_key(d) for d in boxes}  # what this run drew
        for k, d in enumerate(boxes):
            row = st.columns([1, 5, 1, 1], vertical_alignment="center", gap="small")
            row[0].markdown(f"#{k + 1}")
            # one widget per box and class (the store is the truth): a class changed elsewhere is a new
            # widget, so no value the browser held for an older one can come back as a change
            row[1].selectbox("class", range(len(tax.names)), index=int(d.class_id), key=_select_key(d),
                             format_func=lambda i: tax.names[i], label_visibility="collapsed",
                             on_change=_relabel_from_select, args=(s, d))
            row[2].button(":material/delete:", key=f"del-{d.det_id}", help="delete (reject) this box",
                          on_click=act, args=(s, shown, review.delete, d.det_id))
            if len(d.members) > 1:
                row[3].button(":material/call_split:", key=f"split-{d.det_id}",
                              help="split the merge back into its raw boxes",
                              on_click=act, args=(s, shown, review.split, d.det_id))


def _select_key(d) -> str:
    return f"cls-{d.det_id}-{int(d.class_id)}"


def _relabel_from_select(mission_store, d) -> None:
    """A class chosen in the box's select box. Streamlit also calls this with the values the browser
    sent for select boxes the last run no longer drew (a frame shown before; the box's select box for
    the class it had before a key relabelled or undid it), and a select box drawn where another was
    may report that one's value: seen as relabels nobody chose (the two-reviewers test; the bench at
    100,000 frames, where one put a box back to the class an undo had just taken back). So one widget
    per box and class, drawn at the store's class, and only a select box the last run drew, of a box
    the page shows, set to another class than the box has, relabels."""
    seen = st.session_state.get("review_seen", (None, []))
    shown = {b.det_id: b for b in seen[1]}
    value = st.session_state.get(_select_key(d))
    if (value is None or _select_key(d) not in st.session_state.get("review_selects", ()) or d.det_id not in shown
            or int(shown[d.det_id].class_id) == int(value)):
        return
    act(mission_store, seen, review.relabel, d.det_id, int(value), taxonomy())


with friendly_errors():
    main()
