"""The box editor: a canvas over the frame where the operator selects, relabels (keys 1-9), moves,
resizes, draws and deletes boxes, and zooms (wheel) and pans (shift-drag) on large frames.

A Streamlit components v2 element with inline JS, so nothing is built or downloaded. The frame is
sent scaled (at most EDITOR_MAX_SIDE px); boxes travel in original pixel coordinates both ways, and
every edit comes back to Python as one action, which the page turns into a harvest.review call.
"""

from __future__ import annotations

import base64
import io

import streamlit as st

from harvest.media import open_upright
from harvest.types import Detection, Frame, provenance
from harvest.viz import BOX_STYLES

EDITOR_MAX_SIDE = 2048

JS = r"""
export default function (component) {
  const { data, setTriggerValue, parentElement } = component;
  let root = parentElement.querySelector(".hv-root");
  if (!root) {
    root = document.createElement("div");
    root.className = "hv-root";
    parentElement.appendChild(root);
  }
  // the canvas survives reruns (it keeps the keyboard focus); handlers are replaced, not added
  let canvas = root.querySelector("canvas.hv-canvas");
  let info = root.querySelector(".hv-info");
  if (!canvas) {
    canvas = document.createElement("canvas");
    canvas.className = "hv-canvas";
    canvas.tabIndex = 0;
    canvas.setAttribute("data-testid", "hv-editor");
    info = document.createElement("div");
    info.className = "hv-info";
    root.append(canvas, info);
  }
  // draw at the size it is shown, so labels stay crisp whatever the frame's size
  const W = Math.round(root.clientWidth || parentElement.host?.clientWidth || data.view_width) || data.view_width;
  const H = Math.round((W * data.height) / data.width);
  if (canvas.width !== W) canvas.width = W;
  if (canvas.height !== H) canvas.height = H;

  const memo = (window.__harvestView = window.__harvestView || {});
  const view = memo[data.frame_id] || { zoom: 1, ox: 0, oy: 0, showRaw: data.show_raw, cls: data.current_class };
  memo[data.frame_id] = view;
  const base = W / data.width;
  const sc = () => base * view.zoom;
  const toImg = (cx, cy) => [cx / sc() + view.ox, cy / sc() + view.oy];
  const toCan = (x, y) => [(x - view.ox) * sc(), (y - view.oy) * sc()];
  const boxes = data.boxes.map((b) => ({ ...b, box: b.box.slice() }));
  let selected = boxes.find((b) => b.id === data.selected) ? data.selected : null;
  let hovered = null;
  let drag = null;
  const img = new Image();
  img.onload = draw;
  img.src = data.image;

  function send(type, payload) {
    setTriggerValue("action", { type, ...payload, frame_id: data.frame_id, nonce: Date.now() + Math.random() });
  }

  function clampView() {
    const vw = data.width / view.zoom, vh = data.height / view.zoom;
    view.ox = Math.min(Math.max(view.ox, 0), Math.max(0, data.width - vw));
    view.oy = Math.min(Math.max(view.oy, 0), Math.max(0, data.height - vh));
  }

  function draw() {
    const ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, W, H);
    ctx.drawImage(img, view.ox * (img.width / data.width), view.oy * (img.height / data.height),
      (data.width / view.zoom) * (img.width / data.width), (data.height / view.zoom) * (img.height / data.height),
      0, 0, W, H);
    ctx.font = "12px sans-serif";
    for (const b of boxes) {
      if (b.kind === "raw" && !view.showRaw) continue;
      const [x1, y1] = toCan(b.box[0], b.box[1]);
      const [x2, y2] = toCan(b.box[2], b.box[3]);
      const isSel = b.id === selected;
      // class colour; the line says who stands behind the box (solid: a person, dashed: the model only)
      const st = b.kind === "raw" ? { width: 1, dash: [2, 2] } : data.styles[b.prov] || data.styles.prediction;
      ctx.setLineDash(st.dash);
      ctx.lineWidth = isSel ? st.width + 1 : st.width;
      ctx.strokeStyle = b.kind === "raw" ? "#e62828" : b.colour;
      ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
      ctx.setLineDash([]);
      if (b.kind !== "raw") {
        // the full label only for the selected or hovered box; a small numbered tag otherwise, so
        // labels of neighbouring boxes never pile up on a dense frame (the number is the list's)
        const full = isSel || b.id === hovered;
        const mark = b.prov === "prediction" ? " " + b.score.toFixed(2) : b.prov === "confirmed" ? " \u2713" : "";
        const label = full ? `${b.n}. ${b.label}${mark}` : String(b.n);
        ctx.font = full ? "12px sans-serif" : "10px sans-serif";
        const th = full ? 15 : 12;
        const tw = ctx.measureText(label).width + 6;
        ctx.fillStyle = isSel ? "#ffd400" : b.colour;
        ctx.fillRect(x1, Math.max(0, y1 - th), tw, th);
        ctx.fillStyle = isSel ? "#000" : b.ink;
        ctx.fillText(label, x1 + 3, Math.max(th - 3, y1 - 3));
      }
      if (isSel) {
        ctx.fillStyle = "#ffd400";
        for (const [hx, hy] of [[x1, y1], [x2, y1], [x1, y2], [x2, y2]]) ctx.fillRect(hx - 4, hy - 4, 8, 8);
      }
    }
    if (drag && drag.mode === "draw" && drag.box) {
      const [x1, y1] = toCan(drag.box[0], drag.box[1]);
      const [x2, y2] = toCan(drag.box[2], drag.box[3]);
      ctx.setLineDash([5, 3]);
      ctx.strokeStyle = "#ffd400";
      ctx.lineWidth = 2;
      ctx.strokeRect(x1, y1, x2 - x1, y2 - y1);
      ctx.setLineDash([]);
    }
    const sel = boxes.find((b) => b.id === selected);
    info.textContent = `zoom ${view.zoom.toFixed(1)}x · new boxes: ${data.classes[view.cls]} · ` +
      (sel ? `selected: ${sel.label} (keys 1-${Math.min(9, data.classes.length)} relabel, Del deletes)` :
        "click a box to select it, drag on empty water to draw one") +
      ` · wheel zooms, shift-drag pans, R toggles raw (${view.showRaw ? "on" : "off"}), 0 resets`;
  }

  function hit(cx, cy) {
    const sel = boxes.find((b) => b.id === selected);
    if (sel) {
      const [x1, y1] = toCan(sel.box[0], sel.box[1]);
      const [x2, y2] = toCan(sel.box[2], sel.box[3]);
      const corners = { tl: [x1, y1], tr: [x2, y1], bl: [x1, y2], br: [x2, y2] };
      for (const [name, [hx, hy]] of Object.entries(corners)) {
        if (Math.abs(cx - hx) <= 7 && Math.abs(cy - hy) <= 7) return { box: sel, handle: name };
      }
    }
    const [x, y] = toImg(cx, cy);
    const inside = boxes.filter((b) => b.kind !== "raw" && x >= b.box[0] && x <= b.box[2] && y >= b.box[1] && y <= b.box[3]);
    inside.sort((a, b) => (a.box[2] - a.box[0]) * (a.box[3] - a.box[1]) - (b.box[2] - b.box[0]) * (b.box[3] - b.box[1]));
    return inside.length ? { box: inside[0], handle: null } : null;
  }

  function pos(ev) {
    const r = canvas.getBoundingClientRect();
    return [((ev.clientX - r.left) * W) / r.width, ((ev.clientY - r.top) * H) / r.height];
  }

  canvas.onmousedown = (ev) => {
    canvas.focus();
    const [cx, cy] = pos(ev);
    const start = toImg(cx, cy);
    if (ev.shiftKey || ev.button === 1) {
      drag = { mode: "pan", cx, cy, ox: view.ox, oy: view.oy };
      window.addEventListener("mouseup", onUp, { once: true });
      return;
    }
    const h = hit(cx, cy);
    if (h) {
      selected = h.box.id;
      drag = { mode: h.handle ? "resize" : "move", handle: h.handle, start, orig: h.box.box.slice(), target: h.box, moved: false };
    } else {
      selected = null;
      drag = { mode: "draw", start, box: null };
    }
    window.addEventListener("mouseup", onUp, { once: true });
    draw();
  };

  canvas.onmousemove = (ev) => {
    if (!drag) {
      const h = hit(...pos(ev));
      const id = h ? h.box.id : null;
      if (id !== hovered) { hovered = id; draw(); }
      return;
    }
    const [cx, cy] = pos(ev);
    const [x, y] = toImg(cx, cy);
    if (drag.mode === "pan") {
      view.ox = drag.ox - (cx - drag.cx) / sc();
      view.oy = drag.oy - (cy - drag.cy) / sc();
      clampView();
    } else if (drag.mode === "draw") {
      drag.box = [Math.min(drag.start[0], x), Math.min(drag.start[1], y), Math.max(drag.start[0], x), Math.max(drag.start[1], y)];
    } else {
      const [dx, dy] = [x - drag.start[0], y - drag.start[1]];
      const o = drag.orig, b = drag.target.box;
      if (drag.mode === "move") {
        b[0] = o[0] + dx; b[1] = o[1] + dy; b[2] = o[2] + dx; b[3] = o[3] + dy;
      } else {
        if (drag.handle.includes("l")) b[0] = o[0] + dx;
        if (drag.handle.includes("r")) b[2] = o[2] + dx;
        if (drag.handle.includes("t")) b[1] = o[1] + dy;
        if (drag.handle.includes("b")) b[3] = o[3] + dy;
      }
      drag.moved = Math.abs(dx) + Math.abs(dy) > 1 / sc();
    }
    draw();
  };

  function onUp() {
    if (!drag) return;
    const d = drag;
    drag = null;
    if (d.mode === "draw" && d.box && (d.box[2] - d.box[0]) * sc() >= 4 && (d.box[3] - d.box[1]) * sc() >= 4) {
      send("add", { box: d.box, class_id: view.cls });
    } else if ((d.mode === "move" || d.mode === "resize") && d.moved) {
      const b = d.target.box;
      send("move", { det_id: d.target.id, box: [Math.min(b[0], b[2]), Math.min(b[1], b[3]), Math.max(b[0], b[2]), Math.max(b[1], b[3])] });
    } else if (d.mode === "move" || d.mode === "resize") {
      send("select", { det_id: selected });
    }
    draw();
  }

  canvas.onwheel = (ev) => {
    ev.preventDefault();
    const [cx, cy] = pos(ev);
    const [x, y] = toImg(cx, cy);
    view.zoom = Math.min(16, Math.max(1, view.zoom * (ev.deltaY < 0 ? 1.25 : 0.8)));
    view.ox = x - cx / sc();
    view.oy = y - cy / sc();
    clampView();
    draw();
  };

  canvas.onkeydown = (ev) => {
    const k = ev.key;
    if (/^[1-9]$/.test(k) && Number(k) <= data.classes.length) {
      const cls = Number(k) - 1;
      if (selected) send("relabel", { det_id: selected, class_id: cls });
      else { view.cls = cls; draw(); }
      ev.preventDefault();
    } else if ((k === "Delete" || k === "Backspace") && selected) {
      send("delete", { det_id: selected });
      ev.preventDefault();
    } else if (k === "r" || k === "R") {
      view.showRaw = !view.showRaw; draw();
    } else if (k === "0") {
      view.zoom = 1; view.ox = 0; view.oy = 0; draw();
    } else if (k === "Escape") {
      selected = null; draw();
    }
  };
  draw();
}
"""

CSS = """
.hv-canvas { width: 100%; height: auto; border-radius: 4px; cursor: crosshair; outline: none; }
.hv-canvas:focus { box-shadow: 0 0 0 2px var(--st-primary-color); }
.hv-info { font-size: 0.8rem; opacity: 0.8; margin-top: 0.25rem; }
"""

_editor = st.components.v2.component("harvest.box_editor", js=JS, css=CSS)


@st.cache_data(max_entries=64, show_spinner=False)
def frame_data_url(path: str, max_side: int = EDITOR_MAX_SIDE) -> str:
    """The frame as a JPEG data URL, scaled to ``max_side`` (cached: reruns do not re-encode it)."""
    im = open_upright(path)  # the boxes are in upright pixels: a rotated original must not lie sideways
    im.thumbnail((max_side, max_side))
    buf = io.BytesIO()
    im.save(buf, format="JPEG", quality=88)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _ink(hex_colour: str) -> str:
    """Black or white text, whichever reads on the class colour."""
    r, g, b = (int(hex_colour.lstrip("#")[k : k + 2], 16) for k in (0, 2, 4))
    return "#000" if 0.299 * r + 0.587 * g + 0.114 * b > 140 else "#fff"


def box_editor(*, frame: Frame, image_path: str, boxes: list[Detection], raw: list[Detection], classes: list[str],
               colours: dict[str, str], current_class: int, show_raw: bool, selected: str | None, key: str,
               view_width: int = 1100):
    """Mount the editor; returns the action the operator just took (a dict) or None."""
    payload = {
        "styles": {str(k): {"width": v["width"], "dash": v["dash"]} for k, v in BOX_STYLES.items()},
        "frame_id": frame.frame_id,
        "width": frame.width,
        "height": frame.height,
        "image": frame_data_url(image_path),
        "view_width": view_width,
        "classes": classes,
        "current_class": current_class,
        "show_raw": show_raw,
        "selected": selected,
        "boxes": [
            {"id": d.det_id, "box": list(d.box), "label": d.class_name, "score": float(d.score),
             "kind": d.kind, "prov": str(provenance(d)), "colour": colours.get(d.class_name, "#28dc50"),
             "ink": _ink(colours.get(d.class_name, "#28dc50")), "n": n}
            for n, d in enumerate(boxes, start=1)
        ] + [{"id": d.det_id, "box": list(d.box), "label": d.class_name, "score": float(d.score), "n": 0,
              "kind": "raw"} for d in raw],
    }
    result = _editor(data=payload, key=key, on_action_change=lambda: None)
    return getattr(result, "action", None)
