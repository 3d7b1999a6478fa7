"""The threshold classifier as integer graph ops: interval_votes then argmax (seed 002).

What this proves: the op's words equal a literal loop (a wrapping hue interval included),
hand-computed votes, the graph of interval_votes + argmax decides exactly as
`train.threshold_classifier.predict` (an independent implementation), and `check` refuses
shapes, wraps and formats that do not fit.
"""

import numpy as np
import pytest

from toolchain.fixedpoint import engine
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.train import threshold_classifier as tc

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


@pytest.mark.parametrize("seed", range(3))
def test_the_graph_decides_as_the_classifier(seed):
    rng = np.random.default_rng(seed)
    features = ["hue", "saturation", "value", "roundness", "eccentricity", "ratio"]
    values = np.column_stack([rng.integers(0, 360, 400), rng.integers(0, 256, (400, 5))])
    labels = rng.integers(0, 5, 400)
    fitted = tc.fit(values, labels, list("abcde"), features, trim=0.1)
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
