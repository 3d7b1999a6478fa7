"""Seed 002's threshold classifier (toolchain/train/threshold_classifier.py).

What this proves: intervals are the trimmed range widened by the margin (hand-computed), a
hue interval runs through 0 when the class's hues do (red), the vote and its priority rule
decide samples inside no interval and inside several, the vectorised decision equals a
literal loop, and the table prints in the paper's form.
"""

import numpy as np
import pytest

from toolchain.train import threshold_classifier as tc


def test_intervals_by_hand():
    values = np.array([[10, 100], [14, 120], [20, 110], [30, 200], [40, 210], [35, 190]])
    labels = np.array([0, 0, 0, 1, 1, 1])
    fitted = tc.fit(values, labels, ["a", "b"], ["value", "roundness"], trim=0.0, margin=0.1)
    # class a: value 10..20 widened by round(0.1 x 10) = 1, roundness 100..120 by 2;
    # class b: value 30..40 by 1, roundness 190..210 by 2
    assert fitted.low.tolist() == [[9, 98], [29, 188]] and fitted.high.tolist() == [[21, 122], [41, 212]]
    assert tc.predict(values, fitted).tolist() == labels.tolist()


def test_a_red_hue_interval_runs_through_zero():
    hues = np.array([[350], [355], [2], [10], [358], [5]])
    fitted = tc.fit(hues, np.zeros(6, int), ["red"], ["hue"], trim=0.0, margin=0.1)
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
    fitted = tc.fit(values, labels, list("abcd"), features, trim=0.05)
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
