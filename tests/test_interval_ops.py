"""The threshold classifier as integer graph ops: interval_votes then argmax (seed 002).

What this proves: the op's words equal a literal loop (a wrapping hue interval included),
hand-computed votes, the graph of interval_votes + argmax decides exactly as
`models.threshold_classifier.predict` (an independent implementation), and `check` refuses
shapes, wraps and formats that do not fit.
"""

import numpy as np
import pytest

from toolchain.fixedpoint import engine
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.models import threshold_classifier as tc
from toolchain.train.threshold_classifier import fit_intervals

WORD = Fixed(12, 0, signed=False)


def classifier_graph(low, high, wrap=(0,)):
    classes, features = low.shape
    tensors = {"features": Tensor(WORD, (features,)), "votes": Tensor(Fixed(4, 0, signed=False), (classes,)),
               "class": Tensor(Fixed(4, 0, signed=False), ())}
    params = {"low": Param(WORD, np.asarray(low, np.int64)), "high": Param(WORD, np.asarray(high, np.int64))}
    ops = [Op("vote", "interval_votes", ["features"], "votes", {"low": "low", "high": "high"}, {"wrap": list(wrap)}),
           Op("decide", "argmax", ["votes"], "class", attrs={"ties": "first"})]
    return IntegerGraph(["features"], ["class"], tensors, params, ops)


def test_votes_by_hand_with_a_hue_through_zero():
    # class 0: hue 300..15 (through 0), value 70..105; class 1: hue 70..100, value 125..140
    graph = classifier_graph(np.array([[300, 70], [70, 125]]), np.array([[15, 105], [100, 140]]))
    assert graph.check() is None
    x = np.array([[350, 80], [10, 130], [80, 130], [200, 100], [80, 80]])
    result = engine.run(graph, {"features": x})
    assert result.words("votes").tolist() == [[2, 0], [1, 1], [0, 2], [1, 0], [1, 1]]
    assert result.words("class").tolist() == [0, 0, 1, 0, 0]           # ties: the first class


FEATURES = ["hue", "saturation", "value", "roundness", "eccentricity", "ratio"]


def random_rows(seed):
    """(rng, rows of the six features, labels 0..4): random training rows."""
    rng = np.random.default_rng(seed)
    return rng, np.column_stack([rng.integers(0, 360, 400), rng.integers(0, 256, (400, 5))]), rng.integers(0, 5, 400)


@pytest.mark.parametrize("seed", range(3))
def test_the_graph_decides_as_the_classifier(seed):
    rng, values, labels = random_rows(seed)
    features = FEATURES
    fitted = fit_intervals(values, labels, list("abcde"), features, trim=0.1)
    low, high = np.clip(fitted.low, 0, 4095), np.clip(fitted.high, 0, 4095)
    graph = classifier_graph(low, high)
    samples = np.column_stack([rng.integers(0, 360, 300), rng.integers(0, 256, (300, 5))])
    clipped = tc.Intervals(fitted.classes, features, low, high)
    assert engine.run(graph, {"features": samples}).words("class").tolist() == tc.predict(samples, clipped).tolist()
    literal = [[sum((lo <= v <= hi) if not (j == 0 and lo > hi) else (v >= lo or v <= hi)
                    for j, (v, lo, hi) in enumerate(zip(s, low[c], high[c]))) for c in range(5)] for s in samples]
    assert engine.run(graph, {"features": samples}).words("votes").tolist() == literal


def test_check_refuses_what_does_not_fit():
    graph = classifier_graph(np.zeros((2, 3)), np.ones((2, 3)))
    graph.ops[0].attrs["wrap"] = [5]
    assert "wrap [5] must list feature indices 0..2" in graph.check()
    graph = classifier_graph(np.zeros((2, 3)), np.ones((2, 3)))
    graph.params["high"] = Param(Fixed(8, 0, signed=False), np.ones((2, 3), np.int64))
    assert "they are compared word to word" in graph.check()
    graph = classifier_graph(np.zeros((2, 3)), np.ones((2, 4)))
    assert "must both be (classes, 3)" in graph.check()


def test_the_contract_states_the_votes():
    from toolchain.export import contract
    graph = classifier_graph(np.array([[300, 70], [70, 125]]), np.array([[15, 105], [100, 140]]))
    op = next(o for o in contract.arithmetic(graph)["ops"] if o["op"] == "interval_votes")
    assert (op["classes"], op["features"], op["wrap"]) == (2, 2, [0])
    rows = {name: value for name, value, _ in contract.constants(graph)}
    assert rows["OP_VOTE_CLASSES"] == 2 and rows["OP_VOTE_FEATURES"] == 2 and rows["OP_DECIDE_TIES_FIRST"] == 1


# ---- interval_distance + argmin: the "nearest" rule ----------------------------------------------------

def distance_graph(low, high, weight, ranks, wrap=(0,), period=360):
    classes, features = low.shape
    op = Op("distance", "interval_distance", ["features"], "distances",
            {"low": "low", "high": "high", "weight": "weight", "rank": "rank"}, {"wrap": list(wrap), "period": period})
    tensors = {"features": Tensor(WORD, (features,)), "distances": Tensor(Fixed(40, 0, signed=False), (classes,)),
               "class": Tensor(Fixed(4, 0, signed=False), ())}
    params = {"low": Param(WORD, np.asarray(low, np.int64)), "high": Param(WORD, np.asarray(high, np.int64)),
              "weight": Param(Fixed(11, 0, signed=False), np.asarray(weight, np.int64)),
              "rank": Param(Fixed(4, 0, signed=False), np.asarray(ranks, np.int64))}
    return IntegerGraph(["features"], ["class"], tensors, params, [op, Op("decide", "argmin", ["distances"], "class")])


def literal_keys(samples, low, high, weight, ranks, period=360):
    """The op's words as its text states them, one sample, class and feature at a time."""
    keys = []
    for s in samples:
        row = []
        for c in range(len(low)):
            total = 0
            for f, v in enumerate(s):
                lo, hi = int(low[c][f]), int(high[c][f])
                if f == 0:                         # the wrapping feature
                    inside = (v >= lo or v <= hi) if lo > hi else lo <= v <= hi
                    steps = 0 if inside else min((lo - v) % period, (v - hi) % period)
                else:
                    steps = max(lo - v, v - hi, 0)
                total += steps * int(weight[c][f])
            row.append(total * len(low) + ranks[c])
        keys.append(row)
    return keys


def test_distances_by_hand():
    # class 0: hue 350..10 (through 0), value 0..9; class 1: hue 100..140, value 20..59
    low, high, weight = np.array([[350, 0], [100, 20]]), np.array([[10, 9], [140, 59]]), np.array([[50, 102], [25, 26]])
    graph = distance_graph(low, high, weight, ranks=[1, 0])
    assert graph.check() is None
    x = np.array([[20, 5], [120, 30], [355, 30]])
    # [20, 5]: class 0: hue 10 past 10 -> 10 x 50 = 500, key 500 x 2 + 1; class 1: hue 80 x 25 + value 15 x 26
    # = 2390 -> 4780 + 0
    # [120, 30]: class 0: hue min(230, 110) = 110 x 50 + 21 x 102 = 7642 -> 15285; class 1: 0 -> 0
    # [355, 30]: class 0: 21 x 102 = 2142 -> 4285; class 1: hue min(105, 215) x 25 = 2625 + 0 -> 5250
    result = engine.run(graph, {"features": x})
    assert result.words("distances").tolist() == [[1001, 4780], [15285, 0], [4285, 5250]]
    assert result.words("class").tolist() == [0, 1, 0]


@pytest.mark.parametrize("seed", range(3))
def test_the_distance_graph_decides_as_the_classifier_and_a_literal_loop(seed):
    rng, values, labels = random_rows(seed)
    fitted = fit_intervals(values, labels, list("edcba"), FEATURES, trim=0.1, rule="nearest", top=4095)
    weight, ranks = tc.weights(fitted), [int(r) for r in tc.ranks(fitted.classes)]
    graph = distance_graph(fitted.low, fitted.high, weight, ranks)
    assert graph.check() is None
    samples = np.column_stack([rng.integers(0, 360, 300), rng.integers(0, 4096, (300, 5))])
    result = engine.run(graph, {"features": samples})
    assert result.words("distances").tolist() == literal_keys(samples, fitted.low, fitted.high, weight, ranks)
    assert result.words("class").tolist() == tc.predict(samples, fitted).tolist()


def test_the_fruit_classifier_graph_of_the_nearest_rule_holds_its_largest_key():
    from toolchain.features.fruit_dataset import FEATURES, FrontEnd
    from toolchain.hw import fruit_classifier
    rng = np.random.default_rng(7)
    values = np.column_stack([rng.integers(0, 360, 200), rng.integers(0, 256, (200, 5))])
    fitted = fit_intervals(values, rng.integers(0, 3, 200), ["x", "y", "z"], list(FEATURES), rule="nearest", top=4095)
    graph = fruit_classifier.build_graph(fitted, FrontEnd(), 12)
    worst = np.array([[180, 4095, 4095, 4095, 4095, 4095], [0] * 6])     # as far outside as words go
    result = engine.run(graph, {"features": worst})
    assert int(result.words("distances").max()) <= graph.tensors["distances"].format.max_int
    assert result.words("class").tolist() == tc.predict(worst, fitted).tolist()


def test_check_refuses_a_distance_op_that_does_not_fit():
    low, high, weight = np.zeros((2, 2)), np.ones((2, 2)), np.ones((2, 2))
    graph = distance_graph(low, high, weight, ranks=[0, 0])
    assert "rank must hold 0..1, each once" in graph.check()
    graph = distance_graph(low, high, weight, ranks=[0, 1], period=0)
    assert "period 0 must be a whole number" in graph.check()
    graph = distance_graph(low, high, weight, ranks=[0, 1])
    graph.tensors["distances"] = Tensor(Fixed(8, 0, signed=False), (2,))
    assert "must be unsigned, exponent 0, and hold" in graph.check()


def test_the_contract_states_the_distances():
    from toolchain.export import contract
    graph = distance_graph(np.array([[350, 0], [100, 20]]), np.array([[10, 9], [140, 59]]),
                           np.array([[50, 102], [25, 26]]), ranks=[1, 0])
    op = next(o for o in contract.arithmetic(graph)["ops"] if o["op"] == "interval_distance")
    assert (op["classes"], op["features"], op["wrap"], op["period"], op["rank"]) == (2, 2, [0], 360, "rank")
    rows = {name: value for name, value, _ in contract.constants(graph)}
    assert rows["OP_DISTANCE_PERIOD"] == 360 and rows["OP_DISTANCE_WRAP_MASK"] == 1 and rows["OP_DECIDE_TIES_FIRST"] == 1
