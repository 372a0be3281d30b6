"""Review in Jupyter: the same corrections as the app, without starting a server.

    from harvest.notebook import review, gallery
    review("demo", workspace="datasets")          # the learned review order, one frame at a time, with why
    gallery("demo", cls="boat")                    # crops of one class, bulk relabel / reject
    review("demo", user="alice")                   # a workspace with accounts: who you are
    w = review("video"); w.show_track(1); w.confirm_track()   # the first box's whole track, in one action
    w.carry(3); w.confirm_proposals(drop=[2])      # a box you drew, carried to its neighbouring frames

The notebook reads and writes the mission files directly, so ``user`` is for attribution only (the
events name it, and its role applies): it protects nothing from someone who has the files. A
``workspace`` may be a catalogue's ``postgresql://`` URL (its accounts are then the catalogue's): the
mission opens through harvest.workspace.open_mission, as the CLI's and the app's do.

The box drawing is jupyter-bbox-widget (anywidget-based: JupyterLab, Notebook 7, VS Code): select,
move, resize, draw, delete boxes and pick their class (its number keys choose the label). Every
edit it makes to its ``bboxes`` traitlet is turned into the same harvest.review actions the app
uses (relabel, move, add, delete), so both write one store, one lock, one audit trail. Each box
carries its ``det_id`` through the widget, which keeps unknown keys, so edits map to detections
exactly; a box without one was drawn by the operator.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import ipywidgets as w
from jupyter_bbox_widget import BBoxWidget
from PIL import Image, ImageDraw

from harvest import review as actions
from harvest.accounts import acting_user
from harvest.classes import load_taxonomy
from harvest.media import open_upright
from harvest.review.crops import crop_jpegs
from harvest.review.tracks import track_detections, track_of
from harvest.store import StoreError
from harvest.types import Provenance, provenance
from harvest.viz import BOX_STYLES, dashed_rectangle, draw_detections, legend_html
from harvest.workspace import list_missions, open_accounts, open_mission

MAX_SIDE = 1600


def _data_url(image: Image.Image) -> str:
    buf = io.BytesIO()
    image.convert("RGB").save(buf, format="JPEG", quality=88)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class ReviewWidget:
    """The queue of a mission in a notebook; ``.widget`` is what is shown."""

    def __init__(self, mission: str, workspace: str | Path | None = None, *, cls: str | None = None,
                 status: str | None = "pending", classes_file: str | Path | None = None, user: str | None = None):
        self.user = acting_user(open_accounts(workspace), user)
        self.store = open_mission(workspace, mission)
        self.taxonomy = load_taxonomy(classes_file)
        self.cls, self.status = cls, status
        items = actions.review_queue(self.store, self.taxonomy, status=status, cls=cls, user=self.user.name,
                                     others=list_missions(workspace))  # the app's and harvest queue's order
        self.queue = [q.frame_id for q in items]
        self.reasons = {q.frame_id: q.reason for q in items}  # why each frame is where it is, shown above it
        self.pos = 0
        self._scale = 1.0
        self._ids: list[str | None] = []
        self._seen: list = []  # the boxes as this widget last showed them (harvest.review.apply's stale check)
        self._syncing = False
        self.bbox = BBoxWidget(classes=self.taxonomy.names, colors=[c.colour for c in self.taxonomy.classes],
                               hide_buttons=False)
        self.bbox.observe(self._on_bboxes, names=["bboxes"])
        self.bbox.on_submit(self.accept)
        self.bbox.on_skip(self.next)
        self.header = w.HTML()
        self.legend = w.HTML(legend_html(self.taxonomy))
        self.message = w.HTML()
        self.strip = w.HTML()
        self._strip = None  # (track id, the boxes show_track showed)
        self._proposals = None
        self.show_raw = w.ToggleButton(description="raw (red)", value=False, tooltip="show the raw predictions")
        self.show_raw.observe(lambda _: self._render(), names=["value"])
        buttons = []
        for label, fn in (("◀ previous", self.previous), ("next ▶", self.next), ("accept frame", self.accept),
                          ("undo", self.undo)):
            b = w.Button(description=label)
            b.on_click(lambda _b, fn=fn: fn())
            buttons.append(b)
        self.widget = w.VBox([self.header, w.HBox([*buttons, self.show_raw]), self.legend, self.bbox, self.message,
                              self.strip])
        self._render()

    # --- navigation and actions ------------------------------------------------------------------
    @property
    def frame_id(self) -> str | None:
        return self.queue[self.pos] if self.queue else None

    def next(self) -> None:
        if self.pos + 1 < len(self.queue):
            self.pos += 1
        self._render()

    def previous(self) -> None:
        self.pos = max(0, self.pos - 1)
        self._render()

    def accept(self) -> None:
        if self.frame_id:
            self._do(actions.accept_frame, self.frame_id)
            self.next()

    def undo(self) -> None:
        if self.frame_id:
            self._do(actions.undo, self.frame_id)
            self._render()

    def _do(self, action, *args, frames=(), boxes=(), **kwargs):
        try:
            change = actions.apply(self.store, action, *args, user=self.user, **kwargs,
                                   seen=actions.Seen.of([self.frame_id, *frames], [*self._seen, *boxes]))
            self.message.value = ""
        except (actions.ReviewError, actions.AccessDenied, StoreError) as exc:  # StoreError: a lock, a read-only store
            self.message.value = f"<span style='color:#b00'>{exc}</span>"
            return None
        # what this widget changed itself is what it has seen now (a refused edit leaves it)
        put = {d.det_id: d for d in change.put if d.frame_id == self.frame_id}
        self._seen = [put.pop(d.det_id, d) for d in self._seen] + list(put.values())
        return change

    # --- tracks: an object across the frames of its video ----------------------------------------
    def show_track(self, box: int | str = 1) -> None:
        """Show the track of a box of this frame (its number in the frame, 1 first, or its det_id) as a
        strip of crops, one per frame: the track actions below act on exactly what it shows."""
        view = self.store.view()
        det = self._box(view, box)
        track = track_of(view, det.track_id) if det is not None and det.track_id else None
        if track is None:
            self.strip.value = "<i>this box is in no track (harvest tracks links them)</i>"
            self._strip = None
            return
        dets = track_detections(view, track)
        crops = crop_jpegs(self.store, dets)
        cells = "".join(
            f"<div style='text-align:center;font-size:11px'><img style='width:72px;height:72px;object-fit:contain' "
            f"src='data:image/jpeg;base64,{base64.b64encode(crops[d.det_id] or b'').decode()}'><br>#{b.position + 1} "
            f"{b.score:.2f}</div>" for d, b in zip(dets, track.boxes, strict=True))
        self.strip.value = (f"<b>track: {html.escape(track.class_name)} in {track.frames} frames, {track.pending} "
                            f"unconfirmed</b><div style='display:flex;flex-wrap:wrap;gap:4px'>{cells}</div>")
        self._strip = (track.track_id, dets)

    def _track_action(self, action, *args) -> None:
        if self._strip is None:
            self.message.value = "<span style='color:#b00'>show_track(box) first: an action covers what it shows</span>"
            return
        track_id, dets = self._strip
        self._do(action, track_id, *args, frames=[d.frame_id for d in dets], boxes=dets)
        self._strip = None
        self.strip.value = ""
        self._render()

    def confirm_track(self) -> None:
        """Every box of the shown track becomes a confirmed label (each frame still needs its accept)."""
        self._track_action(actions.confirm_track)

    def relabel_track(self, class_name: str) -> None:
        self._track_action(actions.relabel_track, self.taxonomy.resolve(class_name), self.taxonomy)

    def delete_track(self) -> None:
        self._track_action(actions.delete_track)

    def split_track(self) -> None:
        """This frame starts a new track."""
        self._track_action(actions.split_track, self.frame_id)

    def carry(self, box: int | str) -> list:
        """Follow a box you drew to the neighbouring frames: the proposals (never labels) are kept to
        confirm with :meth:`confirm_proposals`."""
        det = self._box(self.store.view(), box)
        self._proposals = (det, actions.carry(self.store, det.frame_id, det.box)) if det is not None else None
        return self._proposals[1] if self._proposals else []

    def confirm_proposals(self, drop=()) -> None:
        """The proposals of :meth:`carry`, but those numbered in ``drop``, as boxes you drew."""
        if not self._proposals:
            return
        det, made = self._proposals
        keep = [p for k, p in enumerate(made) if k not in set(drop)]
        if keep:
            self._do(actions.confirm_proposals, keep, det.class_id, self.taxonomy, drawn=det.det_id,
                     frames=[p.frame_id for p in keep])
        self._proposals = None

    def _box(self, view, box):
        if isinstance(box, str):
            return view.detection(box)
        ordered = actions.open_boxes(view, self.frame_id)
        return ordered[box - 1] if 0 < box <= len(ordered) else None

    # --- drawing -------------------------------------------------------------------------------------
    def _render(self) -> None:
        view = self.store.view()
        reviewed = view.counts()["reviewed"]
        if not self.frame_id:
            self.header.value = f"<b>{view.name}</b>: nothing in this queue ({reviewed} frames reviewed)"
            return
        frame = view.frame(self.frame_id)
        boxes = actions.open_boxes(view, self.frame_id)
        image = open_upright(self.store.root / frame.original)
        if self.show_raw.value:
            image = draw_detections(image, [d.box for d in view.detections(self.frame_id, kind="raw")])
        self._scale = min(1.0, MAX_SIDE / max(image.size))
        if self._scale < 1:
            image = image.resize((round(image.width * self._scale), round(image.height * self._scale)))
        s = self._scale
        image = self._mark_predictions(image, boxes, s)
        self._syncing = True
        try:
            self.bbox.image = _data_url(image)
            self.bbox.bboxes = [
                {"x": d.box[0] * s, "y": d.box[1] * s, "width": (d.box[2] - d.box[0]) * s,
                 "height": (d.box[3] - d.box[1]) * s, "label": d.class_name, "det_id": d.det_id}
                for d in boxes
            ]
        finally:
            self._syncing = False
        self._ids = [d.det_id for d in boxes]
        self._seen = boxes
        self.header.value = (f"<b>{view.name}</b> · frame {self.pos + 1} of {len(self.queue)} · "
                             f"{reviewed} of {view.counts()['frames']} reviewed · {len(boxes)} boxes"
                             f"<br><small>{html.escape(self.reasons.get(self.frame_id, ''))}</small>")

    def _mark_predictions(self, image: Image.Image, boxes: list[dict], scale: float) -> Image.Image:
        """The widget draws every box alike, solid in its class colour; a prediction nobody confirmed
        also gets a dashed outline a few pixels outside it, drawn into the picture (the legend says so)."""
        pending = [d for d in boxes if provenance(d) == Provenance.PREDICTION]
        if not pending:
            return image
        image = image.convert("RGB").copy()
        draw = ImageDraw.Draw(image)
        style = BOX_STYLES[Provenance.PREDICTION]
        colours = {c.name: c.colour for c in self.taxonomy.classes}
        for d in pending:
            x1, y1, x2, y2 = (v * scale for v in d.box)
            dashed_rectangle(draw, (x1 - 4, y1 - 4, x2 + 4, y2 + 4), colours.get(d.class_name, "#28dc50"),
                             style["width"], tuple(style["dash"]))
        return image

    def _on_bboxes(self, change) -> None:
        """Turn the widget's edit into review actions (as the front end changed ``bboxes``)."""
        if self._syncing or not self.frame_id:
            return
        s = self._scale
        before = {d.det_id: d for d in actions.open_boxes(self.store.view(), self.frame_id)}
        seen = set()
        for b in change["new"]:
            box = [b["x"] / s, b["y"] / s, (b["x"] + b["width"]) / s, (b["y"] + b["height"]) / s]
            label = b.get("label") or self.taxonomy.names[0]
            det_id = b.get("det_id")
            if det_id is None or det_id not in before:
                self._do(actions.add_box, self.frame_id, box, self.taxonomy.resolve(label), self.taxonomy)
                continue
            seen.add(det_id)
            old = before[det_id]
            if label != old.class_name:
                self._do(actions.relabel, det_id, self.taxonomy.resolve(label), self.taxonomy)
            if max(abs(a - c) for a, c in zip(box, old.box, strict=True)) > 0.5 / s:
                self._do(actions.move, det_id, box)
        gone = [d for d in before if d not in seen]
        if gone:
            self._do(actions.delete, gone)
        self._render()

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)


def review(mission: str, workspace: str | Path | None = None, **kwargs) -> ReviewWidget:
    """Review a mission's queue in the notebook (riskiest frames first)."""
    return ReviewWidget(mission, workspace, **kwargs)


class GalleryWidget:
    """Crops of one class; tick several, relabel or reject them together."""

    def __init__(self, mission: str, cls: str, workspace: str | Path | None = None, *, limit: int = 60,
                 classes_file: str | Path | None = None, user: str | None = None):
        self.user = acting_user(open_accounts(workspace), user)
        self.store = open_mission(workspace, mission)
        self.taxonomy = load_taxonomy(classes_file)
        self.cls = self.taxonomy.name(self.taxonomy.resolve(cls))
        self.limit = limit
        self.target = w.Dropdown(options=self.taxonomy.names, value=self.cls, description="relabel as")
        relabel = w.Button(description="relabel ticked")
        reject = w.Button(description="reject ticked")
        relabel.on_click(lambda _b: self.relabel_ticked(self.target.value))
        reject.on_click(lambda _b: self.reject_ticked())
        self.grid = w.GridBox(layout=w.Layout(grid_template_columns="repeat(6, 150px)"))
        self.message = w.HTML()
        self.ticks: dict[str, w.Checkbox] = {}
        self.widget = w.VBox([w.HBox([self.target, relabel, reject]), self.message, self.grid])
        self._render()

    def _render(self) -> None:
        view = self.store.view()
        dets = sorted((d for d in actions.open_boxes(view) if d.class_name == self.cls),
                      key=lambda d: float(d.score))[: self.limit]
        cells, self.ticks, self._shown = [], {}, dets
        jpegs = crop_jpegs(self.store, dets)  # cut from the originals on first view when the drone wrote none
        for d in dets:
            img = w.Image(value=jpegs[d.det_id], format="jpeg", width=140) if jpegs.get(d.det_id) else w.HTML("(no crop)")
            tick = w.Checkbox(description=f"{d.score:.2f}", value=False, indent=False)
            self.ticks[d.det_id] = tick
            cells.append(w.VBox([img, tick]))
        self.grid.children = cells
        self.message.value = f"{len(dets)} {self.cls} boxes, lowest score first"

    def ticked(self) -> list[str]:
        return [det_id for det_id, t in self.ticks.items() if t.value]

    def relabel_ticked(self, class_name: str) -> None:
        ids = self.ticked()
        if ids:
            self._do(actions.relabel, ids, self.taxonomy.resolve(class_name), self.taxonomy)
        self._render()

    def reject_ticked(self) -> None:
        ids = self.ticked()
        if ids:
            self._do(actions.delete, ids)
        self._render()

    def _do(self, action, *args) -> None:
        try:
            actions.apply(self.store, action, *args, user=self.user,
                          seen=actions.Seen.of({d.frame_id for d in self._shown}, self._shown))
            self.message.value = ""
        except (actions.ReviewError, actions.AccessDenied, StoreError) as exc:  # StoreError: a lock, a read-only store
            self.message.value = f"<span style='color:#b00'>{exc}</span>"

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)


def gallery(mission: str, cls: str = "boat", workspace: str | Path | None = None, **kwargs) -> GalleryWidget:
    """Crops of one class of a mission, with bulk relabel and reject."""
    return GalleryWidget(mission, cls, workspace, **kwargs)
