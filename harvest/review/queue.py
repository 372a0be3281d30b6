"""The review queue: the one function the page, the notebook and ``harvest queue`` ask for the frames to
review next, whatever the status, class or user, and the one type it returns.

* **Pending frames** are ordered by the corrections a person is expected to make on them (the learned
  order, harvest.review.order). Below ``MIN_REVIEWED`` reviewed frames the order is the prior of the
  model that recorded the mission (harvest.review.prior, shipped beside the bundled model), and for a
  model without one, the heuristic, which puts the riskiest first: merges that joined a protected
  class (a swimmer with something else) before merges whose members disagreed on the class, before
  low scores. Each entry's reason says which.
* **Reviewed frames** (or all) have nothing to learn an order from: they come by the same heuristic.
* Given a user, frames other reviewers hold are left out.

Every queue is a :class:`~harvest.review.arrays.LazyQueue` of :class:`QueueItem`: its ``frame_ids``
are known at once and an entry (with its reason and source name) is made when it is read, so a page
that shows one entry of 100,000 pays for one.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from harvest.classes import Taxonomy
from harvest.review.arrays import (
    LOW_SCORE,
    RISK_LABELS,
    LazyQueue,
    Pending,
    expectations,
    features,
    frame_risk,
    heuristic_order,
    neighbour_order,
    pending,
    reviewed_groups,
)
from harvest.review.order import ACTIONS, MIN_REVIEWED, NEIGHBOUR_WEIGHT, OrderModel, fitted
from harvest.review.prior import prior_for
from harvest.store import MissionStore, MissionView, StoreError
from harvest.store.claims import held_by_others, read_claims
from harvest.store.features import FEATURES, LOW, SMALL_MARGIN, vector
from harvest.store.segments import open_summary
from harvest.types import Detection, FrameStatus


@dataclass(frozen=True)
class QueueItem:
    """One frame of a queue and why it is where it is. ``expected_corrections`` (None: the heuristic
    ordered it), ``by_action`` (expected relabels, moves, deletes, adds), its near-identical ``group``,
    the ``priority`` it was sorted by, ``source``: the file name it came as (a video's, with its
    frame number in the video), which a person planning a session thinks in, and for a video's frame
    ``video_s``, its time in the video (None for a still, or a frame recorded before harvest kept it)."""

    frame_id: str
    risk: int
    score: float  # the lowest score among the frame's open boxes
    boxes: int  # open (merged or human, not rejected) boxes
    reason: str
    expected_corrections: float | None = None
    by_action: dict[str, float] = field(default_factory=dict)
    group: str | None = None
    priority: float = 0.0
    source: str = ""
    video_s: float | None = None

    @property
    def where(self) -> str:
        """The source as a person reads it: ``clip.mp4#frame=000123 at 0:04.10`` for a video's frame."""
        return self.source if self.video_s is None else f"{self.source} at {video_time(self.video_s)}"

    def as_json(self) -> dict:
        return {"frame_id": self.frame_id, "source": self.source, "video_s": self.video_s,
                "expected_corrections": None if self.expected_corrections is None
                else round(self.expected_corrections, 3), "reason": self.reason,
                "by_action": {k: round(v, 3) for k, v in self.by_action.items()}, "group": self.group}


def detection_risk(det: Detection, protected_names: frozenset[str]) -> int:
    """The risk of one box (the app flags the riskiest), by the same summary the queue ranks frames by."""
    return frame_risk(open_summary([det.to_doc()]), protected_names)


def review_queue(store: MissionStore, taxonomy: Taxonomy, *, status: str | None = FrameStatus.PENDING,
                 cls: str | None = None, user: str | None = None, budget: int | None = None,
                 others: Iterable[MissionStore] = (), refit: str = "wait",
                 min_reviewed: int = MIN_REVIEWED, prior: bool = True) -> LazyQueue:
    """The frames of ``store`` to review next, in order, each with why.

    ``status``: pending (the learned order), reviewed, or None (all; both by the heuristic); ``cls``:
    only frames with a box of that class; ``user``: leave out frames other reviewers hold
    (harvest.store.claims); ``budget``: only the first so many; ``others``: the workspace's other
    missions, whose reviews the order learns from too; ``refit``: see harvest.review.order.fitted;
    ``prior``: below ``min_reviewed``, order by the recording model's prior (False: the heuristic)."""
    view = store.view()
    held = held_by_others(read_claims(store), user) if user is not None else set()
    protected = frozenset(taxonomy.names[i] for i in taxonomy.protected_ids)
    p = pending(view, protected, cls, held, status=status)
    if status == FrameStatus.PENDING:
        # the others but this one: a folder's state names its folder, a catalogue mission's its id (all of a
        # catalogue's missions share one root, its file store)
        views = [view, *(v for v in _readable(others) if v.state[0] != view.state[0])]
        model, reviewed = fitted(views, refit=refit, min_reviewed=min_reviewed)
        if model is not None:
            items = _learned(view, p, cls, model)
        elif not prior:
            items = _heuristic(view, p, f"heuristic order ({reviewed} reviewed frames; the learned order needs "
                                        f"{min_reviewed})")
        elif (found := prior_for(view.mission)).model is not None:
            items = _learned(view, p, cls, found.model, head=f"learned order (prior of {found.name}) · ")
        else:
            items = _heuristic(view, p, f"heuristic order ({found.why}; {reviewed} reviewed frames, the learned "
                                        f"order needs {min_reviewed})")
    else:
        items = _heuristic(view, p, "")
    return items if budget is None else items.head(max(0, budget))


def _readable(others: Iterable[MissionStore]) -> list[MissionView]:
    """The other missions' views the order learns from: one whose log cannot be read is left out and
    logged (its own page names the problem), so one broken mission never stops another's review."""
    views = []
    for other in others:
        try:
            views.append(other.view())
        except StoreError as exc:
            logging.getLogger(__name__).warning("the review order leaves out %s: %s", other.root, exc)
    return views


def source_of(view: MissionView, frame_id: str) -> tuple[str, float | None]:
    """(the name a frame came as: its first source name, a video's frame its video and frame number,
    `clip.mp4#frame=000123`; its time in the video, or None)."""
    frame = view.frame(frame_id)
    if frame is None:
        return "", None
    return (frame.source_names[0] if frame.source_names else ""), frame.video_s


def video_time(seconds: float) -> str:
    """``m:ss.ss`` (``h:mm:ss.ss`` past an hour): how a video player shows a time."""
    minutes, secs = divmod(max(0.0, float(seconds)), 60)
    hours, minutes = divmod(int(minutes), 60)
    return f"{hours}:{minutes:02d}:{secs:05.2f}" if hours else f"{minutes}:{secs:05.2f}"


def _heuristic(view: MissionView, p: Pending, note: str) -> LazyQueue:
    order = heuristic_order(p)

    def make(k: int) -> QueueItem:
        i = int(order[k])
        row, risk = p.rows[i], int(p.risk[i])
        source, video_s = source_of(view, row["frame_id"])
        return QueueItem(row["frame_id"], risk, row.get("low", 1.0), len(row.get("open", ())),
                         f"{note}: {RISK_LABELS[risk]}" if note else RISK_LABELS[risk], group=row.get("group"),
                         source=source, video_s=video_s)

    return LazyQueue(p.ids[order].tolist(), make)


def _feature_of(row: dict) -> list[float]:
    return row.get("feat") or _summary_features(row)


def _learned(view: MissionView, p: Pending, cls, model: OrderModel, head: str = "") -> LazyQueue:
    feats = features(p, cls, _feature_of)
    expected = expectations(p, cls, model.token, model.predict, len(ACTIONS), _feature_of)
    totals = expected.sum(axis=1)
    at, done, before, priority = neighbour_order(totals, [r.get("group") for r in p.rows], reviewed_groups(view),
                                                 NEIGHBOUR_WEIGHT)

    def make(k: int) -> QueueItem:
        i = int(at[k])
        row = p.rows[i]
        by_action = {a: float(v) for a, v in zip(ACTIONS, expected[i], strict=True)}
        source, video_s = source_of(view, row["frame_id"])
        return QueueItem(row["frame_id"], int(p.risk[i]), row.get("low", 1.0), len(row.get("open", ())),
                         head + _reason(float(totals[i]), by_action, feats[i], int(done[k]), int(before[k])),
                         expected_corrections=float(totals[i]), by_action=by_action, group=row.get("group"),
                         priority=float(priority[k]), source=source, video_s=video_s)

    return LazyQueue(p.ids[at].tolist(), make)


def _summary_features(row: dict) -> list[float]:
    """Features of a frame whose digest predates them (a log written before the learned order), from
    the summary of its open boxes: only what it holds, the rest at its usual value."""
    low, disagree = float(row.get("low_pred", 1.0)), bool(row.get("disagree"))
    return vector({"boxes": len(row.get("open", ())), "min_score": low, "mean_score": low, "low_scores": low < LOW,
                   "min_margin": 0.0 if disagree else 1.0, "small_margins": disagree, "mixed": disagree,
                   "flagged": bool(row.get("flagged"))})


def _plural(n: float, word: str) -> str:
    n = int(round(n))
    return f"{n} {word}" + ("" if n == 1 else "es" if word.endswith("box") else "s")


def _reason(total: float, by_action: dict[str, float], feat: np.ndarray, done: int, before: int) -> str:
    """'expected 3.1 corrections (2.0 deletes, 0.9 adds): 2 flagged merges, class margin 0.04'."""
    f = dict(zip(FEATURES, feat.tolist(), strict=True))
    top = [f"{v:.1f} {a}s" for a, v in
           sorted(by_action.items(), key=lambda kv: -kv[1]) if v >= 0.05][:2]
    facts = []
    if f["flagged"]:
        facts.append(_plural(f["flagged"], "flagged merge"))
    if f["min_margin"] < SMALL_MARGIN:
        facts.append(f"class margin {f['min_margin']:.2f}")
    if f["low_scores"]:
        facts.append(f"{_plural(f['low_scores'], 'low score')} (lowest {f['min_score']:.2f})")
    if f["one_pass"]:
        facts.append(f"{_plural(f['one_pass'], 'box')} seen by one pass only")
    if f["small_boxes"]:
        facts.append(_plural(f["small_boxes"], "small box"))
    if f["max_members"] >= 3:
        facts.append(f"a merge of {int(f['max_members'])} boxes")
    if f["boxes"] == 0:
        facts.append("no boxes (anything here was missed)")
    elif not facts:
        facts.append(f"{_plural(f['boxes'], 'box')}, lowest score {f['min_score']:.2f}")
    if done or before:
        facts.append(f"{done + before} near-identical frame{'s' if done + before != 1 else ''} "
                     f"{'reviewed' if done and not before else 'ahead' if before and not done else 'reviewed or ahead'}")
    head = f"expected {total:.1f} corrections" + (f" ({', '.join(top)})" if top else "")
    return f"{head}: {', '.join(facts[:4])}"


__all__ = ["LOW_SCORE", "MIN_REVIEWED", "QueueItem", "RISK_LABELS", "detection_risk", "frame_risk", "review_queue",
           "source_of"]
