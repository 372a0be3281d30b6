"""The box editor: a canvas over the frame where the operator selects, relabels (keys 1-9), moves,
resizes, draws and deletes boxes, zooms (wheel, F to the selected box) and pans (shift-drag), and
reviews from the keyboard (Enter accepts and goes on, arrows move through the frames, U undoes); beside
it the box list, each box's crop magnified, its row lit while the box is selected; under it the
selected box's track as a strip of crops, one per frame, and the keys that act on the whole track
(app/track_strip.py), and the proposals of a drawn box carried to its neighbouring frames.

A Streamlit components v2 element with inline JS, so nothing is built or downloaded. It keeps one key
(the canvas, and with it the keyboard focus, survive every rerun) and the browser keeps each frame and
crop it was sent for the session, so the page sends the next frames ahead of time and a rerun after
an action carries only boxes. Boxes travel in original pixel coordinates both ways, and every edit
comes back to Python as one action, which the page turns into a harvest.review call.

At the operator's pace without giving up the store as the truth: a key's change (the next frame
after accept, next or previous, a relabelled or deleted box) is painted at once from what the browser
holds, under a yellow "saving" mark and a dashed outline; the mark goes only when the run after the
commit sends the store's state back (the action's nonce acknowledged), and a refused or failed commit
paints the store's state with its error instead. One action is with the server at a time: a key that
needs it meanwhile waits for the answer, then acts on what the store holds.
"""

from __future__ import annotations

import html
from pathlib import Path

import frame_media
import streamlit as st

from harvest.review import detection_risk
from harvest.types import Detection, Frame, provenance
from harvest.viz import BOX_STYLES

KEYMAP = [
    ("Enter / Space", "accept the frame, go to the next"),
    ("\u2192 / N", "next frame"),
    ("\u2190 / P", "previous frame (the ones you have seen, accepted ones too)"),
    ("U / Ctrl+Z", "undo your last action, show its frame"),
    ("Tab / Shift+Tab", "select the next / previous box"),
    ("1-9", "relabel the selected box (nothing selected: the class of new boxes)"),
    ("Delete", "delete (reject) the selected box"),
    ("F", "zoom to the selected box; 0 resets the zoom"),
    ("R", "show or hide the raw predictions"),
    ("drag / shift-drag / wheel", "draw or move a box / pan / zoom"),
    ("C", "confirm the selected box's whole track (every frame of the strip below)"),
    ("Shift+1-9", "relabel the selected box's whole track"),
    ("Shift+Delete / X", "delete (reject) the selected box's whole track"),
    ("S", "split the selected box's track: this frame starts a new one"),
    ("A", "carry the selected box you drew to the next and previous frames (proposals)"),
    ("Y", "confirm the proposals still in their strip (click one to remove it first)"),
    ("Esc", "unselect (and drop the proposals), and leave the editor (the keys stop)"),
    ("?", "show or hide this map"),
]
CAPTION = ("Keys: Enter accept & next \u00b7 \u2190 \u2192 frames \u00b7 U undo \u00b7 Tab box \u00b7 1-9 class "
           "\u00b7 Del delete \u00b7 C / Shift+1-9 / X / S track \u00b7 A carry \u00b7 ? all keys")
READONLY_CAPTION = "Read-only (viewer): \u2190 \u2192 frames \u00b7 Tab box \u00b7 F zoom \u00b7 R raw \u00b7 ? keys"

JS = (Path(__file__).resolve().parent / "editor.js").read_text(encoding="utf-8")
"""The editor's browser half: app/editor.js (a Streamlit components v2 module, inline: nothing built)."""

CSS = """
.hv-root { display: flex; gap: 12px; align-items: flex-start; font-family: sans-serif; }
.hv-main { flex: 7 1 0; min-width: 0; }
.hv-stage { position: relative; }
.hv-canvas { width: 100%; height: auto; border-radius: 4px; cursor: crosshair; outline: none; display: block; }
.hv-canvas:focus { box-shadow: 0 0 0 2px var(--st-primary-color, #ff4b4b); }
.hv-keys { position: absolute; inset: 8px; background: rgba(20, 24, 30, 0.88); color: #fff; padding: 12px 16px;
  border-radius: 6px; font-size: 0.85rem; overflow: auto; }
.hv-keys table { border-collapse: collapse; }
.hv-keys td { padding: 2px 10px 2px 0; vertical-align: top; }
.hv-keys kbd { background: #eee; color: #111; border-radius: 3px; padding: 0 4px; font-family: monospace; }
.hv-busy { position: absolute; left: 8px; top: 8px; background: #ffd400; color: #000; font-weight: 600;
  padding: 2px 8px; border-radius: 4px; font-size: 0.85rem; }
.hv-saving .hv-canvas { outline: 3px dashed #ffd400; outline-offset: -3px; }
.hv-info, .hv-caption { font-size: 0.8rem; opacity: 0.8; margin-top: 0.25rem; }
.hv-message { color: #b00020; font-size: 0.85rem; margin-top: 0.25rem; }
.hv-list { flex: 3 1 0; min-width: 220px; overflow-y: auto; }
.hv-head { font-weight: 600; font-size: 1.1rem; margin-bottom: 6px; }
.hv-row { display: flex; gap: 8px; align-items: center; padding: 4px; border-radius: 4px; cursor: pointer;
  border: 2px solid transparent; }
.hv-row:hover { background: rgba(128, 128, 128, 0.12); }
.hv-row.hv-selected { border-color: #ffd400; background: rgba(255, 212, 0, 0.18); }
.hv-crop { width: 112px; height: 112px; object-fit: contain; image-rendering: auto; border-radius: 3px;
  flex: none; }
.hv-nocrop { width: 96px; height: 64px; background: #3a3f47; color: #ccc; font-size: 0.75rem; display: flex;
  align-items: center; justify-content: center; }
.hv-text { font-size: 0.9rem; }
.hv-strip { margin-top: 6px; font-size: 0.8rem; }
.hv-strip-head { font-weight: 600; margin-bottom: 4px; }
.hv-strip-rows { display: flex; flex-wrap: wrap; gap: 6px; padding-bottom: 4px; }
.hv-cell { flex: none; text-align: center; border: 2px solid transparent; border-radius: 4px; padding: 2px; }
.hv-cell img, .hv-cell .hv-nocrop { width: 72px; height: 72px; object-fit: contain; display: block; }
.hv-cell.hv-here { border-color: #ffd400; }
.hv-cell.hv-dropped { opacity: 0.25; }
.hv-cell.hv-proposal { cursor: pointer; border-style: dashed; border-color: #888; }
.hv-note { font-size: 0.85rem; margin-top: 0.25rem; color: #0a6; }
"""

_editor = st.components.v2.component("harvest.box_editor", js=JS, css=CSS)


def _ink(hex_colour: str) -> str:
    """Black or white text, whichever reads on the class colour."""
    r, g, b = (int(hex_colour.lstrip("#")[k : k + 2], 16) for k in (0, 2, 4))
    return "#000" if 0.299 * r + 0.587 * g + 0.114 * b > 140 else "#fff"


VIEWER_KEYS = frozenset({"\u2192 / N", "\u2190 / P", "Tab / Shift+Tab", "F", "R", "?"})
"""The keys a viewer's editor has: it looks, and offers no action."""


def keymap_html(readonly: bool = False) -> str:
    rows = "".join(f"<tr><td><kbd>{html.escape(k)}</kbd></td><td>{html.escape(v)}</td></tr>" for k, v in KEYMAP
                   if not readonly or k in VIEWER_KEYS)
    return f"<b>Keys</b> (while the frame has focus; click it or press Tab to it)<table>{rows}</table>"


def _box(d: Detection, n: int, colours: dict[str, str], flagged: bool) -> dict:
    colour = colours.get(d.class_name, "#28dc50")
    return {"id": d.det_id, "box": list(d.box), "label": d.class_name, "score": float(d.score), "kind": d.kind,
            "prov": str(provenance(d)), "colour": colour, "ink": _ink(colour), "n": n,
            "crop": frame_media.crop_key(d.det_id, d.box), "flag": flagged, "track": d.track_id,
            "help": f"{d.kind} \u00b7 {d.status}" + (
                f" \u00b7 members: {' / '.join(f'{c} {v:.2f}' for c, v in d.class_scores.items())}"
                if len(d.class_scores) > 1 else "")}


def frame_meta(frame: Frame, boxes: list[Detection], colours: dict[str, str], protected: frozenset[str]) -> dict:
    """What the browser paints of a frame it may go to next (its size and boxes, in list order), so a
    key paints it at once; the run after the key sends the store's state again."""
    return {"frame_id": frame.frame_id, "width": frame.width, "height": frame.height,
            "reviewed": frame.status == "reviewed", "missing": "",
            "boxes": [_box(d, n, colours, detection_risk(d, protected) == 0) for n, d in enumerate(boxes, start=1)]}


def box_editor(*, frame: Frame, image: str | None, preview: bool, missing: str, boxes: list[Detection],
               raw: list[Detection], crops: dict[str, str | None], prefetch: dict[str, str], ahead: dict[str, dict],
               nav: dict[str, str | None], more: bool, classes: list[str], colours: dict[str, str],
               current_class: int, show_raw: bool, flagged: set[str], painted: int, ack, focus, message: str,
               key: str, on_action, more_soon: bool = False, view_width: int = 1100, tracks: dict | None = None,
               carried: dict | None = None, readonly: bool = False) -> None:
    """Mount the editor. ``image``/``crops``/``prefetch`` hold only what the browser was not sent yet
    (it keeps what it got; ``preview``: image is the small first picture); ``ahead``: frame_meta of the
    frames ``nav`` names (where accept, next and previous go) and of the next ones; ``more``: something
    was not ready, the browser asks again (``more_soon``: once this frame's picture is decoded and painted,
    for what was held back so that it paints first; else after a moment, for what the background
    thread makes); ``tracks``: the strips of the shown boxes' tracks (app/track_strip.py); ``carried``:
    the proposal strip of a drawn box; ``readonly``: a viewer's editor, which offers no action;
    ``on_action`` runs (a Streamlit callback) with each action."""
    payload = {
        "styles": {str(k): {"width": v["width"], "dash": v["dash"]} for k, v in BOX_STYLES.items()},
        "frame_id": frame.frame_id,
        "width": frame.width,
        "height": frame.height,
        "image": image,
        "preview": preview,
        "missing": missing,
        "prefetch": prefetch,
        "ahead": ahead,
        "nav": nav,
        "more": more,
        "more_soon": more_soon,
        "crops": crops,
        "view_width": view_width,
        "classes": classes,
        "class_colours": [colours.get(c, "#28dc50") for c in classes],
        "class_inks": [_ink(colours.get(c, "#28dc50")) for c in classes],
        "current_class": current_class,
        "show_raw": show_raw,
        "reviewed": frame.status == "reviewed",
        "painted": painted,
        "ack": ack,
        "focus": focus,
        "message": message,
        "caption": READONLY_CAPTION if readonly else CAPTION,
        "readonly": readonly,
        "tracks": tracks or {},
        "carried": carried,
        "keymap": keymap_html(readonly),
        "boxes": [_box(d, n, colours, d.det_id in flagged) for n, d in enumerate(boxes, start=1)]
        + [{"id": d.det_id, "box": list(d.box), "label": d.class_name, "score": float(d.score), "n": 0,
            "kind": "raw"} for d in raw],
    }
    _editor(data=payload, key=key, on_action_change=on_action)
