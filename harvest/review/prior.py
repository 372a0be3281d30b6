"""The learned review order's prior: an order model shipped beside a detection model, for a mission
nobody has reviewed yet.

The workspace's own order (harvest.review.order) needs ``MIN_REVIEWED`` reviewed frames. Before that,
the queue orders a mission by the prior of the model that recorded it: the same per-action regressors,
fitted on the corrections that model's own reviewed missions needed (for ``models/harvest-sds.pt``, the
SeaDronesSee frames it was trained and validated on, recorded with it and reviewed to ground truth by
the simulated operator: ``make prior``, bench/order_prior.py).

**The file** (``models/<model>.order.json``) is plain JSON, no pickle: each regressor's trees as arrays
(the feature, threshold, missing-value side, children, leaf values of every node) and its baseline,
which :class:`Trees` walks in numpy exactly as scikit-learn's predictor does (``make prior`` checks the
two agree on every fitted row). So loading it runs no code from the file and needs neither the
scikit-learn version that fitted it nor scikit-learn at all. It names the features and actions it was
fitted with; the model's card names the file and its sha256 (``review_order_prior``).

**Which prior**: the mission's recording model (the model of the runs that recorded most of its
frames, else its noted model, by sha256) is looked up among the cards of the bundled models and the
card beside the recorded weights when that file is on this station. A card with the same sha256 and a
``review_order_prior`` gives the prior.

**A prior that cannot be used** (missing, unreadable, not this format, a sha256 other than the card's,
fitted with other features): :func:`load_prior` raises :class:`PriorError` naming the file; the queue
(:func:`prior_for`) logs that as a warning and orders by the heuristic, and every entry's reason says
why. A broken shipped file should never stop a review; the heuristic is a safe order, and the reason
and the log say what to fix (``make prior``).
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from harvest.atomic import atomic_write_text
from harvest.resources import bundled
from harvest.review.order import ACTIONS, OrderModel
from harvest.store.features import FEATURES

log = logging.getLogger("harvest.review")

FORMAT = "harvest-review-order-prior/1"
CARD_KEY = "review_order_prior"
"""The model card's entry naming its prior: file, sha256, what it was fitted on."""
SUFFIX = ".order.json"
_BIG = float(np.finfo(np.float64).max)  # a threshold of +inf (everything goes left) written as a finite number


class PriorError(ValueError):
    """A prior file cannot be used; the message names the file."""


def prior_path(weights: str | Path) -> Path:
    """Where a model's prior lives: ``X.order.json`` beside ``X.pt``."""
    p = Path(weights)
    return p.with_name(p.stem + SUFFIX)


# --- the trees ------------------------------------------------------------------------------------


@dataclass
class Trees:
    """One regressor as arrays: every tree's nodes concatenated (children as positions in the whole),
    ``roots`` the first node of each tree; a prediction is ``exp`` (Poisson's log link) of the baseline
    plus the leaf each row reaches in every tree."""

    baseline: float
    roots: np.ndarray
    feature: np.ndarray
    threshold: np.ndarray
    missing_left: np.ndarray
    left: np.ndarray
    right: np.ndarray
    leaf: np.ndarray
    value: np.ndarray
    link: str = "log"

    def raw(self, x: np.ndarray) -> np.ndarray:
        """The baseline plus each tree's leaf value: the rows split node by node (children come after
        their parent), a numpy index array per node; NaN goes to the node's missing-value side."""
        columns = np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1, len(FEATURES)).T)
        n = columns.shape[1]
        out = np.full(n, self.baseline)
        for root in self.roots:
            stack = [(int(root), np.arange(n))]
            while stack:
                node, rows = stack.pop()
                if self.leaf[node]:
                    out[rows] += self.value[node]
                    continue
                v = columns[self.feature[node]][rows]
                go_left = v <= self.threshold[node]
                if self.missing_left[node]:
                    go_left |= np.isnan(v)
                stack.append((int(self.left[node]), rows[go_left]))
                stack.append((int(self.right[node]), rows[~go_left]))
        return out

    def predict(self, x: np.ndarray) -> np.ndarray:
        raw = self.raw(x)
        return np.exp(raw) if self.link == "log" else raw

    def as_json(self) -> dict:
        return {"link": self.link, "baseline": self.baseline, "roots": self.roots.tolist(),
                "feature": self.feature.tolist(), "threshold": self.threshold.tolist(),
                "missing_left": self.missing_left.astype(int).tolist(), "left": self.left.tolist(),
                "right": self.right.tolist(), "leaf": self.leaf.astype(int).tolist(), "value": self.value.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> Trees:
        n = len(d["feature"])
        t = cls(float(d["baseline"]), np.asarray(d["roots"], np.int64), np.asarray(d["feature"], np.int64),
                np.asarray(d["threshold"], np.float64), np.asarray(d["missing_left"], bool),
                np.asarray(d["left"], np.int64), np.asarray(d["right"], np.int64), np.asarray(d["leaf"], bool),
                np.asarray(d["value"], np.float64), str(d.get("link", "log")))
        arrays = (t.threshold, t.missing_left, t.left, t.right, t.leaf, t.value)
        if t.link not in ("log", "identity") or any(len(a) != n for a in arrays):
            raise ValueError("the node arrays differ in length, or the link is unknown")
        inner = ~t.leaf
        if (len(t.roots) and (t.roots.min() < 0 or t.roots.max() >= n)) or (inner.any() and (
                t.feature[inner].min() < 0 or t.feature[inner].max() >= len(FEATURES)
                or min(t.left[inner].min(), t.right[inner].min()) < 0
                or max(t.left[inner].max(), t.right[inner].max()) >= n
                or (t.left[inner] <= np.flatnonzero(inner)).any() or (t.right[inner] <= np.flatnonzero(inner)).any())):
            raise ValueError("a node points outside its arrays (or back up its tree)")  # a walk must end
        return t


def trees_of(regressor) -> Trees:
    """A fitted scikit-learn HistGradientBoostingRegressor (numeric features, Poisson or squared error)
    as :class:`Trees`."""
    if getattr(regressor, "is_categorical_", None) is not None and np.any(regressor.is_categorical_):
        raise ValueError("categorical features are not supported")
    link = "log" if type(regressor._loss.link).__name__ == "LogLink" else "identity"
    if link == "identity" and type(regressor._loss.link).__name__ != "IdentityLink":
        raise ValueError(f"unsupported link {type(regressor._loss.link).__name__}")
    parts, roots, at = [], [], 0
    for predictors in regressor._predictors:
        nodes = predictors[0].nodes
        roots.append(at)
        parts.append((nodes, at))
        at += len(nodes)

    def cat(field, dtype, shift=False):
        if not parts:
            return np.zeros(0, dtype)
        return np.concatenate([nodes[field].astype(dtype) + off if shift else nodes[field].astype(dtype)
                               for nodes, off in parts])

    leaf = cat("is_leaf", bool)
    left, right = cat("left", np.int64, True), cat("right", np.int64, True)
    left[leaf], right[leaf] = 0, 0
    feature = cat("feature_idx", np.int64)
    feature[leaf] = 0
    threshold = np.nan_to_num(cat("num_threshold", np.float64), nan=0.0, posinf=_BIG, neginf=-_BIG)
    return Trees(float(np.ravel(regressor._baseline_prediction)[0]), np.asarray(roots, np.int64), feature, threshold,
                 cat("missing_go_to_left", bool), left, right, leaf, cat("value", np.float64), link)


# --- the file -------------------------------------------------------------------------------------


def prior_json(model: OrderModel, **meta) -> dict:
    """A fitted :class:`OrderModel` as the prior file's JSON (``meta``: what it was fitted on)."""
    models = {}
    for action in ACTIONS:
        m = model.models[action]
        models[action] = {"constant": float(m)} if isinstance(m, float) else trees_of(m).as_json()
    return {"format": FORMAT, "features": list(FEATURES), "actions": list(ACTIONS), **meta, "models": models}


def write_prior(path: Path, model: OrderModel, **meta) -> str:
    """Write the prior atomically; its sha256 (what the card names)."""
    text = json.dumps(prior_json(model, **meta), separators=(",", ":")) + "\n"
    atomic_write_text(Path(path), text)
    return hashlib.sha256(text.encode()).hexdigest()


def load_prior(path: str | Path, sha256: str | None = None) -> OrderModel:
    """The prior at ``path`` as an :class:`OrderModel` (the same object for the same file state, so its
    predictions stay memoised). ``sha256``: what the card says the file is. :class:`PriorError`, naming
    the file, when it cannot be used."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise PriorError(f"{p}: the review-order prior cannot be read ({exc.strerror or exc}); "
                         "`make prior` rebuilds it") from None
    return _load(str(p), st.st_mtime_ns, st.st_size, sha256)


@lru_cache(maxsize=16)
def _load(path: str, mtime_ns: int, size: int, sha256: str | None) -> OrderModel:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise PriorError(f"{p}: the review-order prior cannot be read ({exc.strerror or exc})") from None
    found = hashlib.sha256(data).hexdigest()
    if sha256 is not None and found != sha256:
        raise PriorError(f"{p}: sha256 {found[:12]}, but its model card names {sha256[:12]}: the file is not the "
                         "prior the card was written with (corrupted, or replaced); `make prior` rebuilds both")
    try:
        doc = json.loads(data)
    except ValueError as exc:
        raise PriorError(f"{p}: not a review-order prior (invalid JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise PriorError(f"{p}: not a review-order prior (format {doc.get('format') if isinstance(doc, dict) else None!r}, "
                         f"expected {FORMAT!r})")
    if doc.get("features") != list(FEATURES) or doc.get("actions") != list(ACTIONS):
        raise PriorError(f"{p}: fitted with features {doc.get('features')} and actions {doc.get('actions')}, but "
                         f"harvest now computes {list(FEATURES)} and {list(ACTIONS)}; `make prior` fits it again")
    models: dict[str, object] = {}
    try:
        for action in ACTIONS:
            m = doc["models"][action]
            models[action] = float(m["constant"]) if "constant" in m else Trees.from_json(m)
    except (KeyError, TypeError, ValueError) as exc:
        raise PriorError(f"{p}: a malformed review-order prior ({type(exc).__name__}: {exc})") from None
    fitted_on = doc.get("fitted_on") or {}
    return OrderModel(models, int(fitted_on.get("frames", 0)), 0.0)


# --- which prior a mission gets --------------------------------------------------------------------


@dataclass(frozen=True)
class Prior:
    """The prior for a mission (``model`` None: none, and ``why`` says so), named by its model's file."""

    name: str
    model: OrderModel | None
    why: str = ""


def recording_model(mission: dict) -> tuple[str | None, str | None]:
    """(sha256, file name) of the model that recorded most of a mission's frames (over its ``runs``; a
    mission without runs: its noted model); (None, None) when no model recorded it (ingested)."""
    counts: dict[tuple, int] = {}
    for run in mission.get("runs") or []:
        model = run.get("model") or {}
        if model.get("sha256"):
            key = (model["sha256"], Path(str(model.get("path") or "")).name or None)
            counts[key] = counts.get(key, 0) + int(run.get("frames") or 0) + 1
    if counts:
        return max(counts, key=counts.get)
    model = mission.get("model") if isinstance(mission.get("model"), dict) else {}
    return model.get("sha256"), Path(str(model.get("path") or "")).name or None


def _cards_in(folder: Path) -> tuple[Path, ...]:
    if not folder.is_dir():
        return ()
    return tuple(sorted(p for p in folder.glob("*.json") if not p.name.endswith(SUFFIX)))


@lru_cache(maxsize=64)
def _card(path: str, mtime_ns: int, size: int) -> dict:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _card_for(sha256: str, folders: list[Path]) -> tuple[Path, dict] | None:
    for folder in folders:
        for card in _cards_in(folder):
            try:
                st = card.stat()
            except OSError:
                continue
            data = _card(str(card), st.st_mtime_ns, st.st_size)
            if data.get("sha256") == sha256:
                return card, data
    return None


def shipped_models() -> Path:
    """The bundled models' folder, by a file in it: for an installed wheel, importlib.resources gives
    the namespace package ``harvest._models`` itself as a MultiplexedPath, whose str is no path."""
    return bundled("models", "README.md").parent


@lru_cache(maxsize=64)
def _warn_once(message: str) -> None:
    log.warning(message)


def prior_for(mission: dict, folders: list[Path] | None = None) -> Prior:
    """The prior of the model that recorded ``mission`` (see the module docstring); ``folders``: where
    cards are looked for (default: the bundled models, then the recorded weights' folder)."""
    sha, name = recording_model(mission)
    if not sha:
        return Prior("", None, "no model recorded this mission, so it has no prior")
    name = name or f"the model {sha[:12]}"
    if folders is None:
        folders = [shipped_models()]
        model = mission.get("model") if isinstance(mission.get("model"), dict) else {}
        for run in [*(mission.get("runs") or []), {"model": model}]:
            path = (run.get("model") or {}).get("path")
            if path and Path(path).parent.is_dir() and Path(path).parent not in folders:
                folders.append(Path(path).parent)
    found = _card_for(sha, folders)
    if found is None or not isinstance(found[1].get(CARD_KEY), dict):
        return Prior(name, None, f"no prior for {name}")
    card, data = found
    entry = data[CARD_KEY]
    path = card.parent / str(entry.get("file") or prior_path(card).name)
    try:
        return Prior(name, load_prior(path, entry.get("sha256")))
    except PriorError as exc:
        _warn_once(f"{exc} (named by {card}); the review queue orders by the heuristic instead")
        return Prior(name, None, f"the prior of {name} cannot be used: {path.name}, see the log")


__all__ = ["CARD_KEY", "FORMAT", "Prior", "PriorError", "Trees", "load_prior", "prior_for", "prior_json", "prior_path",
           "recording_model", "trees_of", "write_prior"]
