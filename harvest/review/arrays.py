"""The queue as arrays, the one heuristic, and a queue whose entries are made only when read.

Why a module of its own: the review page asks for the queue at every run (each key the operator
presses), and at 100,000 frames making 100,000 entries (each with its reason) and sorting them in
Python took 0.5-1.2 s a run on two cores. Here each block's frames of a status are arrays memoised in
the block's digest (``Digest.memos``: a digest never changes, so after an edit only the edited block
is read again), the order is a numpy sort, and :class:`LazyQueue` makes an entry when the page reads
it: the page reads one. harvest.review.queue orders with these; what an entry says stays there.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from harvest.store import MissionView
from harvest.store.features import FEATURES, LOW
from harvest.types import FrameStatus

RISK_PROTECTED, RISK_DISAGREE, RISK_SCORE, RISK_NONE = range(4)
RISK_LABELS = {
    RISK_PROTECTED: "protected class in a merge",
    RISK_DISAGREE: "members disagree on the class",
    RISK_SCORE: "low score",
    RISK_NONE: "nothing flagged",
}
LOW_SCORE = LOW
"""A prediction under this score (0.25) is flagged "low score": at conf 0.1 these are the likeliest false
alarms. One threshold with the learned order's features (harvest.store.features.LOW)."""


def frame_risk(row: dict, protected_names: frozenset[str]) -> int:
    """The risk of a frame from the summary of its open boxes (a block digest's row): the riskiest box
    decides. A merge that joined a protected class with another, or a flagged box, comes first."""
    if row.get("flagged") or set(row.get("mixed", ())) & protected_names:
        return RISK_PROTECTED
    if row.get("disagree"):
        return RISK_DISAGREE
    if row.get("low_pred", 1.0) < LOW_SCORE:
        return RISK_SCORE
    return RISK_NONE


@dataclass
class Pending:
    """The pending frames of one state (of one class, when asked; others' claims left out), in
    recording order: their digest rows, risk (harvest.review.frame_risk), lowest score ('low'), and
    each block's digest with its pending rows (``blocks``), for memos per block."""

    rows: list[dict]
    risk: np.ndarray
    low: np.ndarray
    keep: np.ndarray | None  # positions kept out of the blocks' rows (None: all); claims left out
    blocks: list[tuple[Any, list[dict]]]
    ids: np.ndarray  # the rows' frame ids (objects), so a queue's order of 10,000 frames is one take


def pending(view: MissionView, protected: frozenset[str], cls: str | None, held: set[str] | frozenset = frozenset(),
            *, status: str | None = FrameStatus.PENDING) -> Pending:
    """The frames of ``view`` of ``status`` (None: all; see :class:`Pending`), ``held`` (frames others
    hold) left out."""
    rows: list[dict] = []
    risks, lows, blocks, idss = [], [], [], []
    for digest in view.digests():
        memo = digest.memos.setdefault("status_arrays", {})
        key = (protected, cls, status)
        if key not in memo:
            mine = [r for r in digest.rows if (status is None or r.get("status") == status)
                    and (cls is None or cls in r.get("classes", ()))]
            memo[key] = (mine, np.fromiter((frame_risk(r, protected) for r in mine), np.int64, len(mine)),
                         np.fromiter((float(r.get("low", 1.0)) for r in mine), np.float64, len(mine)),
                         np.array([r["frame_id"] for r in mine], dtype=object))
        mine, risk, low, ids = memo[key]
        blocks.append((digest, mine))
        rows.extend(mine)
        risks.append(risk)
        lows.append(low)
        idss.append(ids)
    risk = np.concatenate(risks) if risks else np.zeros(0, np.int64)
    low = np.concatenate(lows) if lows else np.zeros(0)
    ids = np.concatenate(idss) if idss else np.zeros(0, dtype=object)
    keep = None
    if held:
        keep = np.flatnonzero(np.fromiter((fid not in held for fid in ids), bool, len(ids)))
        rows = [rows[k] for k in keep]
        risk, low, ids = risk[keep], low[keep], ids[keep]
    return Pending(rows, risk, low, keep, blocks, ids)


def heuristic_order(p: Pending) -> np.ndarray:
    """The heuristic: positions in ``p``, riskiest first, then by lowest score; ties in recording order."""
    return np.lexsort((p.low, p.risk))


def _per_block(p: Pending, name: str, key, make: Callable[[list], np.ndarray], width: int,
               latest_only: bool = False) -> np.ndarray:
    """One array per block of p's rows (before the claims are left out), memoised in each digest under
    ``name``/``key``; the blocks that lack it are made in one call of ``make`` (given those blocks'
    ``(digest, rows)``: one model call). ``latest_only``: a digest keeps this key alone (one fit)."""
    missing = [(digest, mine) for digest, mine in p.blocks if key not in digest.memos.get(name, {})]
    if missing:
        made = make(missing)
        at = 0
        for digest, mine in missing:
            memo = digest.memos.setdefault(name, {})
            if latest_only:
                memo.clear()
            memo[key] = made[at: at + len(mine)]
            at += len(mine)
    parts = [digest.memos[name][key] for digest, _ in p.blocks]
    whole = np.concatenate(parts).reshape(-1, width) if parts else np.zeros((0, width))
    return whole if p.keep is None else whole[p.keep]


def features(p: Pending, cls, feature_of: Callable[[dict], list[float]]) -> np.ndarray:
    """(frames, FEATURES) of p's frames, memoised per block."""
    return _per_block(p, "order_features", cls,
                      lambda blocks: np.asarray([feature_of(r) for _, mine in blocks for r in mine], dtype=np.float64
                                                ).reshape(-1, len(FEATURES)), len(FEATURES))


def expectations(p: Pending, cls, token: int, predict: Callable[[np.ndarray], np.ndarray], width: int,
                 feature_of: Callable[[dict], list[float]]) -> np.ndarray:
    """The model's (frames, actions) expectations for p's frames, memoised per block under one fit
    (``token``): a page shown again predicts only the frames of blocks written since. The features are
    the blocks' memo (made here first when missing)."""
    features(p, cls, feature_of)

    def make(blocks):
        return predict(np.concatenate([digest.memos["order_features"][cls] for digest, _ in blocks]
                                      ).reshape(-1, len(FEATURES)))
    return _per_block(p, "order_predictions", (token, cls), make, width, latest_only=True)


def reviewed_groups(view: MissionView) -> Counter:
    """Near-identical group -> its reviewed frames, summed from a memo per block."""
    out: Counter = Counter()
    for digest in view.digests():
        memo = digest.memos.get("reviewed_groups")
        if memo is None:
            memo = digest.memos["reviewed_groups"] = Counter(
                r.get("group") for r in digest.rows if r.get("status") == FrameStatus.REVIEWED and r.get("group"))
        out.update(memo)
    return out


def neighbour_order(totals: np.ndarray, groups: list[str | None], reviewed_in: Counter, weight: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The learned order with its diversity rule, as arrays: (positions, done, before, priority) in
    queue order. Frames by expected corrections (stable); each frame of its group reviewed (``done``)
    and each queued ahead of it (``before``) multiplies its priority by ``weight``; then by priority,
    stable."""
    order = np.argsort(-totals, kind="stable")
    n = len(order)
    done = np.zeros(n, np.int64)
    before = np.zeros(n, np.int64)
    names = [groups[i] for i in order]
    if any(names):
        codes: dict[str, int] = {}
        code = np.fromiter((codes.setdefault(g, len(codes)) if g else -1 for g in names), np.int64, n)
        grouped = np.flatnonzero(code >= 0)
        by = grouped[np.argsort(code[grouped], kind="stable")]  # grouped positions, by group, in order
        sorted_codes = code[by]
        starts = np.flatnonzero(np.r_[True, sorted_codes[1:] != sorted_codes[:-1]])
        lengths = np.diff(np.r_[starts, len(by)])
        before[by] = np.arange(len(by)) - np.repeat(starts, lengths)
        counts = np.zeros(len(codes), np.int64)
        for g, c in codes.items():
            counts[c] = reviewed_in.get(g, 0)
        done[grouped] = counts[code[grouped]]
    priority = totals[order] * weight ** (done + before).astype(np.float64)
    final = np.argsort(-priority, kind="stable")
    return order[final], done[final], before[final], priority[final]


class LazyQueue(Sequence):
    """A queue whose entries are made when read (``make(k)``: the k-th entry); ``frame_ids`` in order
    without making any."""

    def __init__(self, frame_ids: list[str], make: Callable[[int], Any]):
        self.frame_ids = frame_ids
        self._make = make
        self._made: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self.frame_ids)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        if k < 0:
            k += len(self)
        if not 0 <= k < len(self):
            raise IndexError(k)
        if k not in self._made:
            self._made[k] = self._make(k)
        return self._made[k]

    def __iter__(self) -> Iterator[Any]:
        return (self[k] for k in range(len(self)))

    def __eq__(self, other) -> bool:
        return list(self) == list(other) if isinstance(other, Sequence) else NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def head(self, n: int) -> LazyQueue:
        """The first ``n`` entries, still lazy (a budget of a large queue makes no entry it drops)."""
        return LazyQueue(self.frame_ids[:n], self.__getitem__)

    def __repr__(self) -> str:
        return f"LazyQueue({len(self)} frames)"
