"""The learned review order: pending frames by the corrections a person is expected to make on them.

A mission is more frames than anyone reviews, so the frames reviewed decide what the next model
learns. :func:`review_order` is the one queue the app, the notebook and ``harvest queue`` show:

* **Learned from corrections.** A small scikit-learn model (one histogram gradient-boosting regressor
  per kind of correction, Poisson loss) predicts how many relabels, moves, deletes and adds a pending
  frame needs, from its uncertainty as recorded (harvest.store.features: scores, class margins,
  flagged merges, members, one pass only, box sizes, kept in the block digests, so a fit reads no
  block and no original). It is fitted on the reviewed frames of this mission and of the workspace's
  other missions, with the corrections their audit events hold (:func:`count_corrections`).
* **Too few reviewed frames** (under ``MIN_REVIEWED``): the heuristic queue (harvest.review
  .review_queue), and each entry says so.
* **Diversity.** Near-identical frames share a group (harvest.likeness, stored at record or ingest):
  each frame of a group queued ahead of another, and each frame of its group already reviewed, halves
  its priority (``NEIGHBOUR_WEIGHT``). A neighbour the model still expects many corrections on keeps
  its place ahead of frames expected to need fewer.
* **Why.** Each entry's ``reason`` says what it expects and what in the frame says so.
* **Claims.** Given a user, frames other reviewers hold are left out.

The fit is cached by the missions' committed states. ``refit="background"`` (the app's) answers from
the last fit while a newer one is made in a thread, so the page never waits for a fit but the first.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from harvest.classes import Taxonomy
from harvest.order_queue import (
    LazyQueue,
    Pending,
    expectations,
    features,
    heuristic_order,
    neighbour_order,
    pending,
    reviewed_groups,
)
from harvest.review import RISK_LABELS, QueueItem
from harvest.store import MissionStore, MissionView
from harvest.store.claims import held_by_others, read_claims
from harvest.store.features import FEATURES, LOW, SMALL_MARGIN, vector
from harvest.types import FrameStatus

ACTIONS = ("relabel", "move", "delete", "add")
"""The corrections counted and predicted (accepting a frame is not one)."""
MIN_REVIEWED = 20
"""Reviewed frames (with their recorded features) a fit needs; with fewer, the heuristic queue. From
``make bench-order`` (bench/results/review_order.json): fitted on the new mission's own reviews from
5, 10 or 20 reviewed frames, the learned order found 0.28, 0.29 and 0.31 of the corrections in the
first 25 % of the frames, the heuristic 0.31; so below 20 it does no better than the heuristic, and
the bench found no smaller threshold that does. With the workspace's reviewed seed mission (57
frames) it found 0.33."""
MAX_FIT_ROWS = 10_000
"""A fit uses at most this many reviewed frames (a fixed random sample beyond): a refit stays well
under a second however large the workspace grows."""
FIT_THREADS = 1
"""OpenMP threads of a fit and a prediction: on shared cores (the app's server, a recording) more
threads spin against each other; measured at 100,000 rows on 2 loaded cores, 0.7 s with one thread,
8.5 s with the default two."""
NEIGHBOUR_WEIGHT = 0.5
"""The priority of a frame is multiplied by this for each frame of its near-identical group reviewed
or queued ahead of it."""


@dataclass(frozen=True)
class OrderItem(QueueItem):
    """A queue entry (harvest.review.QueueItem's fields, so every page that shows a queue shows this)
    with what the order expects: ``expected_corrections`` (None: the heuristic ordered it),
    ``by_action`` (expected relabels, moves, deletes, adds), its ``group`` and the ``priority`` it was
    sorted by."""

    expected_corrections: float | None = None
    by_action: dict[str, float] = field(default_factory=dict)
    group: str | None = None
    priority: float = 0.0

    def as_json(self) -> dict:
        return {"frame_id": self.frame_id, "expected_corrections": None if self.expected_corrections is None
                else round(self.expected_corrections, 3), "reason": self.reason,
                "by_action": {k: round(v, 3) for k, v in self.by_action.items()}, "group": self.group}


# --- what people corrected ------------------------------------------------------------------------


def corrections_in(events: Iterable[dict]) -> set[tuple[str, str, str]]:
    """(frame_id, det_id, action) of every correction in ``events``: once per box and action (a relabel
    of a box whose class changed, a move, a delete, an add); accepts, splits, undos and any action
    later undone are none. One delete event for several boxes is one per box."""
    out: set[tuple[str, str, str]] = set()
    for event in events:
        action = event.get("action")
        if action not in ACTIONS or event.get("undone_by"):
            continue
        before, after = event.get("before") or {}, event.get("after") or {}
        for det_id, doc in after.items():
            if not doc:
                continue
            old = before.get(det_id) or {}
            if action == "relabel" and old.get("class_name") == doc.get("class_name"):
                continue  # relabelled to the class it had: nothing was corrected
            out.add((doc.get("frame_id") or event.get("frame_id") or "", det_id, action))
    return out


def count_corrections(view: MissionView) -> dict[str, Counter]:
    """frame_id -> corrections per action (see :func:`corrections_in`) over the mission's audit trail."""
    out: dict[str, Counter] = {}
    for frame_id, _, action in corrections_in(view.events()):
        out.setdefault(frame_id, Counter())[action] += 1
    return out


# --- the model ------------------------------------------------------------------------------------

_TOKENS = itertools.count(1)


@dataclass
class OrderModel:
    """One regressor per action, and what it was fitted on."""

    models: dict[str, object]
    reviewed: int
    fit_s: float
    token: int = field(default_factory=lambda: next(_TOKENS))  # names this fit in memos (an id() may be reused)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """(frames, actions) expected corrections."""
        if len(features) == 0:
            return np.zeros((0, len(ACTIONS)))
        from threadpoolctl import threadpool_limits

        cols = []
        with threadpool_limits(FIT_THREADS):
            for action in ACTIONS:
                model = self.models[action]
                cols.append(np.full(len(features), float(model)) if isinstance(model, float)
                            else np.clip(model.predict(features), 0.0, None))
        return np.stack(cols, axis=1)


def training_rows(views: Sequence[MissionView]) -> tuple[np.ndarray, np.ndarray]:
    """Features (frames, FEATURES) and corrections (frames, ACTIONS) of the reviewed, recorded frames
    of ``views``, from their digests and audit trails."""
    xs, ys = [], []
    for view in views:
        counts = count_corrections(view)
        for row in view.digest_rows():
            if row.get("status") != FrameStatus.REVIEWED or "feat" not in row:
                continue
            c = counts.get(row["frame_id"], Counter())
            xs.append(row["feat"])
            ys.append([c[a] for a in ACTIONS])
    return (np.asarray(xs, dtype=np.float64).reshape(-1, len(FEATURES)),
            np.asarray(ys, dtype=np.float64).reshape(-1, len(ACTIONS)))


def fit_order(features: np.ndarray, corrections: np.ndarray, *, seed: int = 0) -> OrderModel:
    """Fit the per-action regressors (at most ``MAX_FIT_ROWS`` rows). An action nobody made is
    predicted as 0 without a model."""

    t0 = time.perf_counter()
    n = len(features)
    if n > MAX_FIT_ROWS:
        keep = np.random.default_rng(seed).choice(n, MAX_FIT_ROWS, replace=False)
        features, corrections = features[keep], corrections[keep]
    from threadpoolctl import threadpool_limits

    with threadpool_limits(FIT_THREADS):
        return _fit(features, corrections, seed, t0, n)


def _fit(features, corrections, seed, t0, n) -> OrderModel:
    from sklearn.ensemble import HistGradientBoostingRegressor

    models: dict[str, object] = {}
    for k, action in enumerate(ACTIONS):
        y = corrections[:, k]
        if y.max(initial=0.0) <= 0 or len(y) < 4:
            models[action] = float(y.mean()) if len(y) else 0.0
            continue
        model = HistGradientBoostingRegressor(
            loss="poisson", max_iter=40, learning_rate=0.1, max_leaf_nodes=15,
            min_samples_leaf=max(3, min(20, len(y) // 20)), early_stopping=False, random_state=seed)
        models[action] = model.fit(features, y)
    return OrderModel(models, n, time.perf_counter() - t0)


# --- fits, cached by the missions' states -----------------------------------------------------------

_FITS: dict[tuple, tuple[OrderModel | None, int]] = {}  # state key -> (the fit, or None: too few; reviewed)
_LATEST: dict[tuple, tuple] = {}  # the missions' folders -> the state key of their newest fit
_RUNNING: set[tuple] = set()
_LOCK = threading.Lock()


def _fit_for(views: Sequence[MissionView], min_reviewed: int) -> tuple[OrderModel | None, int]:
    x, y = training_rows(views)
    return (fit_order(x, y) if len(x) >= min_reviewed else None), len(x)


def fitted(views: Sequence[MissionView], *, refit: str = "wait", min_reviewed: int = MIN_REVIEWED
           ) -> tuple[OrderModel | None, int]:
    """The model for these missions' states, and how many reviewed frames they hold. ``refit``:
    ``"wait"`` fits now when the states changed; ``"background"`` answers from the last fit of these
    missions (if any) and fits the new states in a thread. Either way a state is read for its reviewed
    frames once, not at every page."""
    key = (tuple(v.state for v in views), min_reviewed)
    roots = tuple(v.state[0] for v in views)
    with _LOCK:
        if key in _FITS:
            return _FITS[key]
        last = _LATEST.get(roots)
        if refit == "background" and last in _FITS:
            if roots not in _RUNNING:
                _RUNNING.add(roots)
                threading.Thread(target=_fit_in_background, args=(key, roots, list(views), min_reviewed),
                                 daemon=True, name="harvest-review-order-fit").start()
            return _FITS[last]
    found = _fit_for(views, min_reviewed)
    _remember(key, roots, found)
    return found


def _fit_in_background(key, roots, views, min_reviewed) -> None:
    try:
        _remember(key, roots, _fit_for(views, min_reviewed))
    finally:
        with _LOCK:
            _RUNNING.discard(roots)


def _remember(key, roots, found: tuple[OrderModel | None, int]) -> None:
    with _LOCK:
        _FITS[key] = found
        _LATEST[roots] = key
        while len(_FITS) > 32:  # old states are never asked for again
            _FITS.pop(next(iter(_FITS)))


# --- the queue ------------------------------------------------------------------------------------


def review_order(store: MissionStore, taxonomy: Taxonomy, *, others: Iterable[MissionStore] = (),
                 user: str | None = None, budget: int | None = None, cls: str | None = None,
                 refit: str = "wait", min_reviewed: int = MIN_REVIEWED) -> Sequence[OrderItem]:
    """The pending frames of ``store`` to review next, in order, each with why.

    ``others``: the workspace's other missions, whose reviews the model learns from too; ``user``: leave
    out frames other reviewers hold (harvest.store.claims); ``budget``: only the first so many;
    ``cls``: only frames with a box of that class; ``refit``: see :func:`fitted`."""
    view = store.view()
    views = [view, *(o.view() for o in others if o.root != store.root)]
    model, reviewed = fitted(views, refit=refit, min_reviewed=min_reviewed)
    held = held_by_others(read_claims(store), user) if user is not None else set()
    protected = frozenset(taxonomy.names[i] for i in taxonomy.protected_ids)
    p = pending(view, protected, cls, held)
    if model is None:
        items = _heuristic(p, reviewed, min_reviewed)
    else:
        items = _learned(view, p, cls, model)
    return items if budget is None else items[:max(0, budget)]


def _heuristic(p: Pending, reviewed: int, min_reviewed: int) -> LazyQueue:
    note = f"heuristic order ({reviewed} reviewed frames; the learned order needs {min_reviewed})"
    order = heuristic_order(p)

    def make(k: int) -> OrderItem:
        i = int(order[k])
        row, risk = p.rows[i], int(p.risk[i])
        return OrderItem(row["frame_id"], risk, row.get("low", 1.0), len(row.get("open", ())),
                         f"{note}: {RISK_LABELS[risk]}", group=row.get("group"))

    return LazyQueue([p.rows[int(i)]["frame_id"] for i in order], make)


def _feature_of(row: dict) -> list[float]:
    return row.get("feat") or _summary_features(row)


def _learned(view: MissionView, p: Pending, cls, model: OrderModel) -> LazyQueue:
    feats = features(p, cls, _feature_of)
    expected = expectations(p, cls, model.token, model.predict, len(ACTIONS))
    totals = expected.sum(axis=1)
    at, done, before, priority = neighbour_order(totals, [r.get("group") for r in p.rows], reviewed_groups(view),
                                                 NEIGHBOUR_WEIGHT)

    def make(k: int) -> OrderItem:
        i = int(at[k])
        row = p.rows[i]
        by_action = {a: float(v) for a, v in zip(ACTIONS, expected[i], strict=True)}
        return OrderItem(row["frame_id"], int(p.risk[i]), row.get("low", 1.0), len(row.get("open", ())),
                         _reason(float(totals[i]), by_action, feats[i], int(done[k]), int(before[k])),
                         expected_corrections=float(totals[i]), by_action=by_action, group=row.get("group"),
                         priority=float(priority[k]))

    return LazyQueue([p.rows[int(i)]["frame_id"] for i in at], make)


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


__all__ = ["ACTIONS", "MIN_REVIEWED", "OrderItem", "OrderModel", "corrections_in", "count_corrections", "fit_order",
           "fitted", "review_order", "training_rows"]
