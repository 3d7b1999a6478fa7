"""Seed 002's threshold classifier (toolchain/models/threshold_classifier.py) and how it is learned
(toolchain/train/threshold_classifier.py).

What this proves: intervals are the trimmed range widened by the margin (hand-computed), a
hue interval runs through 0 when the class's hues do (red), the vote and its priority rule
decide samples inside no interval and inside several, the vectorised decision equals a
literal loop, and the table prints in the paper's form.
"""

import numpy as np
import pytest

from toolchain.models import threshold_classifier as tc
from toolchain.train.threshold_classifier import fit_intervals


def test_intervals_by_hand():
    values = np.array([[10, 100], [14, 120], [20, 110], [30, 200], [40, 210], [35, 190]])
    labels = np.array([0, 0, 0, 1, 1, 1])
    fitted = fit_intervals(values, labels, ["a", "b"], ["value", "roundness"], trim=0.0, margin=0.1)
    # class a: value 10..20 widened by round(0.1 x 10) = 1, roundness 100..120 by 2;
    # class b: value 30..40 by 1, roundness 190..210 by 2
    assert fitted.low.tolist() == [[9, 98], [29, 188]] and fitted.high.tolist() == [[21, 122], [41, 212]]
    assert tc.predict(values, fitted).tolist() == labels.tolist()


def test_a_red_hue_interval_runs_through_zero():
    hues = np.array([[350], [355], [2], [10], [358], [5]])
    fitted = fit_intervals(hues, np.zeros(6, int), ["red"], ["hue"], trim=0.0, margin=0.1)
    low, high = int(fitted.low[0, 0]), int(fitted.high[0, 0])
    assert (low, high) == (348, 12)                      # 350..10 is 20 wide: 2 either side
    assert tc.inside(np.array([[355], [0], [12], [180], [347]]), fitted)[:, 0, 0].tolist() == [True, True, True,
                                                                                              False, False]
    assert tc.table(fitted)[1].split()[1:] == ["0~12,", "348~359"]


def test_votes_and_the_priority_rule():
    fitted = tc.Intervals(["a", "b", "c"], ["value", "roundness"], np.array([[0, 0], [5, 50], [0, 60]]),
                          np.array([[10, 40], [15, 90], [10, 90]]))
    samples = np.array([[7, 20],      # only a
                        [7, 70],      # b and c: b comes first
                        [20, 70],     # no class whole: b and c have one vote each, b first
                        [2, 95],      # a and c one vote each (value): a first
                        [12, 55]])    # b whole
    assert tc.votes(samples, fitted).tolist() == [[2, 1, 1], [1, 2, 2], [0, 1, 1], [1, 0, 1], [0, 2, 0]]
    assert tc.predict(samples, fitted).tolist() == [0, 1, 1, 0, 1]


@pytest.mark.parametrize("seed", range(3))
def test_the_decision_equals_a_literal_loop(seed):
    rng = np.random.default_rng(seed)
    features = ["hue", "saturation", "value", "roundness"]
    values = np.column_stack([rng.integers(0, 360, 300), rng.integers(0, 256, (300, 3))])
    labels = rng.integers(0, 4, 300)
    fitted = fit_intervals(values, labels, list("abcd"), features, trim=0.05)
    samples = np.column_stack([rng.integers(0, 360, 200), rng.integers(0, 256, (200, 3))])

    def within(v, lo, hi, hue):
        return (v >= lo or v <= hi) if hue and lo > hi else lo <= v <= hi
    expected = []
    for s in samples:
        counts = [sum(within(int(s[j]), int(fitted.low[c, j]), int(fitted.high[c, j]), features[j] == "hue")
                      for j in range(4)) for c in range(4)]
        best = max(counts)
        expected.append(counts.index(best))
    assert tc.predict(samples, fitted).tolist() == expected


def test_the_table_in_the_papers_form():
    fitted = tc.Intervals(["red_apple"], ["hue", "roundness"], np.array([[300, 189]]), np.array([[15, 205]]))
    lines = tc.table(fitted, {"roundness": 256})
    assert lines[1].split() == ["red_apple", "0~15,", "300~359", "0.738~0.801"]   # 189/256, 205/256
    assert fitted.to_dict()["intervals"]["red_apple"] == {"hue": [300, 15], "roundness": [189, 205]}


# ---- the "nearest" rule and learned bounds ------------------------------------------------------------

def test_nearest_by_hand_in_units_of_width():
    # a: value 0..9 (width 10, weight round(1024/10) = 102), roundness 0..99 (width 100, weight 10)
    # b: value 20..59 (width 40, weight 26), roundness 50..69 (width 20, weight 51)
    fitted = tc.Intervals(["b_kind", "a_kind"], ["value", "roundness"], np.array([[20, 50], [0, 0]]),
                          np.array([[59, 69], [9, 99]]), rule="nearest")
    assert tc.weights(fitted).tolist() == [[26, 51], [102, 10]]
    samples = np.array([[15, 60],    # b: 5 steps below value (5 x 26 = 130); a: 6 above (6 x 102 = 612)
                        [5, 60],     # inside both of a; b: 15 x 26 = 390
                        [12, 80]])   # b: 8 x 26 + 11 x 51 = 769; a: 3 x 102 = 306
    assert tc.distances(samples, fitted).tolist() == [[130, 612], [390, 0], [769, 306]]
    assert tc.predict(samples, fitted).tolist() == [0, 1, 1]


def test_nearest_ties_go_to_the_name_not_the_listed_order():
    # both intervals hold the sample: distance 0 each; "apple" sorts before "pear" in either listing
    for classes in (["pear", "apple"], ["apple", "pear"]):
        fitted = tc.Intervals(classes, ["value"], np.array([[0], [0]]), np.array([[9], [9]]), rule="nearest")
        assert fitted.classes[int(tc.predict(np.array([[4]]), fitted)[0])] == "apple"


def test_hue_distance_goes_the_short_way_round():
    fitted = tc.Intervals(["red", "green"], ["hue"], np.array([[350], [100]]), np.array([[10], [140]]),
                          rule="nearest")
    assert tc.outside(np.array([[20], [340], [5], [200], [359]]), fitted)[:, :, 0].tolist() == \
        [[10, 80], [10, 120], [0, 95], [150, 60], [0, 101]]


@pytest.mark.parametrize("rule", ["nearest", "priority"])
def test_learned_bounds_keep_an_outlier_from_stretching_over_another_class(rule):
    rng = np.random.default_rng(4)
    # two kinds apart in value; kind a also has a few fragments at b's values (an outlier cluster)
    a = np.column_stack([rng.integers(10, 30, 60), rng.integers(100, 140, 60)])
    b = np.column_stack([rng.integers(60, 80, 60), rng.integers(100, 140, 60)])
    fragments = np.column_stack([rng.integers(62, 78, 8), rng.integers(100, 140, 8)])
    values, labels = np.vstack([a, fragments, b]), np.array([0] * 68 + [1] * 60)
    quantile = fit_intervals(values, labels, ["a", "b"], ["value", "roundness"], trim=0.0, margin=0.0, rule=rule)
    learned = fit_intervals(values, labels, ["a", "b"], ["value", "roundness"], trim=0.0, margin=0.0, rule=rule,
                     bounds="learned")
    right = {name: int((tc.predict(values, f) == labels).sum()) for name, f in (("q", quantile), ("l", learned))}
    assert right["l"] > right["q"] + 40 and right["l"] >= 110     # b's rows named b again (the 8 fragments are lost)
    assert tc.inside(b, learned)[:, 0, 0].sum() <= 3              # a's value interval no longer spans b's
    assert (learned.low <= learned.high).all()                    # plain intervals stay intervals


@pytest.mark.parametrize("seed", range(3))
def test_nearest_equals_a_literal_loop_and_ignores_the_listed_order(seed):
    rng = np.random.default_rng(seed)
    features = ["hue", "saturation", "value"]
    values = np.column_stack([rng.integers(0, 360, 300), rng.integers(0, 256, (300, 2))])
    labels = rng.integers(0, 4, 300)
    fitted = fit_intervals(values, labels, list("dbca"), features, trim=0.05, rule="nearest")
    samples = np.column_stack([rng.integers(0, 360, 200), rng.integers(0, 256, (200, 2))])
    w = tc.weights(fitted)

    def steps(v, lo, hi, hue):
        if hue:
            inside = (v >= lo or v <= hi) if lo > hi else lo <= v <= hi
            return 0 if inside else min((lo - v) % 360, (v - hi) % 360)
        return max(lo - v, v - hi, 0)
    expected = []
    for s in samples:
        d = [sum(steps(int(s[j]), int(fitted.low[c, j]), int(fitted.high[c, j]), j == 0) * int(w[c, j])
                 for j in range(3)) for c in range(4)]
        expected.append(min(range(4), key=lambda c: (d[c], fitted.classes[c])))
    assert tc.predict(samples, fitted).tolist() == expected
    order = [2, 0, 3, 1]
    shuffled = tc.Intervals([fitted.classes[i] for i in order], features, fitted.low[order], fitted.high[order],
                            "nearest")
    assert [shuffled.classes[i] for i in tc.predict(samples, shuffled)] == [fitted.classes[i] for i in expected]
