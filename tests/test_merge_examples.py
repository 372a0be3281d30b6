"""The merge filter on the cases of the method and design.md, computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.geometry import paired_overlap
from harvest.merge.filter import candidate_pairs, connected_components, merge_boxes
from harvest.merge.reference import merge_reference

BOAT, SHIP, BUOY, SWIMMER, DROWNING = 0, 1, 2, 3, 4
PROTECTED = (SWIMMER, DROWNING)


def test_cluster_of_five_jittered_boxes_of_three_classes_becomes_one_box_of_the_best_class():
    rng = np.random.default_rng(3)
    obj = np.array([100.0, 200.0, 220.0, 260.0])
    boxes = obj + rng.uniform(-3, 3, size=(5, 4))
    scores = np.array([0.31, 0.12, 0.47, 0.22, 0.18])
    classes = np.array([BOAT, SHIP, SHIP, BUOY, BOAT])
    m = merge_boxes(boxes, scores, classes)
    assert len(m) == 1
    assert m.class_ids[0] == SHIP  # class of the highest-scoring member (0.47)
    assert m.scores[0] == pytest.approx(0.47)
    np.testing.assert_allclose(m.boxes[0], [*boxes[:, :2].min(0), *boxes[:, 2:].max(0)])
    assert m.members[0].tolist() == [0, 1, 2, 3, 4]
    assert m.class_scores[0] == {SHIP: 0.47, BOAT: 0.31, BUOY: 0.22}
    assert list(m.class_scores[0]) == [SHIP, BOAT, BUOY]  # best first
    assert m.disagreement.tolist() == [True]


def test_two_boats_30_px_apart_stay_two():
    boxes = np.array([[100, 100, 200, 150], [230, 100, 330, 150], [101, 99, 199, 151], [231, 101, 329, 149]], float)
    m = merge_boxes(boxes, [0.5, 0.6, 0.4, 0.3], [BOAT] * 4)
    assert len(m) == 2
    assert sorted(map(sorted, (x.tolist() for x in m.members))) == [[0, 2], [1, 3]]


def test_swimmer_inside_boat_box_survives_and_unprotected_does_not():
    boat = [100, 100, 300, 200]
    swimmer = [260, 110, 290, 140]  # wholly inside: IoS = 1
    boxes = np.array([boat, swimmer], float)
    kept = merge_boxes(boxes, [0.6, 0.3], [BOAT, SWIMMER], protected=PROTECTED)
    assert len(kept) == 2
    assert sorted(kept.class_ids.tolist()) == [BOAT, SWIMMER]
    assert kept.guarded.tolist() == [False, True]
    swallowed = merge_boxes(boxes, [0.6, 0.3], [BOAT, SWIMMER])  # no protection: one box
    assert len(swallowed) == 1


def test_swimmer_seen_also_as_boat_keeps_its_box_next_to_the_real_boat():
    """The chain case: the swimmer's boat-labelled twin must not carry it into the boat's box."""
    boat = [100, 100, 300, 200]
    swimmer = [260, 110, 290, 140]
    twin = [261, 111, 290, 141]  # same extent, class boat, scored higher than the swimmer
    boxes = np.array([boat, swimmer, twin], float)
    m = merge_boxes(boxes, [0.6, 0.2, 0.35], [BOAT, SWIMMER, BOAT], protected=PROTECTED)
    assert len(m) == 2
    small = int(np.argmin(m.boxes[:, 2] - m.boxes[:, 0]))
    assert sorted(m.members[small].tolist()) == [1, 2]
    assert m.class_ids[small] == BOAT  # the best member's class, as the rule says ...
    assert m.guarded[small] and m.flagged[small]  # ... but guarded and flagged for review first
    assert m.class_scores[small] == {BOAT: 0.35, SWIMMER: 0.2}


def test_protected_box_merges_with_a_box_of_the_same_extent():
    boxes = np.array([[10, 10, 40, 40], [11, 10, 41, 41]], float)
    m = merge_boxes(boxes, [0.3, 0.4], [SWIMMER, BOAT], protected=PROTECTED)
    assert len(m) == 1 and m.flagged.tolist() == [True]
    assert m.class_ids[0] == BOAT


def test_fragment_inside_a_swimmer_joins_the_swimmer():
    swimmer = [10, 10, 40, 40]
    fragment = [15, 15, 25, 25]  # a small "garbage" box on the swimmer's head
    m = merge_boxes(np.array([swimmer, fragment], float), [0.5, 0.2], [SWIMMER, 5], protected=PROTECTED)
    assert len(m) == 1
    np.testing.assert_array_equal(m.boxes[0], swimmer)
    assert m.class_ids[0] == SWIMMER


def test_two_swimmers_in_one_larger_swimmer_box_merge_protected_does_not_stop_same_class():
    big = [0, 0, 100, 50]
    a, b = [5, 5, 40, 45], [60, 5, 95, 45]
    m = merge_boxes(np.array([big, a, b], float), [0.3, 0.5, 0.4], [SWIMMER] * 3, protected=PROTECTED)
    assert len(m) == 1


def test_unchanged_box_guarded_by_a_grown_swimmer_takes_its_blocked_swimmer_along_in_the_same_round():
    """An unchanged boat B blocks the small swimmer S inside it (B is larger). In round 2, B may join
    the grown swimmer box G' (B is now the smaller), so B is guarded before the round merges, and the
    pair (S, B), two boxes unchanged since round 1, merges in that same round. S also joins the grown
    swimmer box X' that round, so everything is one object. Found by hypothesis: the fast filter used
    to examine only pairs touching a grown box, left (S, B) out and returned G'+B and X'+S apart
    (their boxes never reach the threshold again)."""
    boxes = np.array([
        [-40, 0, 20, 40],      # 0 swimmer G, covers 0.45 of B
        [10, 0, 70, 30],       # 1 swimmer F, covers 0.51 of B
        [12, 10, 18, 30],      # 2 swimmer inside G and F: round 1 joins G, F into G' = [-40, 0, 70, 40]
        [0, 0, 40, 44],        # 3 boat B: G' covers 0.91 of it and is larger
        [30, 38, 38, 44],      # 4 swimmer S inside B (IoS 1, IoU 0.03), only 0.33 of it in G'
        [29, 39, 35, 70],      # 5 swimmer X1, 0.52 of S
        [33, 39, 39, 70],      # 6 swimmer X2, 0.52 of S
        [33.5, 50, 34.5, 60],  # 7 swimmer inside X1 and X2: round 1 joins them into X', 0.83 of S
    ], float)
    classes = np.array([SWIMMER, SWIMMER, SWIMMER, BOAT, SWIMMER, SWIMMER, SWIMMER, SWIMMER])
    scores = np.linspace(0.9, 0.2, 8)
    far = np.array([[1000.0 + 20 * k, 1000, 1010 + 20 * k, 1010] for k in range(70)])  # loners
    for extra in (0, len(far)):  # below the small-set shortcut, and through the grid hash
        b = np.r_[boxes, far[:extra]]
        s, c = np.r_[scores, np.full(extra, 0.1)], np.r_[classes, np.full(extra, BOAT)]
        m = merge_boxes(b, s, c, protected=PROTECTED)
        assert sorted(x.tolist() for x in m.members) == [list(range(8))] + [[8 + k] for k in range(extra)]
        assert m.rounds == 2
        _, _, _, ref = merge_reference(b, s, c, protected=PROTECTED)
        assert sorted(tuple(x.tolist()) for x in m.members) == sorted(ref)


def test_shrunk_hypothesis_case_of_a_blocked_pair_unblocked_by_a_grown_neighbour():
    """The case hypothesis found (176 boxes, shrunk by deleting boxes while it still failed)."""
    boxes = np.array([
        [38.82873940748264, 155.91645306369986, 49.63173113201075, 160.98900256514423],
        [-6.624376898473055, 121.56741378679355, 32.41723901352562, 164.80958656622607],
        [45.59873212717715, 109.96926411685526, 91.11385420280712, 159.36309901453362],
        [-6.18678521691238, 139.23637894747606, 31.874152642657787, 152.81600548519492],
        [20.74461506884394, 130.0371681077759, 61.94641506196909, 153.52872633029145],
        [48.209299048094, 133.88810451390796, 57.52466583656815, 145.71528154390552],
        [19.168061439372817, 135.65268659911996, 63.812058603773345, 160.46459062292817],
        [-11.755453600297582, 130.14035161506158, 53.668460756885565, 151.97519577115267],
    ])
    scores = np.array([0.5, 0.1, 0.25, 0.1, 0.5, 0.25, 0.5, 0.25])
    classes = np.array([4, 3, 3, 0, 4, 4, 1, 4])
    m = merge_boxes(boxes, scores, classes, protected=PROTECTED)
    _, _, _, ref = merge_reference(boxes, scores, classes, protected=PROTECTED)
    assert sorted(ref) == [tuple(range(8))]
    assert sorted(tuple(x.tolist()) for x in m.members) == sorted(ref)


def test_growing_creates_a_new_overlap_and_merging_repeats_on_the_grown_box():
    a = [2, 1, 11, 11]  # 9 x 10
    b = [0, 6, 11, 12]  # 11 x 6: IoS(a, b) = 45/66 = 0.68, IoS(b, c) = 42/66 = 0.64
    c = [3, 2, 10, 13]  # 7 x 11: IoS(a, c) = 63/77 = 0.82 -> a and c merge into [2, 1, 11, 13]
    # the grown box covers 9 x 6 = 54 of b's 66: IoS = 0.82, so b joins in a second round
    m = merge_boxes(np.array([a, b, c], float), [0.3, 0.2, 0.1], [0, 1, 2])
    assert len(m) == 1
    assert m.rounds == 2
    np.testing.assert_array_equal(m.boxes[0], [0, 1, 11, 13])
    assert m.class_ids[0] == 0
    # judged against the keeper's original box a, or against c (what a greedy pass does), b stays
    # apart; only the grown box [2, 1, 11, 13] reaches the threshold with it
    a_, b_, c_, grown = (np.array([x], float) for x in (a, b, c, [2, 1, 11, 13]))
    assert paired_overlap(a_, b_, "ios")[0] < 0.8 and paired_overlap(c_, b_, "ios")[0] < 0.8
    assert paired_overlap(grown, b_, "ios")[0] >= 0.8
    assert len(_greedy([a, b, c], [0.3, 0.2, 0.1])) == 2  # a greedy pass leaves b behind


def _greedy(boxes, scores, threshold=0.8):
    """SAHI's greedy_nmm in a few lines: each keeper, in score order, absorbs the boxes overlapping
    its *original* box, so an overlap that only the grown box reaches is never seen."""
    order = np.argsort(scores)[::-1]
    boxes = np.array(boxes, float)
    left, kept = list(order), []
    while left:
        k = left.pop(0)
        keep = boxes[k : k + 1]
        kept.append(k)
        left = [j for j in left if paired_overlap(keep, boxes[j : j + 1], "ios")[0] < threshold]
    return kept


def test_a_box_covered_only_partly_stays_apart():
    a = [0, 0, 10, 10]
    b = [0, 0, 20, 10]  # contains a: one object
    c = [15, 0, 30, 10]  # IoS(c, b) = 5 * 10 / 150 = 0.33 before and after growth
    m = merge_boxes(np.array([a, b, c], float), [0.5, 0.4, 0.3], [0, 0, 0])
    assert len(m) == 2
    d = [0, 0, 30, 10]  # a box over everything makes it one object
    m = merge_boxes(np.array([a, b, c, d], float), [0.5, 0.4, 0.3, 0.2], [0, 0, 0, 0])
    assert len(m) == 1


def test_threshold_is_inclusive_and_metric_both_is_stricter():
    a = [0, 0, 10, 10]
    b = [2, 0, 12, 10]  # inter 80, min area 100: IoS exactly 0.8; both = 80/100 as well
    c = [0, 0, 10, 20]  # contains a: IoS 1.0, both = 100/200 = 0.5
    assert len(merge_boxes(np.array([a, b], float), [0.5, 0.4], [0, 0], threshold=0.8)) == 1
    assert len(merge_boxes(np.array([a, b], float), [0.5, 0.4], [0, 0], threshold=0.81)) == 2
    assert len(merge_boxes(np.array([a, c], float), [0.5, 0.4], [0, 0], metric="ios")) == 1
    assert len(merge_boxes(np.array([a, c], float), [0.5, 0.4], [0, 0], metric="both")) == 2
    assert len(merge_boxes(np.array([a, c], float), [0.5, 0.4], [0, 0], metric="both", threshold=0.5)) == 1


def test_empty_input_gives_empty_output():
    m = merge_boxes(np.zeros((0, 4)), [], [])
    assert len(m) == 0
    assert m.boxes.shape == (0, 4) and m.scores.shape == (0,) and m.class_ids.shape == (0,)
    assert m.members == [] and m.class_scores == []
    assert len(merge_boxes([], [], [])) == 0


def test_single_box_and_touching_boxes():
    m = merge_boxes([[1, 2, 3, 4]], [0.5], [2])
    assert len(m) == 1 and m.members[0].tolist() == [0]
    touching = merge_boxes([[0, 0, 10, 10], [10, 0, 20, 10]], [0.5, 0.4], [0, 0])
    assert len(touching) == 2


def test_identical_boxes_merge_and_degenerate_boxes_stay_alone():
    m = merge_boxes([[0, 0, 10, 10]] * 3, [0.2, 0.9, 0.5], [1, 2, 3])
    assert len(m) == 1 and m.class_ids[0] == 2
    zero = merge_boxes([[0, 0, 10, 10], [5, 5, 5, 8]], [0.2, 0.9], [0, 0])
    assert len(zero) == 2


def test_score_ties_break_by_class_id_whatever_the_order():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10.5]])
    for classes in ([4, 2], [2, 4]):
        m = merge_boxes(boxes, [0.5, 0.5], classes)
        assert m.class_ids.tolist() == [2]


@pytest.mark.parametrize(
    ("boxes", "scores", "classes", "message"),
    [
        ([[0, 0, 1, 1], [0, 0, np.nan, 1]], [0.1, 0.2], [0, 0], "box 1 has a non-finite"),
        ([[0, 0, 1, 1], [0, 0, 1, 1]], [0.1, np.inf], [0, 0], "box 1 has a non-finite"),
        ([[0, 0, 1, 1], [0, 0, 1, 1], [5, 0, 1, 1]], [0.1, 0.2, 0.3], [0, 0, 0], "box 2 has a negative width"),
        ([[0, 0, 1, 1], [0, 3, 1, 1]], [0.1, 0.2], [0, 0], "box 1 has a negative"),
        ([[0, 0, 1, 1]], [0.1, 0.2], [0], "mismatched lengths"),
        ([[0, 0, 1, 1]], [0.1], [0, 1], "mismatched lengths"),
        ([[0, 0, 1, 1], [0, 0, 1, 1]], [0.1, 0.2], [0, 1.5], "class id 1 is not an integer"),
        ([[0, 0, 1]], [0.1], [0], "shape"),
    ],
)
def test_bad_input_raises_value_error_naming_the_index(boxes, scores, classes, message):
    with pytest.raises(ValueError, match=message):
        merge_boxes(np.asarray(boxes, dtype=float), scores, classes)


@pytest.mark.parametrize("threshold", [0, -0.1, 1.01, float("nan")])
def test_threshold_outside_unit_interval_is_refused(threshold):
    with pytest.raises(ValueError, match="threshold"):
        merge_boxes([[0, 0, 1, 1]], [0.5], [0], threshold=threshold)


def test_unknown_metric_is_refused():
    with pytest.raises(ValueError, match="unknown overlap metric"):
        merge_boxes([[0, 0, 1, 1]], [0.5], [0], metric="giou")


def test_candidate_pairs_finds_every_intersecting_pair_once():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 500, size=(400, 2))
    wh = rng.lognormal(2.5, 0.8, size=(400, 2))  # sizes from a few px to large boxes
    boxes = np.c_[xy, xy + wh]
    i, j = candidate_pairs(boxes)
    found = {tuple(sorted(p)) for p in zip(i.tolist(), j.tolist(), strict=True)}
    assert len(found) == len(i)  # no pair twice
    w = np.minimum(boxes[:, None, 2], boxes[None, :, 2]) - np.maximum(boxes[:, None, 0], boxes[None, :, 0])
    h = np.minimum(boxes[:, None, 3], boxes[None, :, 3]) - np.maximum(boxes[:, None, 1], boxes[None, :, 1])
    truth = {(a, b) for a, b in zip(*np.nonzero((w > 0) & (h > 0)), strict=True) if a < b}
    assert found == truth


def test_connected_components_labels_do_not_depend_on_edge_order():
    i = np.array([0, 2, 5, 6])
    j = np.array([1, 3, 6, 7])
    labels = connected_components(9, i, j)
    assert labels.tolist() == [0, 0, 1, 1, 2, 3, 3, 3, 4]
    perm = np.array([3, 1, 0, 2])
    assert connected_components(9, j[perm], i[perm]).tolist() == labels.tolist()
