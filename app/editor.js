// The box editor's browser half (app/editor.py mounts it; its docstring says what it does and why).
export default function (component) {
  const { data, setTriggerValue, parentElement } = component;
  let root = parentElement.querySelector(".hv-root");
  if (!root) {
    root = document.createElement("div");
    root.className = "hv-root";
    root.innerHTML = `<div class="hv-main"><div class="hv-stage"><canvas class="hv-canvas" tabindex="0"
      data-testid="hv-editor"></canvas><div class="hv-keys" hidden></div><div class="hv-busy" hidden></div></div>
      <div class="hv-info"></div><div class="hv-caption"></div><div class="hv-message" hidden></div>
      <div class="hv-note" data-testid="hv-note" hidden></div><div class="hv-strip" data-testid="hv-strip"></div>
      <div class="hv-strip" data-testid="hv-carry"></div></div>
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
  const note = root.querySelector(".hv-note");
  const strip = root.querySelector('[data-testid="hv-strip"]');
  const carry = root.querySelector('[data-testid="hv-carry"]');
  root.querySelector(".hv-caption").textContent = data.caption;
  keys.innerHTML = data.keymap;
  root.__setTrigger = setTriggerValue;
  root.__data = data;  // the latest state the server sent: what the store holds

  // media and boxes the browser keeps for the whole session: frames (sent ahead of time), crops, and
  // each frame's boxes as last sent (this one's, the next frames', the ones each key goes to)
  const cache = (window.__harvestMedia = window.__harvestMedia || { frames: {}, crops: {}, metas: {} });
  cache.metas = cache.metas || {};
  const remember = (fid, url, preview) => {
    const old = cache.frames[fid];
    if (old && (preview || !old.__preview)) return;
    const im = new Image();
    im.__preview = !!preview;
    im.src = url;
    if (!old) {
      cache.frames[fid] = im;
      if (im.decode) im.decode().catch(() => {});
      return;
    }
    // a whole picture replaces the preview once it is decoded, without a blank canvas meanwhile
    const swap = () => { cache.frames[fid] = im; if (root.__shown === fid && root.__draw) root.__draw(); };
    if (im.decode) im.decode().then(swap, swap); else im.onload = swap;
  };
  if (data.image) remember(data.frame_id, data.image, data.preview);  // first: decoded before the next ones
  for (const [fid, url] of Object.entries(data.prefetch || {})) remember(fid, url, false);
  Object.assign(cache.crops, data.crops || {});
  const here = { frame_id: data.frame_id, width: data.width, height: data.height, boxes: data.boxes,
                 reviewed: data.reviewed, missing: data.missing };
  cache.metas[data.frame_id] = here;
  Object.assign(cache.metas, data.ahead || {});
  const usable = (fid) => {
    const im = fid && cache.frames[fid];
    return !!(im && im.complete && im.naturalWidth && cache.metas[fid]);
  };

  // one action at a time goes to the server; what it changes is painted at once, marked "saving",
  // and the mark goes only when the server's answer (the run after the commit) comes back: then the
  // store's state is painted, with its error when the commit was refused
  const st = (root.__st = root.__st || { pending: null, queue: [], asked: {}, more: {}, failed: null });
  st.failed = null;
  if (st.pending && data.ack === st.pending.nonce) { clearTimeout(st.pending.timer); st.pending = null; }
  function send(type, payload, shown, label) {
    const nonce = Date.now() + Math.random();
    const quiet = type === "more" || type === "need_media";
    const now = root.__data;
    if (st.pending) clearTimeout(st.pending.timer);
    st.pending = { nonce, quiet, label, shown: shown || null };
    st.pending.timer = setTimeout(() => {
      if (!st.pending || st.pending.nonce !== nonce) return;
      st.pending = null;
      if (!quiet) st.failed = "no answer from the server: this is the frame as it was last saved";
      render(cache.metas[root.__data.frame_id]);
    }, quiet ? 15000 : 30000);
    root.__setTrigger("action", { type, ...payload, frame_id: now.frame_id, nonce });
  }

  function render(S) {
  root.__shown = S.frame_id;
  const W = Math.round(stage.clientWidth || data.view_width) || data.view_width;
  const H = Math.round((W * S.height) / S.width);
  if (canvas.width !== W) canvas.width = W;
  if (canvas.height !== H) canvas.height = H;
  rows.parentElement.style.maxHeight = Math.max(H, 300) + "px";
  const saving = st.pending && !st.pending.quiet ? st.pending : null;
  busy.hidden = !saving;
  busy.textContent = saving ? saving.label + "\u2026" : "";
  stage.classList.toggle("hv-saving", !!saving);
  const said = st.failed || (saving ? "" : data.message);
  message.hidden = !said;
  message.textContent = said || "";
  root.querySelector(".hv-head").textContent = `${S.boxes.filter((b) => b.kind !== "raw").length} boxes` +
    (S.reviewed ? " · this frame is reviewed" : "");
  const open = S.boxes.filter((b) => b.kind !== "raw");
  const allDone = !S.reviewed && open.length > 0 && open.every((b) => b.prov !== "prediction");
  note.hidden = !allDone || data.readonly;
  note.textContent = allDone ? "Every box here is confirmed (its track reviewed). Only you can say nothing was " +
    "missed: Enter accepts the frame." : "";

  const memo = (window.__harvestView = window.__harvestView || {});
  const view = memo[S.frame_id] || { zoom: 1, ox: 0, oy: 0, showRaw: data.show_raw, cls: data.current_class, selected: null };
  memo[S.frame_id] = view;
  view.cls = data.current_class;
  const base = W / S.width;
  const sc = () => base * view.zoom;
  const toImg = (cx, cy) => [cx / sc() + view.ox, cy / sc() + view.oy];
  const toCan = (x, y) => [(x - view.ox) * sc(), (y - view.oy) * sc()];
  const boxes = S.boxes.map((b) => ({ ...b, box: b.box.slice() }));
  const editable = boxes.filter((b) => b.kind !== "raw");
  if (!editable.find((b) => b.id === view.selected)) view.selected = null;
  let hovered = null;
  // a drag in progress survives a rerun of the page (one may come while a box is being drawn: a
  // picture or crops sent later), so the box drawn is the one the mouse made, never cut short
  const ds = (root.__dragState = root.__dragState || { drag: null, frame: null });
  if (ds.frame !== S.frame_id) ds.drag = null;
  ds.frame = S.frame_id;
  const img = cache.frames[S.frame_id];
  if (img && !img.complete) img.addEventListener("load", () => { if (root.__shown === S.frame_id) draw(); }, { once: true });
  if (!img && !S.missing && S.frame_id === data.frame_id && !st.asked[S.frame_id] && !st.pending) {
    st.asked[S.frame_id] = true;  // sent, but lost on the way: ask again
    setTimeout(() => { if (!st.pending) send("need_media", {}, null, ""); }, 0);
  }

  // what a key changes, painted now; null: nothing to paint before the answer (the mark only)
  function optimistic(type, payload, next, label) {
    send(type, payload, next, label);
    render(next || S);
  }
  const restyled = (cls) => ({ label: data.classes[cls], colour: data.class_colours[cls], ink: data.class_inks[cls] });

  function clampView() {
    const vw = S.width / view.zoom, vh = S.height / view.zoom;
    view.ox = Math.min(Math.max(view.ox, 0), Math.max(0, S.width - vw));
    view.oy = Math.min(Math.max(view.oy, 0), Math.max(0, S.height - vh));
  }

  function draw() {
    const ctx = canvas.getContext("2d");
    const im = cache.frames[S.frame_id];
    ctx.clearRect(0, 0, W, H);
    if (im && im.complete && im.naturalWidth) {
      ctx.drawImage(im, view.ox * (im.width / S.width), view.oy * (im.height / S.height),
        (S.width / view.zoom) * (im.width / S.width), (S.height / view.zoom) * (im.height / S.height),
        0, 0, W, H);
    } else {
      ctx.fillStyle = "#3a3f47"; ctx.fillRect(0, 0, W, H);
      ctx.fillStyle = "#ddd"; ctx.font = "14px sans-serif";
      ctx.fillText(S.missing || "loading the frame…", 12, 24);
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
    if (ds.drag && ds.drag.mode === "draw" && ds.drag.box) {
      const [x1, y1] = toCan(ds.drag.box[0], ds.drag.box[1]);
      const [x2, y2] = toCan(ds.drag.box[2], ds.drag.box[3]);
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
    drawStrips(sel);
    canvas.dataset.frame = S.frame_id;  // what is painted (the bench and the tests read it)
    canvas.dataset.painted = String(data.painted);  // the server's runs: one more after each commit
    canvas.dataset.state = saving ? "saving" : "saved";  // saving: painted, not committed yet
    canvas.dataset.image = im && im.complete && im.naturalWidth ? (im.__preview ? "preview" : "1") : "0";
  }
  root.__draw = draw;

  // the selected box's track: one crop per frame, in frame order, with its frame number and score;
  // a track key acts only when every crop of the strip is painted (a person saw each box it touches)
  const cell = (url, caption, cls) => {
    const c = document.createElement("div");
    c.className = "hv-cell" + (cls ? " " + cls : "");
    const pic = document.createElement(url ? "img" : "div");
    if (url) { pic.src = url; pic.alt = caption; } else { pic.className = "hv-nocrop"; pic.textContent = "\u2026"; }
    const t = document.createElement("div");
    t.textContent = caption;
    c.append(pic, t);
    return c;
  };
  function trackOf(b) { return b && b.track ? (data.tracks || {})[b.track] : null; }
  function stripReady(t) { return !!t && t.boxes.every((x) => !!cache.crops[x.crop]); }
  function drawStrips(sel) {
    const t = trackOf(sel);
    const key = (t ? t.id + "|" + t.boxes.map((x) => x.id + x.prov + x.label + !!cache.crops[x.crop]).join(",") : "none") +
      "|" + data.painted;
    if (strip.dataset.key !== key) {
      strip.dataset.key = key;
      strip.dataset.track = t ? t.id : "";
      strip.dataset.ready = stripReady(t) ? "1" : "0";
      if (!t) strip.replaceChildren(Object.assign(document.createElement("div"), { className: "hv-strip-head",
        textContent: sel ? "this box is in no track yet" : "select a box to see its track across the frames" }));
      else {
        const head = document.createElement("div");
        head.className = "hv-strip-head";
        head.textContent = `track of box ${sel.n}: ${t.label} in ${t.frames} frames, ${t.pending} unconfirmed` +
          (data.readonly ? "" : " · C confirm all · Shift+1-9 relabel all · X delete all · S split here");
        const cells = document.createElement("div");
        cells.className = "hv-strip-rows";
        for (const x of t.boxes) {
          cells.append(cell(cache.crops[x.crop], `#${x.n} ${x.prov === "prediction" ? x.score.toFixed(2) : x.prov}`,
            x.here ? "hv-here" : ""));
        }
        strip.replaceChildren(head, cells);
      }
    }
    const c = data.carried;
    const ckey = c ? JSON.stringify([c.for, c.ready, (c.boxes || []).length, [...(view.dropped || [])],
      (c.boxes || []).map((x) => !!cache.crops[x.crop])]) : "none";
    if (carry.dataset.key === ckey) return;
    carry.dataset.key = ckey;
    if (!c) { carry.replaceChildren(); return; }
    const head = document.createElement("div");
    head.className = "hv-strip-head";
    head.textContent = !c.ready ? "following the box you drew to the next and previous frames\u2026" :
      c.error ? `cannot carry the box: ${c.error}` : c.boxes.length ? `proposals of your ${c.label} on ` +
      `${c.boxes.length} frames (none is a label until you confirm): Y confirms those shown, a click removes one, ` +
      "Esc drops them all" : "no neighbouring frame holds it where the model has not boxed it already";
    const cells = document.createElement("div");
    cells.className = "hv-strip-rows";
    view.dropped = view.dropped || new Set();
    for (const x of c.boxes || []) {
      const el = cell(cache.crops[x.crop], `${x.offset > 0 ? "+" : ""}${x.offset} · ${x.match.toFixed(2)}`,
        "hv-proposal" + (view.dropped.has(x.k) ? " hv-dropped" : ""));
      el.dataset.k = String(x.k);
      el.onmousedown = (ev) => {
        ev.preventDefault();
        if (view.dropped.has(x.k)) view.dropped.delete(x.k); else view.dropped.add(x.k);
        canvas.focus({ preventScroll: true });
        draw();
      };
      cells.append(el);
    }
    carry.dataset.ready = c.ready ? "1" : "0";
    carry.replaceChildren(head, cells);
  }

  function select(id) {
    view.selected = id;
    draw();
  }

  // the box list: each box's crop beside its class, provenance and score; a click selects it
  const listKey = S.frame_id + "|" + data.painted + "|" + (saving ? saving.nonce : "");
  if (rows.dataset.key !== listKey) {
    rows.dataset.key = listKey;
    rows.replaceChildren(...editable.map((b) => {
      const row = document.createElement("div");
      row.className = "hv-row";
      row.dataset.id = b.id;
      const url = cache.crops[b.crop];
      const pic = document.createElement(url ? "img" : "div");
      pic.className = url ? "hv-crop" : "hv-crop hv-nocrop";
      if (url) { pic.src = url; pic.alt = `crop of box ${b.n}`; } else pic.textContent = b.crop in cache.crops ? "no image" : "\u2026";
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
      ds.drag = { mode: "pan", cx, cy, ox: view.ox, oy: view.oy };
      window.addEventListener("mouseup", onUp, { once: true });
      return;
    }
    const h = hit(cx, cy);
    if (data.readonly) {  // a viewer selects and looks: nothing is drawn or moved
      view.selected = h ? h.box.id : null;
      ds.drag = null;
      draw();
      return;
    }
    if (h) {
      view.selected = h.box.id;
      ds.drag = { mode: h.handle ? "resize" : "move", handle: h.handle, start, orig: h.box.box.slice(), target: h.box, moved: false };
    } else {
      view.selected = null;
      ds.drag = { mode: "draw", start, box: null };
    }
    window.addEventListener("mouseup", onUp, { once: true });
    draw();
  };

  canvas.onmousemove = (ev) => {
    if (!ds.drag) {
      const h = hit(...pos(ev));
      const id = h ? h.box.id : null;
      if (id !== hovered) { hovered = id; draw(); }
      return;
    }
    const [cx, cy] = pos(ev);
    const [x, y] = toImg(cx, cy);
    if (ds.drag.mode === "pan") {
      view.ox = ds.drag.ox - (cx - ds.drag.cx) / sc();
      view.oy = ds.drag.oy - (cy - ds.drag.cy) / sc();
      clampView();
    } else if (ds.drag.mode === "draw") {
      ds.drag.box = [Math.min(ds.drag.start[0], x), Math.min(ds.drag.start[1], y), Math.max(ds.drag.start[0], x), Math.max(ds.drag.start[1], y)];
    } else {
      const [dx, dy] = [x - ds.drag.start[0], y - ds.drag.start[1]];
      const o = ds.drag.orig, b = ds.drag.target.box;
      if (ds.drag.mode === "move") {
        b[0] = o[0] + dx; b[1] = o[1] + dy; b[2] = o[2] + dx; b[3] = o[3] + dy;
      } else {
        if (ds.drag.handle.includes("l")) b[0] = o[0] + dx;
        if (ds.drag.handle.includes("r")) b[2] = o[2] + dx;
        if (ds.drag.handle.includes("t")) b[1] = o[1] + dy;
        if (ds.drag.handle.includes("b")) b[3] = o[3] + dy;
      }
      ds.drag.moved = Math.abs(dx) + Math.abs(dy) > 1 / sc();
    }
    draw();
  };

  function onUp() {
    if (!ds.drag) return;
    const d = ds.drag;
    ds.drag = null;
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
    view.zoom = Math.min(16, Math.max(1, Math.min(S.width / (bw * 4), S.height / (bh * 4))));
    view.ox = (b.box[0] + b.box[2]) / 2 - S.width / view.zoom / 2;
    view.oy = (b.box[1] + b.box[3]) / 2 - S.height / view.zoom / 2;
    clampView();
  }

  // keys work while the review area has focus, never in a text field; each key handled is stopped
  // here, so Streamlit's own shortcuts (R reruns the page) never see it. A key that needs the server
  // while an action is being saved waits for its answer (then it acts on what the store holds)
  root.onkeydown = (ev) => {
    const t = ev.target;
    if (t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA" || t.isContentEditable)) return;
    const k = ev.key;
    const ctrl = ev.ctrlKey || ev.metaKey;
    const at = editable.findIndex((b) => b.id === view.selected);
    const isUndo = !data.readonly && ((ctrl && (k === "z" || k === "Z")) || (!ctrl && !ev.altKey && (k === "u" || k === "U")));
    const code = ev.code || "";
    const trackDigit = ev.shiftKey && /^Digit[1-9]$/.test(code) && Number(code.slice(5)) <= data.classes.length;
    const trackKey = !data.readonly && !ctrl && !ev.altKey && !!view.selected && (trackDigit || ["c", "C", "x", "X", "s", "S"].includes(k) ||
      (ev.shiftKey && (k === "Delete" || k === "Backspace")));
    const carryKey = !data.readonly && !ctrl && !ev.altKey && (["a", "A"].includes(k) && !!view.selected ||
      (["y", "Y"].includes(k) && !!data.carried));
    const editKey = !ctrl && !ev.altKey && ((/^[1-9]$/.test(k) && view.selected) || k === "Delete" || k === "Backspace" ||
      k === "Enter" || k === " ");
    if (data.readonly && (editKey || isUndo || ["c", "C", "x", "X", "s", "S", "a", "A", "y", "Y"].includes(k))) {
      ev.preventDefault(); ev.stopPropagation();  // a viewer's editor offers no action: the key does nothing
      return;
    }
    const serverKey = isUndo || trackKey || carryKey || (!ctrl && !ev.altKey && (
      (/^[1-9]$/.test(k) && Number(k) <= data.classes.length && view.selected) ||
      ((k === "Delete" || k === "Backspace") && view.selected) || k === "Enter" || k === " " ||
      ["ArrowRight", "ArrowLeft", "n", "N", "p", "P"].includes(k)));
    if (serverKey && saving) {
      if (st.queue.length < 8) st.queue.push({ key: k, shiftKey: ev.shiftKey, ctrlKey: ev.ctrlKey, metaKey: ev.metaKey,
                                               altKey: ev.altKey, target: canvas });
      ev.preventDefault(); ev.stopPropagation();
      return;
    }
    const go = (type, fid, label) => optimistic(type, {}, usable(fid) ? cache.metas[fid] : null, label);
    let handled = true;
    const selBox = editable[at];
    const trk = trackKey ? trackOf(selBox) : null;
    if (trackKey && !trk) { st.failed = "this box is in no track yet (tracks are being linked): act on it alone"; render(S); }
    else if (trackKey && !stripReady(trk)) { st.failed = "the track's strip is still loading: look at it, then press the key"; render(S); }
    else if (trackKey) {
      const mine = (b) => b.track === trk.id;
      if (trackDigit) {
        const cls = Number(code.slice(5)) - 1;
        optimistic("relabel_track", { track_id: trk.id, class_id: cls },
          { ...S, boxes: S.boxes.map((b) => (mine(b) ? { ...b, ...restyled(cls), prov: "confirmed" } : b)) },
          `saving: the track (${trk.frames} frames) as ${data.classes[cls]}`);
      } else if (k === "c" || k === "C") {
        optimistic("confirm_track", { track_id: trk.id },
          { ...S, boxes: S.boxes.map((b) => (mine(b) && b.prov === "prediction" ? { ...b, prov: "confirmed" } : b)) },
          `saving: the track (${trk.frames} frames) confirmed`);
      } else if (k === "s" || k === "S") {
        optimistic("split_track", { track_id: trk.id }, null, "saving: the track split at this frame");
      } else {
        view.selected = null;
        optimistic("delete_track", { track_id: trk.id }, { ...S, boxes: S.boxes.filter((b) => !mine(b)) },
          `saving: the track (${trk.frames} frames) deleted`);
      }
    } else if (carryKey && (k === "a" || k === "A")) {
      view.dropped = new Set();
      optimistic("carry", { det_id: view.selected }, null, "following the box to the next frames");
    } else if (carryKey) {
      const keep = (data.carried.boxes || []).map((x) => x.k).filter((x) => !(view.dropped || new Set()).has(x));
      if (!data.carried.ready || !keep.length || !(data.carried.boxes || []).every((x) => !!cache.crops[x.crop])) {
        st.failed = "no proposals shown to confirm yet"; render(S);
      } else optimistic("confirm_carry", { det_id: data.carried.for, keep }, null,
        `saving: the box on ${keep.length} more frames`);
    } else if (isUndo) optimistic("undo", {}, null, "undoing your last action");
    else if (ctrl || ev.altKey) handled = false;
    else if (/^[1-9]$/.test(k) && Number(k) <= data.classes.length) {
      const cls = Number(k) - 1;
      if (view.selected) {
        const id = view.selected;
        optimistic("relabel", { det_id: id, class_id: cls },
          { ...S, boxes: S.boxes.map((b) => (b.id === id ? { ...b, ...restyled(cls) } : b)) },
          `saving: box ${editable[at].n} as ${data.classes[cls]}`);
      } else { view.cls = cls; draw(); }
    } else if ((k === "Delete" || k === "Backspace") && view.selected) {
      const next = editable[at + 1] || editable[at - 1];
      const id = view.selected;
      view.selected = next ? next.id : null;  // the next box
      optimistic("delete", { det_id: id }, { ...S, boxes: S.boxes.filter((b) => b.id !== id) },
        `saving: box ${editable[at].n} deleted`);
    } else if (k === "Enter" || k === " ") go("accept", data.nav && data.nav.accept, "saving: the frame before this one accepted");
    else if (k === "ArrowRight" || k === "n" || k === "N") go("next", data.nav && data.nav.next, "opening the frame");
    else if (k === "ArrowLeft" || k === "p" || k === "P") go("prev", data.nav && data.nav.prev, "opening the frame");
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
      else if (data.carried && !data.readonly) optimistic("drop_carry", {}, null, "dropping the proposals");
      else { view.selected = null; draw(); canvas.blur(); }  // release the focus: Tab is no trap
    } else handled = false;
    if (handled && ev.preventDefault) { ev.preventDefault(); ev.stopPropagation(); }
  };
  draw();
  }

  root.onkeyup = root.onkeypress = (ev) => {
    const t = ev.target;
    if (!(t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA"))) ev.stopPropagation();
  };
  // a pending action not answered yet keeps its picture; otherwise the store's state
  render(st.pending && st.pending.shown ? st.pending.shown : here);
  if (!st.pending && st.queue.length) {
    const ev = st.queue.shift();  // the key pressed while the last action was being saved
    ev.preventDefault = ev.stopPropagation = () => {};
    setTimeout(() => root.onkeydown(ev), 0);
  } else if (!st.pending && data.more) {  // the whole picture or the next frames were not ready: ask again
    const n = (st.more[data.frame_id] = (st.more[data.frame_id] || 0) + 1);
    const ask = () => { if (root.__data === data && !st.pending) send("more", {}, null, ""); };
    const picture = cache.frames[data.frame_id];
    if (n <= 40 && data.more_soon && picture && picture.decode) {  // held back: once this frame is painted
      picture.decode().then(() => requestAnimationFrame(ask), ask);
    } else if (n <= 40) setTimeout(ask, data.more_soon ? 0 : 250);  // what the background thread makes: in a moment
  }
  if (data.focus && root.__focus !== data.focus) {  // after each action the canvas has the keys again
    root.__focus = data.focus;
    canvas.focus({ preventScroll: true });
  }
}
