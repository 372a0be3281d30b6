"""The box editor: a canvas over the frame where the operator selects, relabels (keys 1-9), moves,
resizes, draws and deletes boxes, zooms (wheel, F to the selected box) and pans (shift-drag), and
reviews from the keyboard (Enter accepts and goes on, arrows move through the frames, U undoes); beside
it the box list, each box's crop magnified, its row lit while the box is selected.

A Streamlit components v2 element with inline JS, so nothing is built or downloaded. It keeps one key
(the canvas, and with it the keyboard focus, survive every rerun) and the browser keeps each frame and
crop it was sent for the session, so the page sends the next frames ahead of time and a rerun after
an action carries only boxes. Boxes travel in original pixel coordinates both ways, and every edit
comes back to Python as one action, which the page turns into a harvest.review call; the change is
painted when the page has committed it and sends the new state (until then the canvas says "saving").
"""

from __future__ import annotations

import html

import streamlit as st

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
    ("Esc", "unselect, and leave the editor (the keys stop)"),
    ("?", "show or hide this map"),
]
CAPTION = ("Keys: Enter accept & next \u00b7 \u2190 \u2192 frames \u00b7 U undo \u00b7 Tab box \u00b7 1-9 class "
           "\u00b7 Del delete \u00b7 F zoom \u00b7 ? all keys")

JS = r"""
export default function (component) {
  const { data, setTriggerValue, parentElement } = component;
  let root = parentElement.querySelector(".hv-root");
  if (!root) {
    root = document.createElement("div");
    root.className = "hv-root";
    root.innerHTML = `<div class="hv-main"><div class="hv-stage"><canvas class="hv-canvas" tabindex="0"
      data-testid="hv-editor"></canvas><div class="hv-keys" hidden></div><div class="hv-busy" hidden>saving…</div></div>
      <div class="hv-info"></div><div class="hv-caption"></div><div class="hv-message" hidden></div></div>
      <div class="hv-list" data-testid="hv-list"><div class="hv-head"></div><div class="hv-rows"></div></div>`;
    parentElement.appendChild(root);
  }
  // the canvas survives reruns (it keeps the keyboard focus); handlers are replaced, not added
  const canvas = root.querySelector("canvas.hv-canvas");
  const info = root.querySelector(".hv-info");
  const keys = root.querySelector(".hv-keys");
  const busy = root.querySelector(".hv-busy");
  const stage = root.querySelector(".hv-stage");
  const rows = root.querySelector(".hv-rows");
  const message = root.querySelector(".hv-message");
  root.querySelector(".hv-caption").textContent = data.caption;
  keys.innerHTML = data.keymap;
  root.querySelector(".hv-head").textContent = `${data.boxes.filter((b) => b.kind !== "raw").length} boxes` +
    (data.reviewed ? " · this frame is reviewed" : "");
  message.hidden = !data.message;
  message.textContent = data.message || "";

  // media the browser keeps for the whole session: frames (sent ahead of time) and crops
  const cache = (window.__harvestMedia = window.__harvestMedia || { frames: {}, crops: {} });
  const remember = (fid, url) => {
    if (cache.frames[fid]) return;
    const im = new Image();
    im.src = url;
    if (im.decode) im.decode().catch(() => {});
    cache.frames[fid] = im;
  };
  for (const [fid, url] of Object.entries(data.prefetch || {})) remember(fid, url);
  if (data.image) remember(data.frame_id, data.image);
  Object.assign(cache.crops, data.crops || {});

  const W = Math.round(stage.clientWidth || data.view_width) || data.view_width;
  const H = Math.round((W * data.height) / data.width);
  if (canvas.width !== W) canvas.width = W;
  if (canvas.height !== H) canvas.height = H;
  rows.parentElement.style.maxHeight = Math.max(H, 300) + "px";

  const memo = (window.__harvestView = window.__harvestView || {});
  const view = memo[data.frame_id] || { zoom: 1, ox: 0, oy: 0, showRaw: data.show_raw, cls: data.current_class, selected: null };
  memo[data.frame_id] = view;
  view.cls = data.current_class;
  const base = W / data.width;
  const sc = () => base * view.zoom;
  const toImg = (cx, cy) => [cx / sc() + view.ox, cy / sc() + view.oy];
  const toCan = (x, y) => [(x - view.ox) * sc(), (y - view.oy) * sc()];
  const boxes = data.boxes.map((b) => ({ ...b, box: b.box.slice() }));
  const editable = boxes.filter((b) => b.kind !== "raw");
  if (!editable.find((b) => b.id === view.selected)) view.selected = null;
  let hovered = null;
  let drag = null;
  const img = cache.frames[data.frame_id];
  let asked = root.__asked || (root.__asked = {});
  if (img && !img.complete) img.addEventListener("load", () => draw(), { once: true });
  if (!img && !data.missing && !asked[data.frame_id]) {  // sent, but lost on the way: ask again
    asked[data.frame_id] = true;
    setTimeout(() => send("need_media", {}), 0);
  }
  const pending = (root.__pending = root.__pending || { nonce: null });
  if (data.ack && data.ack === pending.nonce) pending.nonce = null;
  busy.hidden = !pending.nonce;

  function send(type, payload) {
    const nonce = Date.now() + Math.random();
    if (type !== "need_media" && type !== "select") { pending.nonce = nonce; busy.hidden = false; }
    setTriggerValue("action", { type, ...payload, frame_id: data.frame_id, nonce });
  }

  function clampView() {
    const vw = data.width / view.zoom, vh = data.height / view.zoom;
    view.ox = Math.min(Math.max(view.ox, 0), Math.max(0, data.width - vw));
    view.oy = Math.min(Math.max(view.oy, 0), Math.max(0, data.height - vh));
  }

  function draw() {
    const ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, W, H);
    if (img && img.complete && img.naturalWidth) {
      ctx.drawImage(img, view.ox * (img.width / data.width), view.oy * (img.height / data.height),
        (data.width / view.zoom) * (img.width / data.width), (data.height / view.zoom) * (img.height / data.height),
        0, 0, W, H);
    } else {
      ctx.fillStyle = "#3a3f47"; ctx.fillRect(0, 0, W, H);
      ctx.fillStyle = "#ddd"; ctx.font = "14px sans-serif";
      ctx.fillText(data.missing || "loading the frame…", 12, 24);
    }
    ctx.font = "12px sans-serif";
    for (const b of boxes) {
      if (b.kind === "raw" && !view.showRaw) continue;
      const [x1, y1] = toCan(b.box[0], b.box[1]);
      const [x2, y2] = toCan(b.box[2], b.box[3]);
      const isSel = b.id === view.selected;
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
    const sel = boxes.find((b) => b.id === view.selected);
    info.textContent = `zoom ${view.zoom.toFixed(1)}x · new boxes: ${data.classes[view.cls]} · ` +
      (sel ? `selected: ${sel.n}. ${sel.label}` : "click a box or press Tab to select one, drag on empty water to draw one") +
      ` · raw ${view.showRaw ? "on" : "off"}`;
    for (const row of rows.children) row.classList.toggle("hv-selected", row.dataset.id === view.selected);
    canvas.dataset.frame = data.frame_id;  // what is painted (the bench and the tests read it)
    canvas.dataset.painted = String(data.painted);
    canvas.dataset.image = img && img.complete && img.naturalWidth ? "1" : "0";
  }

  function select(id) {
    view.selected = id;
    draw();
  }

  // the box list: each box's crop beside its class, provenance and score; a click selects it
  const listKey = data.frame_id + "|" + data.painted;
  if (rows.dataset.key !== listKey) {
    rows.dataset.key = listKey;
    rows.replaceChildren(...editable.map((b) => {
      const row = document.createElement("div");
      row.className = "hv-row";
      row.dataset.id = b.id;
      const url = cache.crops[b.crop];
      const pic = document.createElement(url ? "img" : "div");
      pic.className = url ? "hv-crop" : "hv-crop hv-nocrop";
      if (url) { pic.src = url; pic.alt = `crop of box ${b.n}`; } else pic.textContent = "no image";
      const text = document.createElement("div");
      text.className = "hv-text";
      text.title = b.help;
      const name = document.createElement("b");
      name.textContent = `${b.n}. ${b.label}`;
      const score = b.prov === "prediction" ? ` ${b.score.toFixed(2)}` : "";
      text.append(name, `${score} · ${b.prov}${b.flag ? " \u26a0" : ""}`);
      row.append(pic, text);
      row.onmousedown = (ev) => { ev.preventDefault(); canvas.focus({ preventScroll: true }); select(b.id); };
      return row;
    }));
  }

  function hit(cx, cy) {
    const sel = boxes.find((b) => b.id === view.selected);
    if (sel) {
      const [x1, y1] = toCan(sel.box[0], sel.box[1]);
      const [x2, y2] = toCan(sel.box[2], sel.box[3]);
      const corners = { tl: [x1, y1], tr: [x2, y1], bl: [x1, y2], br: [x2, y2] };
      for (const [name, [hx, hy]] of Object.entries(corners)) {
        if (Math.abs(cx - hx) <= 7 && Math.abs(cy - hy) <= 7) return { box: sel, handle: name };
      }
    }
    const [x, y] = toImg(cx, cy);
    const inside = editable.filter((b) => x >= b.box[0] && x <= b.box[2] && y >= b.box[1] && y <= b.box[3]);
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
      view.selected = h.box.id;
      drag = { mode: h.handle ? "resize" : "move", handle: h.handle, start, orig: h.box.box.slice(), target: h.box, moved: false };
    } else {
      view.selected = null;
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

  function zoomTo(b) {
    const bw = Math.max(4, b.box[2] - b.box[0]), bh = Math.max(4, b.box[3] - b.box[1]);
    view.zoom = Math.min(16, Math.max(1, Math.min(data.width / (bw * 4), data.height / (bh * 4))));
    view.ox = (b.box[0] + b.box[2]) / 2 - data.width / view.zoom / 2;
    view.oy = (b.box[1] + b.box[3]) / 2 - data.height / view.zoom / 2;
    clampView();
  }

  // keys work while the review area has focus, never in a text field; each key handled is stopped
  // here, so Streamlit's own shortcuts (R reruns the page) never see it
  root.onkeydown = (ev) => {
    const t = ev.target;
    if (t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA" || t.isContentEditable)) return;
    const k = ev.key;
    const ctrl = ev.ctrlKey || ev.metaKey;
    const at = editable.findIndex((b) => b.id === view.selected);
    let handled = true;
    if (ctrl && (k === "z" || k === "Z")) send("undo", {});
    else if (ctrl || ev.altKey) handled = false;
    else if (/^[1-9]$/.test(k) && Number(k) <= data.classes.length) {
      const cls = Number(k) - 1;
      if (view.selected) send("relabel", { det_id: view.selected, class_id: cls });
      else { view.cls = cls; draw(); }
    } else if ((k === "Delete" || k === "Backspace") && view.selected) {
      const next = editable[at + 1] || editable[at - 1];
      send("delete", { det_id: view.selected });
      view.selected = next ? next.id : null;  // the next box, once the delete is committed
    } else if (k === "Enter" || k === " ") send("accept", {});
    else if (k === "ArrowRight" || k === "n" || k === "N") send("next", {});
    else if (k === "ArrowLeft" || k === "p" || k === "P") send("prev", {});
    else if (k === "u" || k === "U") send("undo", {});
    else if (k === "Tab") {
      if (editable.length) {
        const n = editable.length;
        select(editable[at < 0 ? (ev.shiftKey ? n - 1 : 0) : (at + (ev.shiftKey ? n - 1 : 1)) % n].id);
      }
    } else if ((k === "f" || k === "F") && view.selected) { zoomTo(editable[at]); draw(); }
    else if (k === "r" || k === "R") { view.showRaw = !view.showRaw; draw(); }
    else if (k === "0") { view.zoom = 1; view.ox = 0; view.oy = 0; draw(); }
    else if (k === "?") keys.hidden = !keys.hidden;
    else if (k === "Escape") {
      if (!keys.hidden) keys.hidden = true;
      else { view.selected = null; draw(); canvas.blur(); }  // release the focus: Tab is no trap
    } else handled = false;
    if (handled) { ev.preventDefault(); ev.stopPropagation(); }
  };
  root.onkeyup = root.onkeypress = (ev) => {
    const t = ev.target;
    if (!(t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA"))) ev.stopPropagation();
  };
  if (data.focus && root.__focus !== data.focus) {  // after each action the canvas has the keys again
    root.__focus = data.focus;
    canvas.focus({ preventScroll: true });
  }
  draw();
}
"""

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
.hv-busy { position: absolute; right: 8px; top: 8px; background: rgba(0, 0, 0, 0.6); color: #fff;
  padding: 2px 8px; border-radius: 4px; font-size: 0.8rem; }
.hv-info, .hv-caption { font-size: 0.8rem; opacity: 0.8; margin-top: 0.25rem; }
.hv-message { color: #b00020; font-size: 0.85rem; margin-top: 0.25rem; }
.hv-list { flex: 3 1 0; min-width: 220px; overflow-y: auto; }
.hv-head { font-weight: 600; font-size: 1.1rem; margin-bottom: 6px; }
.hv-row { display: flex; gap: 8px; align-items: center; padding: 4px; border-radius: 4px; cursor: pointer;
  border: 2px solid transparent; }
.hv-row:hover { background: rgba(128, 128, 128, 0.12); }
.hv-row.hv-selected { border-color: #ffd400; background: rgba(255, 212, 0, 0.18); }
.hv-crop { max-width: 112px; max-height: 112px; min-width: 24px; image-rendering: auto; border-radius: 3px;
  flex: none; }
.hv-nocrop { width: 96px; height: 64px; background: #3a3f47; color: #ccc; font-size: 0.75rem; display: flex;
  align-items: center; justify-content: center; }
.hv-text { font-size: 0.9rem; }
"""

_editor = st.components.v2.component("harvest.box_editor", js=JS, css=CSS)


def _ink(hex_colour: str) -> str:
    """Black or white text, whichever reads on the class colour."""
    r, g, b = (int(hex_colour.lstrip("#")[k : k + 2], 16) for k in (0, 2, 4))
    return "#000" if 0.299 * r + 0.587 * g + 0.114 * b > 140 else "#fff"


def keymap_html() -> str:
    rows = "".join(f"<tr><td><kbd>{html.escape(k)}</kbd></td><td>{html.escape(v)}</td></tr>" for k, v in KEYMAP)
    return f"<b>Keys</b> (while the frame has focus; click it or press Tab to it)<table>{rows}</table>"


def box_editor(*, frame: Frame, image: str | None, missing: str, boxes: list[Detection], raw: list[Detection],
               crops: dict[str, str | None], crop_keys: dict[str, str], prefetch: dict[str, str],
               classes: list[str], colours: dict[str, str], current_class: int, show_raw: bool,
               flagged: set[str], painted: int, ack, focus, message: str, key: str, on_action,
               view_width: int = 1100) -> None:
    """Mount the editor. ``image``/``crops``/``prefetch`` hold only what the browser was not sent yet
    (it keeps what it got); ``on_action`` runs (a Streamlit callback) with each action the operator takes."""
    payload = {
        "styles": {str(k): {"width": v["width"], "dash": v["dash"]} for k, v in BOX_STYLES.items()},
        "frame_id": frame.frame_id,
        "width": frame.width,
        "height": frame.height,
        "image": image,
        "missing": missing,
        "prefetch": prefetch,
        "crops": crops,
        "view_width": view_width,
        "classes": classes,
        "current_class": current_class,
        "show_raw": show_raw,
        "reviewed": frame.status == "reviewed",
        "painted": painted,
        "ack": ack,
        "focus": focus,
        "message": message,
        "caption": CAPTION,
        "keymap": keymap_html(),
        "boxes": [
            {"id": d.det_id, "box": list(d.box), "label": d.class_name, "score": float(d.score),
             "kind": d.kind, "prov": str(provenance(d)), "colour": colours.get(d.class_name, "#28dc50"),
             "ink": _ink(colours.get(d.class_name, "#28dc50")), "n": n, "crop": crop_keys.get(d.det_id),
             "flag": d.det_id in flagged,
             "help": f"{d.kind} \u00b7 {d.status}" + (
                 f" \u00b7 members: {' / '.join(f'{c} {v:.2f}' for c, v in d.class_scores.items())}"
                 if len(d.class_scores) > 1 else "")}
            for n, d in enumerate(boxes, start=1)
        ] + [{"id": d.det_id, "box": list(d.box), "label": d.class_name, "score": float(d.score), "n": 0,
              "kind": "raw"} for d in raw],
    }
    _editor(data=payload, key=key, on_action_change=on_action)
