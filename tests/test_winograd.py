"""Integer-exact Winograd F(2x2, 3x3) (toolchain/fixedpoint/winograd.py), the accelerator's conv.

What this proves: U' = G' g G'^T is 4 U in integers (hand-computed tiles, and against the
textbook G with halves in exact fractions); the word lengths the bounds give hold every U', V
and M, and 8-bit weights give 12-bit U'; the Winograd conv2d equals the direct one word for
word and saturation event for event on random layers (odd sizes, every padding, signed and
unsigned inputs of 2 to 12 bits, narrow accumulators that saturate or wrap); registers too
narrow for V or M saturate, are counted, and change the words; the op refuses what has no
F(2x2, 3x3) form.
"""

from fractions import Fraction

import numpy as np
import pytest
import torch

from toolchain.fixedpoint import engine, winograd
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor


def test_transformed_kernels_by_hand():
    corner = np.zeros((1, 1, 3, 3), np.int64)
    corner[0, 0, 0, 0] = 1          # U' = G'[:, 0] G'[:, 0]^T
    assert winograd.transform_weights(corner)[0, 0].tolist() == [[4, 2, 2, 0], [2, 1, 1, 0], [2, 1, 1, 0],
                                                                 [0, 0, 0, 0]]
    ones = np.ones((1, 1, 3, 3), np.int64)      # row sums of G': 2, 3, 1, 2
    assert winograd.transform_weights(ones)[0, 0].tolist() == [[4, 6, 2, 4], [6, 9, 3, 6], [2, 3, 1, 2],
                                                               [4, 6, 2, 4]]


def test_u_prime_is_four_times_the_textbook_transform():
    g = [[Fraction(1), Fraction(0), Fraction(0)], [Fraction(1, 2)] * 3,
         [Fraction(1, 2), Fraction(-1, 2), Fraction(1, 2)], [Fraction(0), Fraction(0), Fraction(1)]]
    rng = np.random.default_rng(0)
    w = rng.integers(-128, 128, (3, 3))
    u = [[sum(g[i][j] * int(w[j][k]) * g[l][k] for j in range(3) for k in range(3)) for l in range(4)]
         for i in range(4)]
    assert winograd.transform_weights(w[None, None])[0, 0].tolist() == [[int(4 * v) for v in row] for row in u]


def test_bounds_give_12_bit_u_for_8_bit_weights():
    extreme = np.full((2, 3, 3, 3), -128, np.int64)
    bits = winograd.bounds(extreme, 128)
    assert bits["u_bits"] == 12 and np.abs(winograd.transform_weights(extreme)).max() == 9 * 128
    assert bits["v_bits"] == 11          # |V| <= 4 * 128 = 512 needs 11 signed bits
    assert bits["m_bits"] == winograd.signed_bits(3 * 9 * 128 * 512)


def conv_graph(x_fmt, shape, weight, bias, acc, pad, algorithm="direct", attrs=None):
    tensors = {"x": Tensor(x_fmt, shape)}
    op = Op("conv", "conv2d", ["x"], "acc", {"weight": "w", "bias": "b"},
            {"stride": 1, "pad": list(pad), **({"algorithm": algorithm} | (attrs or {}) if algorithm != "direct" else {})})
    cout = weight.words.shape[0]
    hout, wout = shape[1] + pad[0] + pad[2] - 2, shape[2] + pad[1] + pad[3] - 2
    tensors["acc"] = Tensor(acc, (cout, hout, wout))
    params = {"w": weight, "b": bias}
    if algorithm == "winograd":
        params["u"] = Param(Fixed(attrs["u_bits"], weight.format.exp), winograd.transform_weights(weight.words))
        op.params["transformed"] = "u"
    graph = IntegerGraph(["x"], ["acc"], tensors, params, [op])
    assert graph.check() is None, graph.check()
    return graph


def random_layer(rng):
    signed = bool(rng.random() < 0.7)
    x_fmt = Fixed(int(rng.integers(2, 13)), int(rng.integers(0, 8)), signed=signed)
    w_fmt = Fixed(int(rng.integers(2, 10)), int(rng.integers(0, 9)))
    cin, cout = int(rng.integers(1, 7)), int(rng.integers(1, 6))
    h, w = int(rng.integers(1, 12)), int(rng.integers(1, 12))
    pad = [int(p) for p in rng.integers(0, 3, 4)]
    if h + pad[0] + pad[2] < 3:
        pad[2] += 3 - (h + pad[0] + pad[2])
    if w + pad[1] + pad[3] < 3:
        pad[3] += 3 - (w + pad[1] + pad[3])
    weight = Param(w_fmt, rng.integers(w_fmt.min_int, w_fmt.max_int + 1, (cout, cin, 3, 3)))
    b_fmt = Fixed(16, x_fmt.exp + w_fmt.exp + int(rng.integers(-2, 3)))
    bias = Param(b_fmt, rng.integers(b_fmt.min_int, b_fmt.max_int + 1, (cout,)))
    acc = Fixed(int(rng.integers(6, 33)), x_fmt.exp + w_fmt.exp, overflow=str(rng.choice(["saturate", "wrap"])),
                rounding=str(rng.choice(["floor", "half_up", "half_even"])))
    x = rng.integers(x_fmt.min_int, x_fmt.max_int + 1, (3, cin, h, w))
    return x_fmt, (cin, h, w), weight, bias, acc, pad, x


@pytest.mark.parametrize("seed", range(40))
def test_winograd_equals_direct_word_for_word(seed):
    rng = np.random.default_rng(seed)
    x_fmt, shape, weight, bias, acc, pad, x = random_layer(rng)
    direct = conv_graph(x_fmt, shape, weight, bias, acc, pad)
    bits = winograd.bounds(weight.words, max(-x_fmt.min_int, x_fmt.max_int))
    fast = conv_graph(x_fmt, shape, weight, bias, acc, pad, "winograd", bits)
    a, b = engine.run(direct, {"x": x}), engine.run(fast, {"x": x})
    assert a.words("acc").tolist() == b.words("acc").tolist()
    assert a.saturated == b.saturated


def test_narrow_transform_registers_saturate_and_are_counted():
    rng = np.random.default_rng(3)
    x_fmt, w_fmt = Fixed(8, 4), Fixed(8, 6)
    weight = Param(w_fmt, rng.integers(-128, 128, (4, 6, 3, 3)))
    bias = Param(Fixed(16, 10), np.zeros(4, np.int64))
    acc = Fixed(32, 10)
    x = rng.integers(-128, 128, (2, 6, 9, 7))
    bits = winograd.bounds(weight.words, 128)
    direct = engine.run(conv_graph(x_fmt, (6, 9, 7), weight, bias, acc, [1, 1, 1, 1]), {"x": x})
    for key, narrow in (("v_bits", 8), ("m_bits", bits["m_bits"] - 6)):
        graph = conv_graph(x_fmt, (6, 9, 7), weight, bias, acc, [1, 1, 1, 1], "winograd", bits | {key: narrow})
        result = engine.run(graph, {"x": x})
        assert result.saturated["acc"] > 0, key
        assert result.words("acc").tolist() != direct.words("acc").tolist(), key


def test_winograd_needs_a_3x3_stride_1_conv():
    w = Param(Fixed(8, 4), np.zeros((2, 2, 1, 1), np.int64))
    graph = IntegerGraph(["x"], ["acc"], {"x": Tensor(Fixed(8, 4), (2, 5, 5)), "acc": Tensor(Fixed(24, 8), (2, 5, 5))},
                         {"w": w, "b": Param(Fixed(16, 8), np.zeros(2, np.int64))},
                         [Op("c", "conv2d", ["x"], "acc", {"weight": "w", "bias": "b"},
                             {"stride": 1, "pad": [0, 0, 0, 0], "algorithm": "winograd", "u_bits": 12, "v_bits": 11,
                              "m_bits": 30})])
    assert "needs a 3x3 kernel and stride 1" in graph.check()
    graph.ops[0].attrs["algorithm"] = "fft"
    assert "is not direct or winograd" in graph.check()


def test_stored_u_prime_must_be_the_transform_of_the_weights():
    rng = np.random.default_rng(2)
    x_fmt, shape, weight, bias, acc, pad, x = random_layer(rng)
    graph = conv_graph(x_fmt, shape, weight, bias, acc, pad, "winograd", winograd.bounds(weight.words, 2048, 512))
    graph.params["u"].words[0, 0, 1, 2] += 1          # one U' word edited (a file changed after export)
    assert "its transformed weights are not G' g G'^T of its weights" in graph.check()
    del graph.ops[0].params["transformed"]
    assert "winograd needs param transformed" in graph.check()


def test_winograd_in_float64_and_int64_alike(monkeypatch):
    from toolchain.fixedpoint import exact
    rng = np.random.default_rng(11)
    x_fmt, shape, weight, bias, acc, pad, x = random_layer(rng)
    bits = winograd.bounds(weight.words, max(-x_fmt.min_int, x_fmt.max_int))
    fast = conv_graph(x_fmt, shape, weight, bias, acc, pad, "winograd", bits)
    expected = engine.run(conv_graph(x_fmt, shape, weight, bias, acc, pad), {"x": x}).words("acc")
    monkeypatch.setattr(exact, "EXACT_FLOAT32", 2 ** 2)
    assert engine.run(fast, {"x": x}).words("acc").tolist() == expected.tolist()
    monkeypatch.setattr(exact, "EXACT_FLOAT64", 2 ** 3)
    assert engine.run(fast, {"x": torch.as_tensor(x)}).words("acc").tolist() == expected.tolist()
