"""Properties of the merge filter over random box sets (hypothesis), checked against its definition."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from harvest.geometry import area, overlap_matrix
from harvest.merge.filter import SAME_EXTENT_IOU, _all_pairs, grid_pairs, merge_boxes
from harvest.merge.reference import merge_reference

PROTECTED = (3, 4)


@st.composite
def box_sets(draw, max_boxes=40, max_clusters=6):
    """Dense clusters of jittered duplicates, boxes wholly inside others, exact copies, loners."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n_clusters = draw(st.integers(0, max_clusters))
    rows = []
    for _ in range(n_clusters):
        cx, cy = rng.uniform(0, 200, 2)
        w, h = rng.uniform(4, 80, 2)
        base = np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])
        for _ in range(int(rng.integers(1, 8))):
            kind = rng.integers(4)
            if kind == 0:  # jittered duplicate
                rows.append(base + rng.normal(0, draw(st.sampled_from([0.5, 2.0, 6.0])), 4))
            elif kind == 1:  # wholly contained part (IoS = 1)
                f = rng.uniform(0.2, 0.9, 2)
                x1 = base[0] + rng.uniform(0, 1 - f[0]) * w
                y1 = base[1] + rng.uniform(0, 1 - f[1]) * h
                rows.append([x1, y1, x1 + f[0] * w, y1 + f[1] * h])
            elif kind == 2:  # exact copy
                rows.append(base.copy())
            else:  # neighbour, touching or near
                dx = rng.uniform(-1.2, 1.2) * w
                rows.append(base + [dx, 0, dx, 0])
    for _ in range(draw(st.integers(0, 6))):
        x, y = rng.uniform(0, 250, 2)
        w, h = rng.uniform(1, 60, 2)
        rows.append([x, y, x + w, y + h])
    rows = rows[:max_boxes]
    boxes = np.array(rows, dtype=np.float64).reshape(-1, 4)
    boxes[:, 2] = np.maximum(boxes[:, 2], boxes[:, 0])
    boxes[:, 3] = np.maximum(boxes[:, 3], boxes[:, 1])
    if draw(st.booleans()):  # round to a coarse grid: many exact ties in coordinates
        boxes = np.round(boxes)
    n = len(boxes)
    score_pool = draw(st.sampled_from(["continuous", "ties"]))
    if score_pool == "ties":
        scores = rng.choice([0.1, 0.25, 0.5], size=n)
    else:
        scores = rng.uniform(0.1, 1.0, size=n)
    classes = rng.integers(0, 6, size=n)
    return boxes, scores, classes


settings_args = dict(
    threshold=st.sampled_from([0.5, 0.8, 0.95, 1.0]),
    metric=st.sampled_from(["ios", "both", "iou"]),
    protected=st.sampled_from([(), PROTECTED]),
)


def _as_set(m):
    return sorted(
        (tuple(b), float(s), int(c)) for b, s, c in zip(m.boxes.tolist(), m.scores, m.class_ids, strict=True)
    )


@given(data=box_sets(), perm_seed=st.integers(0, 2**32 - 1), **settings_args)
def test_any_permutation_gives_the_same_output(data, perm_seed, threshold, metric, protected):
    boxes, scores, classes = data
    perm = np.random.default_rng(perm_seed).permutation(len(boxes))
    a = merge_boxes(boxes, scores, classes, threshold=threshold, metric=metric, protected=protected)
    b = merge_boxes(boxes[perm], scores[perm], classes[perm], threshold=threshold, metric=metric, protected=protected)
    # canonical row order: identical arrays, not only the same set
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(a.scores, b.scores)
    np.testing.assert_array_equal(a.class_ids, b.class_ids)
    np.testing.assert_array_equal(a.guarded, b.guarded)
    members_a = [sorted(x.tolist()) for x in a.members]
    members_b = [sorted(perm[x].tolist()) for x in b.members]
    assert members_a == members_b


@given(data=box_sets(), **settings_args)
def test_members_partition_the_input_and_boxes_enclose_exactly_their_members(data, threshold, metric, protected):
    boxes, scores, classes = data
    m = merge_boxes(boxes, scores, classes, threshold=threshold, metric=metric, protected=protected)
    assert len(m) <= len(boxes)
    everything = np.sort(np.concatenate(m.members)) if len(m) else np.zeros(0, int)
    np.testing.assert_array_equal(everything, np.arange(len(boxes)))
    for k, members in enumerate(m.members):
        mb = boxes[members]
        np.testing.assert_array_equal(m.boxes[k], [*mb[:, :2].min(0), *mb[:, 2:].max(0)])
        assert m.scores[k] == scores[members].max()
        best = min(members.tolist(), key=lambda i: (-scores[i], classes[i]))
        assert m.class_ids[k] == classes[best]
        expected = {}
        for i in members.tolist():
            expected[int(classes[i])] = max(expected.get(int(classes[i]), 0.0), float(scores[i]))
        assert m.class_scores[k] == expected
        assert m.guarded[k] == bool(np.isin(classes[members], protected).any())
        assert m.owner[members].tolist() == [k] * len(members)


@given(data=box_sets(), **settings_args)
def test_no_two_output_boxes_reach_the_threshold_unless_protection_forbids(data, threshold, metric, protected):
    boxes, scores, classes = data
    m = merge_boxes(boxes, scores, classes, threshold=threshold, metric=metric, protected=protected)
    ov = overlap_matrix(m.boxes, m.boxes, metric)
    iou = overlap_matrix(m.boxes, m.boxes, "iou")
    areas = area(m.boxes)
    np.fill_diagonal(ov, 0)
    for a, b in zip(*np.nonzero(ov >= threshold), strict=True):
        # the only pairs left: a guarded box next to a larger unguarded one of another extent
        assert m.guarded[a] != m.guarded[b], (m.boxes[a], m.boxes[b])
        g, u = (a, b) if m.guarded[a] else (b, a)
        assert areas[u] > areas[g]
        assert iou[a, b] < SAME_EXTENT_IOU


@given(data=box_sets(), **settings_args)
def test_merging_the_output_again_changes_nothing(data, threshold, metric, protected):
    boxes, scores, classes = data
    m = merge_boxes(boxes, scores, classes, threshold=threshold, metric=metric, protected=protected)
    again = merge_boxes(m.boxes, m.scores, m.class_ids, threshold=threshold, metric=metric, protected=protected)
    winner_protected = np.isin(m.class_ids, protected)
    if np.array_equal(winner_protected, m.guarded):
        # the class ids say everything the guard knew: an exact fixed point
        assert _as_set(again) == _as_set(m)
        assert again.rounds == 0
    else:
        # a guarded box won by an unprotected class: its ids alone no longer say a swimmer is inside;
        # re-merging may then treat it as the class it won, and only such boxes may change
        for members in again.members:
            if len(members) > 1:
                assert (winner_protected[members] != m.guarded[members]).any()


@given(data=box_sets(), **settings_args)
def test_fast_filter_equals_the_plain_reference(data, threshold, metric, protected):
    boxes, scores, classes = data
    m = merge_boxes(boxes, scores, classes, threshold=threshold, metric=metric, protected=protected)
    rb, rs, rc, rmembers = merge_reference(
        boxes, scores, classes, threshold=threshold, metric=metric, protected=protected
    )
    assert sorted(tuple(x.tolist()) for x in m.members) == sorted(rmembers)
    ref = sorted((tuple(b), float(s), int(c)) for b, s, c in zip(rb.tolist(), rs, rc, strict=True))
    assert _as_set(m) == ref


@given(data=box_sets(), exponent=st.integers(-12, 12))
def test_output_does_not_depend_on_units(data, exponent):
    """Pixels or normalised coordinates: the same objects, since every overlap is a ratio of areas.

    Scaling by a power of two is exact in floating point, so the outputs must agree exactly.
    """
    boxes, scores, classes = data
    scale = 2.0**exponent
    a = merge_boxes(boxes, scores, classes, protected=PROTECTED)
    b = merge_boxes(boxes * scale, scores, classes, protected=PROTECTED)
    assert sorted(tuple(x.tolist()) for x in a.members) == sorted(tuple(x.tolist()) for x in b.members)
    np.testing.assert_array_equal(a.boxes * scale, b.boxes)


@given(data=box_sets(max_boxes=400, max_clusters=60), use_active=st.booleans())
def test_grid_hash_finds_exactly_the_intersecting_pairs(data, use_active):
    boxes, _, _ = data
    active = (np.arange(len(boxes)) % 3 == 0) if use_active else None
    grid = {tuple(sorted(p)) for p in zip(*grid_pairs(boxes, active), strict=True)}
    brute = {tuple(sorted(p)) for p in zip(*_all_pairs(boxes, active), strict=True)}
    assert grid == brute


@given(data=box_sets(max_boxes=300, max_clusters=50), protected=st.sampled_from([(), PROTECTED]))
def test_fast_filter_equals_the_reference_on_larger_scenes(data, protected):
    """Above the small-set shortcut the grid hash finds the pairs; the result must not change."""
    boxes, scores, classes = data
    m = merge_boxes(boxes, scores, classes, protected=protected)
    _, _, _, rmembers = merge_reference(boxes, scores, classes, protected=protected)
    assert sorted(tuple(x.tolist()) for x in m.members) == sorted(rmembers)


@given(data=box_sets(max_boxes=120, max_clusters=20), n_groups=st.integers(1, 5), seed=st.integers(0, 1000),
       protected=st.sampled_from([(), PROTECTED]))
def test_groups_merge_as_if_each_were_merged_alone(data, n_groups, seed, protected):
    """One call for a batch of frames gives what one call per frame gives."""
    boxes, scores, classes = data
    groups = np.random.default_rng(seed).integers(0, n_groups, len(boxes))
    together = merge_boxes(boxes, scores, classes, protected=protected, groups=groups)
    expected = []
    for g in range(n_groups):
        idx = np.flatnonzero(groups == g)
        alone = merge_boxes(boxes[idx], scores[idx], classes[idx], protected=protected)
        expected += [tuple(idx[m].tolist()) for m in alone.members]
    assert sorted(tuple(m.tolist()) for m in together.members) == sorted(expected)
    assert all(len(set(groups[m].tolist())) == 1 for m in together.members)
    np.testing.assert_array_equal(together.groups, [groups[m[0]] for m in together.members])
    assert (np.diff(together.groups) >= 0).all()  # rows ordered by group
