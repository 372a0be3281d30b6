"""The learned review order's model: pending frames by the corrections a person is expected to make.

A mission is more frames than anyone reviews, so the frames reviewed decide what the next model
learns. harvest.review.queue orders the queue the app, the notebook and ``harvest queue`` show with it:

* **Learned from corrections.** A small scikit-learn model (one histogram gradient-boosting regressor
  per kind of correction, Poisson loss) predicts how many relabels, moves, deletes and adds a pending
  frame needs, from its uncertainty as recorded (harvest.store.features: scores, class margins,
  flagged merges, members, one pass only, box sizes, kept in the block digests, so a fit reads no
  block and no original). It is fitted on the reviewed frames of this mission and of the workspace's
  other missions, with the corrections their audit events hold (:func:`count_corrections`).
* **Too few reviewed frames** (under ``MIN_REVIEWED``): the prior of the model that recorded the
  mission, the same regressors fitted on that model's own reviewed missions and shipped beside it
  (harvest.review.prior, ``make prior``); for a model without one, the heuristic queue
  (harvest.review.queue). Each entry says which.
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
import logging
import threading
import time
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from harvest.store import MissionView
from harvest.store.features import FEATURES
from harvest.types import FrameStatus

log = logging.getLogger(__name__)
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
    """frame_id -> corrections per action (see :func:`corrections_in`) over the mission's audit trail.

    Tallied as the trail grows (:class:`_Tally`): a refit reads only the events since the last one. At
    1,600 events of 6 KB each, reading the whole trail again took 0.35 s and counting it 0.4 s, in each
    app process, every refit (a catalogue mission under bench/catalog.py's 8 reviewers)."""
    key = view.state[0]
    with _TALLY_LOCK:
        tally = _TALLIES.get(key)
        new = tally.continued(view) if tally is not None else None
        if new is None:
            tally, new = _Tally(), view.events()
        tally.add(new)
        _TALLIES[key] = tally
        return tally.counts()


class _Tally:
    """The corrections of a trail read so far, per event, so that an undo read later takes its event's
    back (an undo names what it undoes; undos are never undone) and a box corrected by two events
    stays one correction until both are undone: :func:`corrections_in`'s rule, read in parts."""

    def __init__(self) -> None:
        self.read = 0
        self.last: str | None = None  # the id of the last event read
        self.by_event: dict[str, set[tuple[str, str, str]]] = {}
        self.live: Counter = Counter()  # (frame_id, det_id, action) -> the events not undone that make it

    def continued(self, view: MissionView) -> list[dict] | None:
        """The events of ``view`` after those read, or None when its trail does not continue the one read
        (an older state, a mission made again): then it is tallied from the start."""
        if self.last is None:  # nothing read yet, or an event without an id last
            return None
        return view.events_after(self.last)

    def add(self, events: list[dict]) -> None:
        for k, event in enumerate(events):
            undone = event.get("undoes") if event.get("action") == "undo" else None
            for item in self.by_event.pop(undone, ()) if undone else ():
                self.live[item] -= 1
                if self.live[item] <= 0:
                    del self.live[item]
            made = corrections_in([event])
            if made:  # an event without an id cannot be undone: kept under its place in the trail
                self.by_event[event.get("event_id") or f"#{self.read + k}"] = made
                self.live.update(made)
        self.read += len(events)
        if events:
            self.last = events[-1].get("event_id")

    def counts(self) -> dict[str, Counter]:
        out: dict[str, Counter] = {}
        for frame_id, _, action in self.live:
            out.setdefault(frame_id, Counter())[action] += 1
        return out


_TALLIES: dict[str, _Tally] = {}  # a mission's view.state[0] -> its trail's tally
_TALLY_LOCK = threading.Lock()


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
_STARTED: dict[tuple, float] = {}  # the missions' folders -> time.monotonic() its last background fit began
_LOCK = threading.Lock()
REFIT_EVERY_S = 20.0
"""The least time between two background fits of the same missions: a team's reviews change the state
every few seconds, and a fit at each (its events read, its trees grown) kept a core busy in every app
process (8 reviewers, bench/catalog.py). An order a few reviews behind ranks the queue almost alike."""


def _fit_for(views: Sequence[MissionView], min_reviewed: int) -> tuple[OrderModel | None, int]:
    x, y = training_rows(views)
    return (fit_order(x, y) if len(x) >= min_reviewed else None), len(x)


def fitted(views: Sequence[MissionView], *, refit: str = "wait", min_reviewed: int = MIN_REVIEWED
           ) -> tuple[OrderModel | None, int]:
    """The model for these missions' states, and how many reviewed frames they hold. ``refit``:
    ``"wait"`` fits now when the states changed; ``"background"`` answers from the last fit of these
    missions (if any) and fits the new states in a thread, at most once every REFIT_EVERY_S. Either way
    a state is read for its reviewed frames once, not at every page."""
    key = (tuple(v.state for v in views), min_reviewed)
    roots = tuple(v.state[0] for v in views)
    with _LOCK:
        if key in _FITS:
            return _FITS[key]
        last = _LATEST.get(roots)
        if refit == "background" and last in _FITS:
            now = time.monotonic()
            if roots not in _RUNNING and now - _STARTED.get(roots, -REFIT_EVERY_S) >= REFIT_EVERY_S:
                _RUNNING.add(roots)
                _STARTED[roots] = now
                threading.Thread(target=_fit_in_background, args=(key, roots, list(views), min_reviewed),
                                 daemon=True, name="harvest-review-order-fit").start()
            return _FITS[last]
    found = _fit_for(views, min_reviewed)
    _remember(key, roots, found)
    return found


def _fit_in_background(key, roots, views, min_reviewed) -> None:
    """A background fit: its rows made here, from this process's views and their memos; its trees grown
    in a child at the lowest CPU priority (harvest.review.fit_worker), so that the pages this process
    serves meanwhile are not kept waiting for a core or for the interpreter's lock."""
    try:
        x, y = training_rows(views)
        model = fit_order_in_child(x, y) if len(x) >= min_reviewed else None
        if model is not False:  # False: this process is exiting, and nobody wants the fit
            _remember(key, roots, (model, len(x)))
    finally:
        with _LOCK:
            _RUNNING.discard(roots)


def fit_order_in_child(features: np.ndarray, corrections: np.ndarray) -> OrderModel | bool:
    """:func:`fit_order`, its trees grown in harvest.review.fit_worker's child at the lowest CPU priority,
    with a token of this process (memos never meet one of the child's); where that child cannot answer,
    grown here. False only when this process is exiting."""
    from harvest.review import fit_worker

    try:
        model = fit_worker.call("harvest.review.order", "fit_order", features, corrections)
    except fit_worker.ChildGone as gone:
        if gone.closing:
            return False
        log.warning("%s; the order is fitted here", gone)
        return fit_order(features, corrections)
    return replace(model, token=next(_TOKENS))


def _remember(key, roots, found: tuple[OrderModel | None, int]) -> None:
    with _LOCK:
        _FITS[key] = found
        _LATEST[roots] = key
        while len(_FITS) > 32:  # old states are never asked for again
            _FITS.pop(next(iter(_FITS)))


__all__ = ["ACTIONS", "MIN_REVIEWED", "NEIGHBOUR_WEIGHT", "OrderModel", "corrections_in", "count_corrections",
           "fit_order", "fit_order_in_child", "fitted", "training_rows"]
