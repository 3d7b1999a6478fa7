"""The CNN's integer ops (conv2d, leaky, maxpool, upsample, concat) in the integer graph.

What this proves: the engine's fast kernels compute exactly the integer semantics that
each op's module in `toolchain/fixedpoint/ops/` states, word for word and saturation event
for event, against the op's slow literal reference written from that text alone (nested Python loops
over output positions, Python ints, no torch): on random layers of odd sizes, kernels 1 and
3, strides 1 and 2, asymmetric padding, every rounding and overflow, narrow accumulators that
do saturate or wrap, signed and unsigned words, and in each of the engine's exact types
(float32, float64, int64). Hand-computed words pin the meaning down (a 3x3 conv with pad 1,
leaky 13/128, Darknet's size-2 stride-1 pool, upsample), onnxruntime's QLinearConv and
ConvInteger agree with a quantized conv word for word, a chained graph equals the chained
references, and `IntegerGraph.check` refuses shapes and formats that do not fit.
"""


import numpy as np
import pytest
import torch

from literal_reference import ref_concat, ref_conv2d, ref_leaky, ref_maxpool, ref_requantize, ref_upsample

from toolchain.errors import UserError
from toolchain.fixedpoint import engine, exact
from toolchain.fixedpoint.ops.leaky import leaky_slope
from toolchain.fixedpoint.format import OVERFLOWS, ROUNDINGS, Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor


# -- building graphs -------------------------------------------------------------------------

def words_of(fmt: Fixed, rng, shape) -> np.ndarray:
    words = rng.integers(fmt.min_int, fmt.max_int + 1, shape).astype(np.int64)
    flat = words.reshape(-1)
    flat[:2] = [fmt.min_int, fmt.max_int][:flat.size]       # the extremes, always
    return words


def one_op_graph(op: Op, in_tensors: dict, out: Tensor, params=None) -> IntegerGraph:
    graph = IntegerGraph(list(in_tensors), [op.output], {**in_tensors, op.output: out}, params or {}, [op])
    assert graph.check() is None, graph.check()
    return graph


def mode(rng):
    return dict(rounding=str(rng.choice(ROUNDINGS)), overflow=str(rng.choice(OVERFLOWS)))


def conv_graph(x_fmt, x_shape, weight, bias, acc, stride, pad):
    cout, _, k, _ = weight.words.shape
    _, h, w = x_shape
    out_shape = (cout, (h + pad[0] + pad[2] - k) // stride + 1, (w + pad[1] + pad[3] - k) // stride + 1)
    op = Op("conv", "conv2d", ["x"], "acc", {"weight": "w", "bias": "b"}, {"stride": stride, "pad": list(pad)})
    return one_op_graph(op, {"x": Tensor(x_fmt, x_shape)}, Tensor(acc, out_shape), {"w": weight, "b": bias})


def random_conv(rng, x_bits=(2, 11), w_bits=(2, 11), acc_bits=(4, 27)):
    cin, cout, k, stride = int(rng.integers(1, 4)), int(rng.integers(1, 5)), int(rng.choice([1, 3])), int(rng.choice([1, 2]))
    h, w = [(7, 5), (13, 13), (5, 7), (4, 9), (3, 3)][int(rng.integers(0, 5))]
    pad = [int(p) for p in rng.integers(0, 3, 4)]
    x_fmt = Fixed(int(rng.integers(*x_bits)), int(rng.integers(-3, 8)), signed=bool(rng.random() < 0.7))
    w_fmt = Fixed(int(rng.integers(*w_bits)), int(rng.integers(-3, 10)), **mode(rng))
    b_fmt = Fixed(int(rng.integers(2, 19)), int(rng.integers(-4, 16)), **mode(rng))
    acc = Fixed(int(rng.integers(*acc_bits)), x_fmt.exp + w_fmt.exp, bool(rng.random() < 0.8), **mode(rng))
    weight = Param(w_fmt, words_of(w_fmt, rng, (cout, cin, k, k)))
    bias = Param(b_fmt, words_of(b_fmt, rng, (cout,)))
    return conv_graph(x_fmt, (cin, h, w), weight, bias, acc, stride, pad)


def run_conv_against_reference(graph, rng, n=3):
    x_fmt = graph.tensors["x"].format
    x = words_of(x_fmt, rng, (n,) + graph.tensors["x"].shape)
    result = engine.run(graph, {"x": x}, chunk=2)                 # two chunks
    op = graph.ops[0]
    expected, events = ref_conv2d(x.tolist(), graph.params["w"], graph.params["b"], graph.tensors["acc"].format,
                                  op.attrs["stride"], op.attrs["pad"])
    assert result.words("acc").tolist() == expected
    assert result.saturated["acc"] == events
    return result, events


# -- conv2d ----------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", range(40))
def test_conv2d_equals_the_literal_reference_on_random_layers(seed):
    run_conv_against_reference(random_conv(np.random.default_rng(seed)), np.random.default_rng(1000 + seed))


def test_narrow_conv_accumulators_saturate_and_wrap_as_the_reference_counts():
    rng = np.random.default_rng(7)
    seen = {"saturate": 0, "wrap": 0}
    for seed in range(12):
        graph = random_conv(np.random.default_rng(seed), x_bits=(6, 9), w_bits=(6, 9), acc_bits=(6, 11))
        for overflow in OVERFLOWS:
            graph.tensors["acc"].format = graph.tensors["acc"].format.with_(overflow=overflow)
            _, events = run_conv_against_reference(graph, rng)
            seen[overflow] += events
    assert seen["saturate"] > 100 and seen["wrap"] > 100          # the narrow words did overflow


@pytest.mark.parametrize("path, x_bits, w_bits, acc_bits", [
    ("float32", (3, 5), (3, 5), (20, 27)),
    ("float64", (14, 17), (12, 15), (40, 48)),
    ("int64", (28, 29), (28, 29), (61, 63)),          # every product past 2^53, no monkeypatch
])
@pytest.mark.parametrize("seed", range(4))
def test_conv2d_in_each_exact_type(path, x_bits, w_bits, acc_bits, seed):
    graph = random_conv(np.random.default_rng(seed), x_bits, w_bits, acc_bits)
    result, _ = run_conv_against_reference(graph, np.random.default_rng(seed + 50))
    assert result.values["acc"].dtype == getattr(torch, path)


@pytest.mark.parametrize("seed", range(0, 40, 4))
def test_conv2d_forced_to_int64_equals_the_reference(seed, monkeypatch):
    monkeypatch.setattr(exact, "EXACT_FLOAT32", 2 ** 4)
    monkeypatch.setattr(exact, "EXACT_FLOAT64", 2 ** 5)
    result, _ = run_conv_against_reference(random_conv(np.random.default_rng(seed)), np.random.default_rng(seed + 9))
    assert result.values["acc"].dtype == torch.int64


def test_conv2d_with_a_batch_of_16_or_more():
    """Large batches are where PyTorch could pick NNPACK (inexact Winograd); still exact."""
    graph = random_conv(np.random.default_rng(3), x_bits=(8, 9), w_bits=(8, 9), acc_bits=(26, 27))
    run_conv_against_reference(graph, np.random.default_rng(4), n=20)


def test_conv2d_by_hand():
    """One channel, 3x3 input, 3x3 kernel, pad 1, stride 1: y[oy,ox] = x[oy-1,ox-1] + 2 x[oy,ox]
    - x[oy+1,ox+1] + preload; outside positions are 0. The bias 5 at exp 1 (2.5) pre-loads into
    the exp-0 accumulator half up: (5 + 1) >> 1 = 3."""
    x = np.array([[[[1, 2, 3], [4, 5, 6], [7, 8, 9]]]])
    weight = Param(Fixed(4, 0), np.array([[[[1, 0, 0], [0, 2, 0], [0, 0, -1]]]]))
    bias = Param(Fixed(8, 1), np.array([5]))
    # (0,0): 0 + 2 - 5 + 3 = 0      (0,1): 0 + 4 - 6 + 3 = 1      (0,2): 0 + 6 - 0 + 3 = 9
    # (1,0): 0 + 8 - 8 + 3 = 3      (1,1): 1 + 10 - 9 + 3 = 5     (1,2): 2 + 12 - 0 + 3 = 17
    # (2,0): 0 + 14 - 0 + 3 = 17    (2,1): 4 + 16 - 0 + 3 = 23    (2,2): 5 + 18 - 0 + 3 = 26
    wide = conv_graph(Fixed(5, 0), (1, 3, 3), weight, bias, Fixed(8, 0), 1, [1, 1, 1, 1])
    result = engine.run(wide, {"x": x})
    assert result.words("acc")[0, 0].tolist() == [[0, 1, 9], [3, 5, 17], [17, 23, 26]]
    assert result.saturated["acc"] == 0
    # a 5-bit accumulator (-16..15): the exact sums 17, 17, 23, 26 overflow once, at the end
    narrow = conv_graph(Fixed(5, 0), (1, 3, 3), weight, bias, Fixed(5, 0), 1, [1, 1, 1, 1])
    result = engine.run(narrow, {"x": x})
    assert result.words("acc")[0, 0].tolist() == [[0, 1, 9], [3, 5, 15], [15, 15, 15]]
    assert result.saturated["acc"] == 4
    narrow.tensors["acc"].format = Fixed(5, 0, overflow="wrap")      # 17 - 32, 23 - 32, 26 - 32
    result = engine.run(narrow, {"x": x})
    assert result.words("acc")[0, 0].tolist() == [[0, 1, 9], [3, 5, -15], [-15, -9, -6]]
    assert result.saturated["acc"] == 4
    # stride 2 picks (0,0), (0,2), (2,0), (2,2) of the wide result
    strided = conv_graph(Fixed(5, 0), (1, 3, 3), weight, bias, Fixed(8, 0), 2, [1, 1, 1, 1])
    assert engine.run(strided, {"x": x}).words("acc")[0, 0].tolist() == [[0, 9], [17, 26]]


# -- leaky -----------------------------------------------------------------------------------

def leaky_graph(x_fmt, shape, m, s, out_fmt):
    op = Op("act", "leaky", ["x"], "y", attrs={"multiplier": m, "shift": s})
    return one_op_graph(op, {"x": Tensor(x_fmt, shape)}, Tensor(out_fmt, shape))


def test_leaky_slope_picks_the_nearest_fraction():
    assert leaky_slope(0.1, 4) == (13, 7)          # 13/128 = 0.1015625
    assert leaky_slope(0.1, 8) == (205, 11)        # 205/2048 = 0.10009765625
    assert leaky_slope(0.5, 8) == (1, 1)           # in lowest terms
    assert leaky_slope(0.0, 8) == (0, 0)
    assert leaky_slope(1.0, 3) == (1, 0)
    with pytest.raises(ValueError):
        leaky_slope(-0.1, 8)


def test_leaky_by_hand():
    """Slope 13/128, x at exp 4 into exp 4: t = x * 128 (x >= 0) or x * 13 (x < 0) at exp 11,
    then shifted right by 7 with the output's rounding."""
    x = np.array([-100, 100, -5, -64, -192, 0, -1, 127, -128]).reshape(1, 1, 1, 9)
    expected = {
        # -1300/128 = -10.15625; 12800/128 = 100; -65/128 = -0.5078; -832/128 = -6.5;
        # -2496/128 = -19.5; 0; -13/128 = -0.1016; 127; -1664/128 = -13
        "half_up":     [-10, 100, -1, -6, -19, 0, 0, 127, -13],
        "half_even":   [-10, 100, -1, -6, -20, 0, 0, 127, -13],
        "floor":       [-11, 100, -1, -7, -20, 0, -1, 127, -13],
        "toward_zero": [-10, 100, 0, -6, -19, 0, 0, 127, -13],
    }
    for rounding, words in expected.items():
        graph = leaky_graph(Fixed(8, 4), (1, 1, 9), 13, 7, Fixed(8, 4, rounding=rounding))
        result = engine.run(graph, {"x": x})
        assert result.words("y")[0, 0, 0].tolist() == words, rounding
        assert result.saturated["y"] == 0
    # into exp 5 (one more fraction bit): 100 -> 200 saturates at 127, 127 -> 254 too; -128 * 13 / 64 = -26
    graph = leaky_graph(Fixed(8, 4), (1, 1, 9), 13, 7, Fixed(8, 5))
    result = engine.run(graph, {"x": x})
    assert result.words("y")[0, 0, 0].tolist() == [-20, 127, -1, -13, -39, 0, 0, 127, -26]
    assert result.saturated["y"] == 2


@pytest.mark.parametrize("seed", range(30))
def test_leaky_equals_the_literal_reference(seed):
    rng = np.random.default_rng(seed)
    x_fmt = Fixed(int(rng.integers(2, 17)), int(rng.integers(-3, 9)), signed=bool(rng.random() < 0.8))
    if rng.random() < 0.5:
        m, s = leaky_slope(float(rng.uniform(0, 0.5)), int(rng.integers(3, 12)))
    else:
        m, s = int(rng.integers(-20, 300)), int(rng.integers(0, 13))
    out = Fixed(int(rng.integers(2, 17)), x_fmt.exp + s - int(rng.integers(-3, 12)),
                signed=bool(rng.random() < 0.85), **mode(rng))
    shape = [(2, 7, 5), (1, 13, 13), (3, 4, 9)][seed % 3]
    graph = leaky_graph(x_fmt, shape, m, s, out)
    x = words_of(x_fmt, rng, (3,) + shape)
    result = engine.run(graph, {"x": x}, chunk=2)
    expected, events = ref_leaky(x.tolist(), x_fmt, m, s, out)
    assert result.words("y").tolist() == expected
    assert result.saturated["y"] == events


@pytest.mark.parametrize("seed", range(0, 30, 5))
def test_leaky_forced_to_int64_and_wide_words(seed, monkeypatch):
    rng = np.random.default_rng(seed)
    if seed % 2:
        monkeypatch.setattr(exact, "EXACT_FLOAT32", 2 ** 4)
        monkeypatch.setattr(exact, "EXACT_FLOAT64", 2 ** 5)
        x_fmt = Fixed(10, 3)
    else:
        x_fmt = Fixed(46, 12)                  # a true bound past 2^53: 2^45 * 2^11
    m, s = 205, 11
    out = Fixed(int(rng.integers(8, 45)), x_fmt.exp + s - int(rng.integers(0, 14)), **mode(rng))
    graph = leaky_graph(x_fmt, (2, 5, 7), m, s, out)
    x = words_of(x_fmt, rng, (3, 2, 5, 7))
    result = engine.run(graph, {"x": x})
    expected, events = ref_leaky(x.tolist(), x_fmt, m, s, out)
    assert result.values["y"].dtype == torch.int64
    assert result.words("y").tolist() == expected and result.saturated["y"] == events


# -- maxpool, upsample, concat ---------------------------------------------------------------

def pool_graph(fmt, shape, size, stride, pad):
    c, h, w = shape
    out = (c, (h + pad[0] + pad[2] - size) // stride + 1, (w + pad[1] + pad[3] - size) // stride + 1)
    op = Op("pool", "maxpool", ["x"], "y", attrs={"size": size, "stride": stride, "pad": list(pad)})
    return one_op_graph(op, {"x": Tensor(fmt, shape)}, Tensor(fmt, out))


def test_darknet_maxpools_by_hand():
    """Size 2 stride 1, padded bottom/right by one (Darknet: padding = size - 1, offset -padding/2 = 0):
    3x3 in, 3x3 out; padded positions are ignored, so an all-negative corner stays negative."""
    x = np.array([[[[-5, 2, -3], [4, -1, -6], [-7, -8, -9]]]])
    # (0,0) max(-5,2,4,-1) = 4   (0,1) max(2,-3,-1,-6) = 2   (0,2) max(-3,-6) = -3
    # (1,0) max(4,-1,-7,-8) = 4  (1,1) max(-1,-6,-8,-9) = -1 (1,2) max(-6,-9) = -6
    # (2,0) max(-7,-8) = -7      (2,1) max(-8,-9) = -8       (2,2) -9
    graph = pool_graph(Fixed(5, 2), (1, 3, 3), 2, 1, [0, 0, 1, 1])
    assert engine.run(graph, {"x": x}).words("y")[0, 0].tolist() == [[4, 2, -3], [4, -1, -6], [-7, -8, -9]]
    # 2x2 stride 2 with Darknet's padding on an odd size: (3 + 1 - 2) // 2 + 1 = 2
    graph = pool_graph(Fixed(5, 2), (1, 3, 3), 2, 2, [0, 0, 1, 1])
    assert engine.run(graph, {"x": x}).words("y")[0, 0].tolist() == [[4, -3], [-7, -9]]
    # the usual 2x2 stride 2 on 4x4
    x4 = np.arange(16).reshape(1, 1, 4, 4) * np.array([1, -1, 1, -1])
    graph = pool_graph(Fixed(6, 0), (1, 4, 4), 2, 2, [0, 0, 0, 0])
    # rows [0,-1,2,-3], [4,-5,6,-7], [8,-9,10,-11], [12,-13,14,-15]
    assert engine.run(graph, {"x": x4}).words("y")[0, 0].tolist() == [[4, 6], [12, 14]]


@pytest.mark.parametrize("forced", [False, True])
@pytest.mark.parametrize("seed", range(16))
def test_maxpool_equals_the_literal_reference(seed, forced, monkeypatch):
    if forced:
        monkeypatch.setattr(exact, "EXACT_FLOAT32", 2 ** 2)
        monkeypatch.setattr(exact, "EXACT_FLOAT64", 2 ** 3)
    rng = np.random.default_rng(seed)
    size, stride = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    pad = [int(p) for p in rng.integers(0, size, 4)]
    fmt = Fixed(int(rng.integers(2, 30)), int(rng.integers(-2, 8)), signed=bool(rng.random() < 0.7))
    shape = [(2, 7, 5), (1, 13, 13), (3, 4, 9), (2, 3, 3)][seed % 4]
    shape = (shape[0], max(shape[1], size), max(shape[2], size))
    graph = pool_graph(fmt, shape, size, stride, pad)
    x = words_of(fmt, rng, (3,) + shape)
    result = engine.run(graph, {"x": x})
    assert result.words("y").tolist() == ref_maxpool(x.tolist(), size, stride, pad)
    assert result.saturated["y"] == 0
    if forced:
        assert result.values["y"].dtype == torch.int64


def test_upsample_by_hand_and_against_the_reference():
    op = Op("up", "upsample", ["x"], "y", attrs={"stride": 2})
    graph = one_op_graph(op, {"x": Tensor(Fixed(4, 1), (1, 2, 2))}, Tensor(Fixed(4, 1), (1, 4, 4)))
    result = engine.run(graph, {"x": np.array([[[[1, 2], [3, -4]]]])})
    assert result.words("y")[0, 0].tolist() == [[1, 1, 2, 2], [1, 1, 2, 2], [3, 3, -4, -4], [3, 3, -4, -4]]
    rng = np.random.default_rng(0)
    for stride, shape in ((1, (2, 3, 3)), (2, (3, 7, 5)), (3, (1, 5, 4))):
        fmt = Fixed(9, 3, signed=bool(stride % 2))
        op = Op("up", "upsample", ["x"], "y", attrs={"stride": stride})
        graph = one_op_graph(op, {"x": Tensor(fmt, shape)}, Tensor(fmt, (shape[0], shape[1] * stride, shape[2] * stride)))
        x = words_of(fmt, rng, (2,) + shape)
        assert engine.run(graph, {"x": x}).words("y").tolist() == ref_upsample(x.tolist(), stride)


def test_concat_against_the_reference():
    rng = np.random.default_rng(1)
    fmt = Fixed(8, 5)
    shapes = {"a": (2, 5, 7), "b": (1, 5, 7), "c": (3, 5, 7)}
    op = Op("route", "concat", ["a", "b", "c"], "y")
    graph = one_op_graph(op, {n: Tensor(fmt, s) for n, s in shapes.items()}, Tensor(fmt, (6, 5, 7)))
    xs = {n: words_of(fmt, rng, (3,) + s) for n, s in shapes.items()}
    assert engine.run(graph, xs).words("y").tolist() == ref_concat(*(xs[n].tolist() for n in "abc"))


def test_requantize_is_elementwise_on_feature_maps():
    rng = np.random.default_rng(2)
    for rounding in ROUNDINGS:
        for overflow in OVERFLOWS:
            x_fmt, out = Fixed(12, 6), Fixed(6, 3, signed=overflow == "wrap", rounding=rounding, overflow=overflow)
            op = Op("shift", "requantize", ["x"], "y")
            graph = IntegerGraph(["x"], ["y"], {"x": Tensor(x_fmt, (2, 5, 7)), "y": Tensor(out, (2, 5, 7))}, {}, [op])
            assert graph.check() is None
            x = words_of(x_fmt, rng, (3, 2, 5, 7))
            result = engine.run(graph, {"x": x})
            pairs = [ref_requantize(v, 6, out) for v in x.reshape(-1).tolist()]
            assert result.words("y").reshape(-1).tolist() == [w for w, _ in pairs]
            assert result.saturated["y"] == sum(o for _, o in pairs)


# -- a chained graph -------------------------------------------------------------------------

def chained_graph(rng):
    """conv -> leaky -> maxpool 2/2 -> conv 1x1 -> leaky -> Darknet's maxpool 2/1 -> upsample 2,
    routed with a requantized branch of the first leaky (12 x 12 throughout the route)."""
    a8 = Fixed(8, 4)
    x_fmt, w1f, w2f = Fixed(8, 6, signed=False), Fixed(8, 7, rounding="half_even"), Fixed(8, 6)
    w1 = Param(w1f, words_of(w1f, rng, (4, 3, 3, 3)))
    b1 = Param(Fixed(16, 10), words_of(Fixed(16, 10), rng, (4,)))
    w2 = Param(w2f, words_of(w2f, rng, (5, 4, 1, 1)))
    b2 = Param(Fixed(16, 12), words_of(Fixed(16, 12), rng, (5,)))
    m, s = leaky_slope(0.1, 8)
    t = {"image": Tensor(x_fmt, (3, 12, 12)), "acc1": Tensor(Fixed(18, 13), (4, 12, 12)),
         "act1": Tensor(Fixed(8, 5, rounding="half_even"), (4, 12, 12)), "pool1": Tensor(Fixed(8, 5), (4, 6, 6)),
         "acc2": Tensor(Fixed(16, 11, overflow="wrap"), (5, 6, 6)), "act2": Tensor(a8, (5, 6, 6)),
         "pool2": Tensor(a8, (5, 6, 6)), "up": Tensor(a8, (5, 12, 12)),
         "branch": Tensor(a8.with_(rounding="floor"), (4, 12, 12)), "route": Tensor(a8, (9, 12, 12))}
    ops = [Op("conv1", "conv2d", ["image"], "acc1", {"weight": "w1", "bias": "b1"}, {"stride": 1, "pad": [1, 1, 1, 1]}),
           Op("leaky1", "leaky", ["acc1"], "act1", attrs={"multiplier": m, "shift": s}),
           Op("pool1", "maxpool", ["act1"], "pool1", attrs={"size": 2, "stride": 2, "pad": [0, 0, 0, 0]}),
           Op("conv2", "conv2d", ["pool1"], "acc2", {"weight": "w2", "bias": "b2"}, {"stride": 1, "pad": [0, 0, 0, 0]}),
           Op("leaky2", "leaky", ["acc2"], "act2", attrs={"multiplier": 13, "shift": 7}),
           Op("pool2", "maxpool", ["act2"], "pool2", attrs={"size": 2, "stride": 1, "pad": [0, 0, 1, 1]}),
           Op("up", "upsample", ["pool2"], "up", attrs={"stride": 2}),
           Op("align", "requantize", ["act1"], "branch"),
           Op("route", "concat", ["up", "branch"], "route")]
    return IntegerGraph(["image"], ["route", "acc2"], t, {"w1": w1, "b1": b1, "w2": w2, "b2": b2}, ops)


def test_a_chained_graph_equals_the_chained_references():
    rng = np.random.default_rng(5)
    graph = chained_graph(rng)
    assert graph.check() is None
    graph = IntegerGraph.from_description(graph.describe(), {n: p.words for n, p in graph.params.items()}, "test")
    image = words_of(graph.tensors["image"].format, rng, (4, 3, 12, 12))
    result = engine.run(graph, {"image": image}, chunk=3)
    t, p = graph.tensors, graph.params
    acc1, e1 = ref_conv2d(image.tolist(), p["w1"], p["b1"], t["acc1"].format, 1, [1, 1, 1, 1])
    act1, e2 = ref_leaky(acc1, t["acc1"].format, *leaky_slope(0.1, 8), t["act1"].format)
    pool1 = ref_maxpool(act1, 2, 2, [0, 0, 0, 0])
    acc2, e3 = ref_conv2d(pool1, p["w2"], p["b2"], t["acc2"].format, 1, [0, 0, 0, 0])
    act2, e4 = ref_leaky(acc2, t["acc2"].format, 13, 7, t["act2"].format)
    pool2 = ref_maxpool(act2, 2, 1, [0, 0, 1, 1])
    up = ref_upsample(pool2, 2)
    branch = [[[[ref_requantize(v, t["act1"].format.exp, t["branch"].format)[0] for v in row] for row in plane]
               for plane in sample] for sample in act1]
    expected = {"acc1": acc1, "act1": act1, "pool1": pool1, "acc2": acc2, "act2": act2, "pool2": pool2,
                "up": up, "branch": branch, "route": ref_concat(up, branch)}
    for name, words in expected.items():
        assert result.words(name).tolist() == words, name
    assert [result.saturated[n] for n in ("acc1", "act1", "acc2", "act2")] == [e1, e2, e3, e4]
    assert result.words("route").shape == (4, 9, 12, 12)


# -- what check refuses ----------------------------------------------------------------------

def test_check_refuses_shapes_and_formats_that_do_not_fit():
    rng = np.random.default_rng(0)
    graph = chained_graph(rng)
    graph.tensors["pool2"].shape = (5, 5, 5)
    assert graph.check() == "op pool2 (maxpool) writes pool2 of shape [5, 5, 5], its inputs give [5, 6, 6]"
    graph = chained_graph(rng)
    graph.tensors["acc1"].format = Fixed(18, 12)
    assert graph.check() == "op conv1: accumulator exponent 12 is not input + weight = 13"
    with pytest.raises(ValueError, match="op conv1: accumulator exponent 12"):
        engine.run(graph, {"image": np.zeros((1, 3, 12, 12), np.int64)})
    graph = chained_graph(rng)
    graph.tensors["branch"].format = Fixed(8, 5)          # a route of two exponents, no requantize between
    assert "op route (concat): input branch is fixed<8,5>, the output fixed<8,4>" in graph.check()
    with pytest.raises(ValueError, match="op route \\(concat\\): input branch .*insert a requantize"):
        engine.run(graph, {"image": np.zeros((1, 3, 12, 12), np.int64)})
    graph = chained_graph(rng)
    graph.tensors["pool1"].format = Fixed(8, 4)
    assert graph.check().startswith("op pool1 (maxpool): input act1 is fixed<8,5,half_even,saturate>")
    graph = chained_graph(rng)
    graph.ops[0].attrs["groups"] = 2
    assert graph.check() == "op conv1 (conv2d): groups must be 1"
    graph = chained_graph(rng)
    graph.ops[2].attrs["pad"] = [0, 0, 2, 2]
    assert "pad [0, 0, 2, 2] must be below the size 2" in graph.check()
    graph = chained_graph(rng)
    graph.params["w2"] = Param(graph.params["w2"].format, np.zeros((5, 3, 1, 1), np.int64))
    assert graph.check() == "op conv2 (conv2d): weight has 3 input channels, the input 4"
    graph = chained_graph(rng)
    del graph.ops[1].attrs["shift"]
    assert "attribute shift must be an integer" in graph.check()
    description = chained_graph(rng).describe()
    description["tensors"]["up"]["shape"] = [5, 6, 6]
    with pytest.raises(UserError, match="op up \\(upsample\\) writes up of shape \\[5, 6, 6\\]"):
        IntegerGraph.from_description(description, {n: p.words for n, p in chained_graph(rng).params.items()}, "g")


# -- onnxruntime, an independent engine ------------------------------------------------------

@pytest.mark.parametrize("stride, pad, k, shift", [(1, [1, 1, 1, 1], 3, 3), (2, [0, 1, 2, 0], 3, 6),
                                                   (1, [0, 0, 0, 0], 1, 2), (2, [1, 0, 1, 1], 3, 9)])
def test_conv2d_equals_onnxruntime_qlinearconv(stride, pad, k, shift):
    """int8 words x (exp 3) and w (exp 4), an int32 bias at the accumulator's exp 7: our conv into
    a 32-bit accumulator then a half-even saturating requantize to int8 at exp 7 - shift is
    QLinearConv with power-of-two scales (its float rescale of an int32 below 2^24 by 2^-shift
    is exact, and it rounds half to even), word for word; ConvInteger is the accumulator."""
    ort = pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper, numpy_helper
    rng = np.random.default_rng(shift)
    n, cin, cout, h, w = 4, 5, 6, 13, 7
    x = rng.integers(-128, 128, (n, cin, h, w)).astype(np.int8)
    wt = rng.integers(-128, 128, (cout, cin, k, k)).astype(np.int8)
    b = rng.integers(-20000, 20000, (cout,)).astype(np.int32)
    out = Fixed(8, 7 - shift, rounding="half_even")
    scalar = lambda value, dtype, name: numpy_helper.from_array(np.array(value, dtype), name)
    inits = [scalar(2.0 ** -3, np.float32, "xs"), scalar(0, np.int8, "xz"), numpy_helper.from_array(wt, "w"),
             scalar(2.0 ** -4, np.float32, "ws"), scalar(0, np.int8, "wz"), scalar(2.0 ** -out.exp, np.float32, "ys"),
             scalar(0, np.int8, "yz"), numpy_helper.from_array(b, "b")]
    nodes = [helper.make_node("QLinearConv", ["x", "xs", "xz", "w", "ws", "wz", "ys", "yz", "b"], ["y"],
                              pads=pad, strides=[stride, stride]),
             helper.make_node("ConvInteger", ["x", "w"], ["acc"], pads=pad, strides=[stride, stride])]
    model = helper.make_model(helper.make_graph(
        nodes, "conv", [helper.make_tensor_value_info("x", TensorProto.INT8, None)],
        [helper.make_tensor_value_info("y", TensorProto.INT8, None),
         helper.make_tensor_value_info("acc", TensorProto.INT32, None)], inits),
        opset_imports=[helper.make_opsetid("", 13)])
    session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    onnx_y, onnx_acc = session.run(None, {"x": x})

    graph = conv_graph(Fixed(8, 3), (cin, h, w), Param(Fixed(8, 4), wt.astype(np.int64)),
                       Param(Fixed(32, 7), b.astype(np.int64)), Fixed(32, 7), stride, pad)
    graph.tensors["y"] = Tensor(out, graph.tensors["acc"].shape)
    graph.ops.append(Op("rescale", "requantize", ["acc"], "y"))
    graph.outputs = ["y"]
    assert graph.check() is None
    result = engine.run(graph, {"x": x.astype(np.int64)})
    assert np.array_equal(result.words("acc"), onnx_acc.astype(np.int64) + b[None, :, None, None])
    assert np.array_equal(result.words("y"), onnx_y.astype(np.int64))
    acc = result.words("acc")
    assert np.count_nonzero(acc % (1 << shift) == 1 << (shift - 1)) > 0      # ties, rounded half to even
    assert result.saturated["y"] > 0                                          # and int8 saturation
