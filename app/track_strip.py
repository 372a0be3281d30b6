"""The review page's tracks: each shown box's track as a strip of crops, the keys that act on a whole
track, and the proposals of a drawn box carried to its neighbouring frames.

Render and call only: the tracks are harvest.review.tracks', the actions harvest.review's. What the
page sent is kept in the session (``review_strips``: track id -> the boxes its strip showed;
``review_proposals``: the proposals shown), so an action covers exactly what the person saw, checked
by review.apply (``Seen``): a box the tracker added after the strip was drawn is refused as stale.
Crops of a strip are cut on the background thread (app/frame_media.py), and the browser lets a track
key act only once every crop of its strip is painted.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace

import frame_media
import streamlit as st
from common import taxonomy

from harvest import review
from harvest.review.tracks import link_in_background, track_detections, tracks_near
from harvest.store import MissionStore, MissionView
from harvest.types import Detection, provenance

_carrying = ThreadPoolExecutor(max_workers=1, thread_name_prefix="harvest-carry")
_carried: dict[tuple, Future] = {}
_carried_lock = threading.Lock()


def _strip_box(d: Detection, position: int, here: str, colours: dict[str, str]) -> dict:
    return {"id": d.det_id, "frame_id": d.frame_id, "n": position + 1, "score": float(d.score), "label": d.class_name,
            "prov": str(provenance(d)), "colour": colours.get(d.class_name, "#28dc50"), "here": d.frame_id == here,
            "crop": frame_media.crop_key(d.det_id, d.box)}


def strips(s: MissionStore, view: MissionView, frame_id: str, boxes: list[Detection], colours: dict[str, str]
           ) -> tuple[dict, dict[str, str | None], bool]:
    """(track id -> what its strip shows, the crops the browser lacks that are made, whether some are
    still being made) for the shown boxes' tracks; what each strip showed is kept for the actions.
    Tracks being linked are not waited for: the browser asks again only for crops (a page that reran
    every 250 ms while a new mission is linked would cut a box short while it is being drawn)."""
    link_in_background(s)
    wanted = {d.track_id for d in boxes if d.track_id}
    near = tracks_near(view, frame_id) if wanted else {}
    out, kept, dets_all = {}, {}, []
    for tid in wanted:
        track = near.get(tid)
        if track is None:
            continue
        dets = track_detections(view, track)
        at = {b.det_id: b.position for b in track.boxes}
        kept[tid] = dets
        dets_all.extend(dets)
        out[tid] = {"id": tid, "label": track.class_name, "frames": track.frames, "pending": track.pending,
                    "boxes": [_strip_box(d, at[d.det_id], frame_id, colours) for d in dets]}
    st.session_state["review_strips"] = kept
    crops, complete = frame_media.cached_crops(dets_all)
    if not complete:
        frame_media.warm_crops(s, dets_all)
    return out, crops, not complete


def seen_for(shown: tuple, track_id: str) -> tuple[list[str], list[Detection]]:
    """The frames and boxes a track action was made on: the shown frame's and the track's strip."""
    frame_id, boxes = shown
    strip = st.session_state.get("review_strips", {}).get(track_id, [])
    return [frame_id, *dict.fromkeys(d.frame_id for d in strip)], [*boxes, *strip]


def track_action(act, s, shown, kind: str, action: dict) -> None:
    """A track key from the editor: confirm (C), relabel (Shift+1-9), delete (Shift+Del), split (S)."""
    tid = action.get("track_id")
    if tid not in st.session_state.get("review_strips", {}):
        st.session_state["review_message"] = "not saved: that track's strip is no longer on this page"
        return
    frames, boxes = seen_for(shown, tid)
    seen = (frames, boxes)
    if kind == "confirm_track":
        act(s, seen, review.confirm_track, tid)
    elif kind == "relabel_track":
        act(s, seen, review.relabel_track, tid, int(action["class_id"]), taxonomy())
    elif kind == "delete_track":
        act(s, seen, review.delete_track, tid)
    elif kind == "split_track":
        act(s, seen, review.split_track, tid, shown[0])


def request_carry(s: MissionStore, action: dict) -> None:
    """Carry a drawn box to its neighbours (A): the proposals are made on a thread; the page shows them
    once they are."""
    det = s.view().detection(action.get("det_id") or "")
    if det is None:
        st.session_state["review_message"] = "select the box you drew to carry it to the next frames"
        return
    key = (str(s.root), det.det_id, tuple(det.box))
    with _carried_lock:
        if key not in _carried:
            _carried[key] = _carrying.submit(review.carry, s, det.frame_id, det.box)
            while len(_carried) > 32:  # a box carried long ago is carried again if asked
                _carried.pop(next(iter(_carried)))
    st.session_state["review_carry"] = key


def _as_box(det: Detection, k: int, p) -> Detection:
    """A proposal as a box to cut its crop from (never stored: its crop is a cache file, no record)."""
    return replace(det, det_id=f"proposal-{det.det_id}-{k}", frame_id=p.frame_id, box=p.box, crop=None, moved=True)


def proposals(s: MissionStore, view: MissionView, colours: dict[str, str], crops: dict[str, str | None]
              ) -> tuple[dict | None, bool]:
    """What the proposal strip shows (None: nothing asked; its crops are added to ``crops``), and
    whether it is still being made."""
    key = st.session_state.get("review_carry")
    if not key or key[0] != str(s.root):
        return None, False
    future = _carried.get(key)
    det = view.detection(key[1])
    if future is None or det is None:
        st.session_state.pop("review_carry", None)
        return None, False
    if not future.done():
        return {"for": det.det_id, "ready": False, "boxes": []}, True
    try:
        made = future.result()
    except Exception as exc:  # noqa: BLE001 - shown to the operator, the page goes on
        st.session_state.pop("review_carry", None)
        return {"for": det.det_id, "ready": True, "boxes": [], "error": f"{type(exc).__name__}: {exc}"}, False
    st.session_state["review_proposals"] = {"for": det.det_id, "class_id": int(det.class_id), "made": made}
    colour = colours.get(det.class_name, "#28dc50")
    boxes = [_as_box(det, k, p) for k, p in enumerate(made)]
    got, complete = frame_media.cached_crops(boxes)
    if not complete:
        frame_media.warm_crops(s, boxes)
    crops.update(got)
    return {"for": det.det_id, "ready": True, "label": det.class_name, "colour": colour,
            "boxes": [{"k": k, "frame_id": p.frame_id, "offset": p.offset, "match": p.match, "box": list(p.box),
                       "crop": frame_media.crop_key(b.det_id, b.box)} for k, (p, b) in enumerate(zip(made, boxes,
                                                                                              strict=True))]
            }, not complete


def confirm_carry(act, s, shown, action: dict) -> None:
    """Y: the proposals the strip still shows (those removed from it left out) become boxes this person
    drew, in one action."""
    kept = st.session_state.get("review_proposals") or {}
    made = kept.get("made") or []
    keep = [made[k] for k in action.get("keep", []) if 0 <= int(k) < len(made)]
    if not keep or kept.get("for") != action.get("det_id"):
        st.session_state["review_message"] = "no proposals to confirm"
        return
    frame_id, boxes = shown
    seen = ([frame_id, *(p.frame_id for p in keep)], boxes)
    if act(s, seen, review.confirm_proposals, keep, kept["class_id"], taxonomy(), drawn=kept["for"]) is not None:
        st.session_state.pop("review_carry", None)
        st.session_state.pop("review_proposals", None)
