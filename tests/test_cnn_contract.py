"""The arithmetic contract of the CNN's ops: the manifest section and the C / VHDL constants.

What this proves: `contract.arithmetic` and `contract.constants` describe a hand-built CNN
(conv2d -> leaky -> maxpool -> upsample -> concat) with the numbers worked out here by hand:
the conv's weight shape, stride, pad, bias alignment and the bound that says whether its
accumulator can overflow (and the engine does overflow exactly when the bound says it can),
the leaky's multiplier, shifts and rounding (a datapath rebuilt from those numbers alone
equals the engine word for word), the pool's window, the upsample's stride, the concat's
channel ranges; the C header and VHDL package of that graph carry them and read the 4-D
weight back; and the MLP core's section is the one recorded before the CNN ops were added.
"""

import hashlib
import json

import numpy as np
import pytest
from conftest import paper_core

from toolchain.artifacts import plain
from toolchain.export import contract, source_headers
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.hw import mlp_core
from toolchain.models.mlp import build

X, W, B, ACC, Y = Fixed(4, 2), Fixed(4, 3), Fixed(8, 6), Fixed(12, 5), Fixed(8, 4)


def cnn(acc: Fixed = ACC, y: Fixed = Y, only_leaky: bool = False) -> IntegerGraph:
    """x (2, 4, 4) -> conv 3x3 pad 1 -> acc (3, 4, 4) -> leaky 13/128 -> y -> pool 2/2 pad [0,0,1,1]
    -> p (3, 2, 2) -> upsample 2 -> u (3, 4, 4) -> concat [u, y] -> cat (6, 4, 4).
    Weights: channel 0 all 1 (sum |w| 18), channel 1 all -2 (36), channel 2 one 7 (7)."""
    weight = np.zeros((3, 2, 3, 3), np.int64)
    weight[0], weight[1], weight[2, 0, 1, 1] = 1, -2, 7
    params = {"w": Param(W, weight), "b": Param(B, np.array([5, -6, 100]))}
    tensors = {"x": Tensor(X, (2, 4, 4)), "acc": Tensor(acc, (3, 4, 4)), "y": Tensor(y, (3, 4, 4)),
               "p": Tensor(y, (3, 2, 2)), "u": Tensor(y, (3, 4, 4)), "cat": Tensor(y, (6, 4, 4))}
    ops = [Op("conv", "conv2d", ["x"], "acc", {"weight": "w", "bias": "b"}, {"stride": 1, "pad": [1, 1, 1, 1]}),
           Op("act", "leaky", ["acc"], "y", attrs={"multiplier": 13, "shift": 7}),
           Op("pool", "maxpool", ["y"], "p", attrs={"size": 2, "stride": 2, "pad": [0, 0, 1, 1]}),
           Op("up", "upsample", ["p"], "u", attrs={"stride": 2}),
           Op("route", "concat", ["u", "y"], "cat")]
    if only_leaky:
        tensors = {"acc": tensors["acc"], "y": tensors["y"]}
        graph = IntegerGraph(["acc"], ["y"], tensors, {}, ops[1:2])
    else:
        graph = IntegerGraph(["x"], ["cat"], tensors, params, ops)
    assert graph.check() is None, graph.check()
    return graph


def described(graph) -> dict:
    return {op["name"]: op for op in contract.arithmetic(graph)["ops"]}


def test_conv2d_section_by_hand():
    """Bias 5, -6, 100 at exp 6 into the exp-5 accumulator, half up: (5 + 1) >> 1 = 3,
    (-6 + 1) >> 1 = -3, 101 >> 1 = 50. Bound: |preload| + 8 * sum |w| (8 = the largest 4-bit
    word): 3 + 144 = 147, 3 + 288 = 291, 50 + 56 = 106, so 291; a 12-bit accumulator holds it."""
    conv = described(cnn())["conv"]
    assert conv["input"] == "x" and conv["inputs"] == ["x"] and conv["output"] == "acc" and conv["op"] == "conv2d"
    assert (conv["weight"], conv["bias"], conv["weight_shape"]) == ("w", "b", [3, 2, 3, 3])
    assert (conv["in_channels"], conv["out_channels"], conv["kernel"]) == (2, 3, 3)
    assert conv["stride"] == 1 and conv["pad"] == [1, 1, 1, 1]
    assert conv["padding"] == "positions outside the image are 0"
    assert conv["output_size"] == "Hout = (H + 1 + 1 - 3) // 1 + 1, Wout = (W + 1 + 1 - 3) // 1 + 1"
    assert conv["product"]["bits"] == 8 and conv["product"]["exp"] == 5
    assert conv["bias_alignment"] == {"direction": "right", "shift": 1, "rounding": "half_up", "overflow": "saturate",
                                      "rule": "preload = saturate(round_half_up(bias >> 1))"}
    acc = conv["accumulator"]
    assert acc["exp_rule"] == "exp = x.exp + w.exp = 5" and acc["overflow"] == "saturate"
    assert acc["when"].startswith("once, when the exact sum is written out")
    assert acc["partial_sum_bound"] == 291 and acc["can_overflow"] is False
    narrow = described(cnn(acc=Fixed(9, 5)))["conv"]["accumulator"]       # -256..255 < 291
    assert narrow["partial_sum_bound"] == 291 and narrow["can_overflow"] is True


@pytest.mark.parametrize("bits, can_overflow", [(12, False), (9, True)])
def test_the_engine_overflows_exactly_when_the_bound_says_it_can(bits, can_overflow):
    """x = -8 everywhere: channel 1's centre sums are -3 + 18 * 16 = 285, past a 9-bit word."""
    graph = cnn(acc=Fixed(bits, 5))
    assert described(graph)["conv"]["accumulator"]["can_overflow"] is can_overflow
    result = engine.run(graph, {"x": np.full((1, 2, 4, 4), -8)})
    assert (result.saturated["acc"] > 0) is can_overflow
    if not can_overflow:
        assert result.words("acc")[0, 1, 1, 1] == 285


def test_leaky_section_by_hand():
    """acc at exp 5, slope 13 / 2^7: t at exp 12, y at exp 4, so t >> 8, half up, saturated."""
    act = described(cnn())["act"]
    assert (act["multiplier"], act["shift"], act["slope"], act["slope_text"]) == (13, 7, 0.1015625, "13 / 2^7")
    assert (act["output_shift"], act["direction"]) == (8, "right")
    assert (act["rounding"], act["overflow"]) == ("half_up", "saturate")
    assert act["rule"] == ("t = acc << 7 where acc >= 0, acc * 13 where acc < 0; y = requantize(t) from exp "
                           "acc.exp + 7 = 12: y = saturate_8(round_half_up(t >> 8))")
    left = described(cnn(y=Fixed(8, 13), only_leaky=True))["act"]             # 5 + 7 - 13 = -1
    assert (left["output_shift"], left["direction"], left["rounding"]) == (1, "left", "exact")
    assert left["rule"].endswith("y = saturate_8(t << 1)")


def test_a_leaky_rebuilt_from_its_numbers_equals_the_engine():
    graph = cnn(only_leaky=True)
    rows = {name: value for name, value, _ in contract.constants(graph)}
    m, s, shift = rows["OP_ACT_MULTIPLIER"], rows["OP_ACT_SLOPE_SHIFT"], rows["OP_ACT_SHIFT"]
    low, high = rows["Y_MIN"], rows["Y_MAX"]
    acc = np.random.default_rng(0).integers(-2048, 2048, (4, 3, 4, 4))
    acc.reshape(-1)[:2] = [-2048, 2047]
    t = [v << s if v >= 0 else v * m for v in acc.ravel().tolist()]
    expected = [min(max((v + (1 << (shift - 1))) >> shift, low), high) for v in t]
    assert engine.run(graph, {"acc": acc}).words("y").ravel().tolist() == expected


def test_pool_upsample_and_concat_sections():
    ops = described(cnn())
    pool = ops["pool"]
    assert (pool["size"], pool["stride"], pool["pad"]) == (2, 2, [0, 0, 1, 1]) and pool["inputs"] == ["y"]
    assert pool["output_size"] == "Hout = (H + 0 + 1 - 2) // 2 + 1, Wout = (W + 0 + 1 - 2) // 2 + 1"
    assert pool["padding"].startswith("padded positions are ignored (never win)")
    up = ops["up"]
    assert up["stride"] == 2 and up["rule"].startswith("u[c, oy, ox] = p[c, oy // 2, ox // 2] (nearest neighbour")
    route = ops["route"]
    assert route["input"] == "u" and route["inputs"] == ["u", "y"] and route["axis"] == "channel"
    assert route["channels"] == [{"input": "u", "channels": "0..2"}, {"input": "y", "channels": "3..5"}]


def test_cnn_constants_by_hand():
    rows = {name: value for name, value, _ in contract.constants(cnn())}
    assert {k: v for k, v in rows.items() if k.startswith("OP_")} == {
        "OP_CONV_IN_CHANNELS": 2, "OP_CONV_OUT_CHANNELS": 3, "OP_CONV_KERNEL": 3, "OP_CONV_STRIDE": 1,
        "OP_CONV_PAD_TOP": 1, "OP_CONV_PAD_LEFT": 1, "OP_CONV_PAD_BOTTOM": 1, "OP_CONV_PAD_RIGHT": 1,
        "OP_CONV_BIAS_SHIFT": 1, "OP_CONV_PRELOAD_BITS": 12, "OP_CONV_PRELOAD_ROUNDING": 1,
        "OP_CONV_ACC_OVERFLOW": 0, "OP_CONV_CAN_OVERFLOW": 0, "OP_CONV_WINOGRAD": 0,
        "OP_ACT_MULTIPLIER": 13, "OP_ACT_SLOPE_SHIFT": 7, "OP_ACT_SHIFT": 8,
        "OP_POOL_SIZE": 2, "OP_POOL_STRIDE": 2, "OP_POOL_PAD_TOP": 0, "OP_POOL_PAD_LEFT": 0,
        "OP_POOL_PAD_BOTTOM": 1, "OP_POOL_PAD_RIGHT": 1, "OP_UP_STRIDE": 2}
    assert rows["ACC_EXP"] == 5 and rows["CAT_BITS"] == 8
    assert json.dumps(plain(contract.arithmetic(cnn())))            # the manifest can hold it


def test_cnn_headers_carry_the_constants_and_the_weights(tmp_path):
    graph = cnn()
    (tmp_path / "cnn.h").write_text(source_headers.c_header(graph, "cnn", "1"))
    (tmp_path / "cnn_pkg.vhd").write_text(source_headers.vhdl_package(graph, "cnn", "1"))
    c, vhdl = (tmp_path / "cnn.h").read_text(), (tmp_path / "cnn_pkg.vhd").read_text()
    assert "#define OP_CONV_PAD_BOTTOM 1" in c and "#define OP_ACT_SHIFT 8" in c
    assert "static const int8_t W[54] = {" in c
    assert "  constant OP_POOL_PAD_RIGHT : integer := 1;" in vhdl
    for read, path in ((source_headers.read_c, "cnn.h"), (source_headers.read_vhdl, "cnn_pkg.vhd")):
        assert np.array_equal(read(tmp_path / path, "w").reshape(3, 2, 3, 3), graph.params["w"].words)
        assert read(tmp_path / path, "b").tolist() == [5, -6, 100]


# -- the MLP core's section is unchanged ------------------------------------------------------

ARCH = {"kind": "mlp", "inputs": 16, "hidden": 32, "outputs": 4, "levels": 32, "activation": "tansig"}
# sha256 of json.dumps(plain(...), sort_keys=True) of the paper core's arithmetic section and of
# its constants, recorded before the CNN ops were described
MLP_ARITHMETIC_SHA256 = "c36b82b8964a96c027230c3cc9157cb7352fc85c5d2ae7f78c399a049c806d74"
MLP_CONSTANTS_SHA256 = "e8ea37be95364d753396c5f8e1a3c515e955a88a733f4e3a91aba6ecce66aa1d"


def test_the_mlp_cores_section_is_the_recorded_one():
    hw, q = paper_core()
    graph = mlp_core.build_graph(build(ARCH, "nguyen_widrow", 0), np.random.default_rng(0).integers(0, 32, (500, 16)),
                                 hw, q, list("abcd"))
    digest = lambda value: hashlib.sha256(json.dumps(plain(value), sort_keys=True).encode()).hexdigest()
    assert digest(contract.arithmetic(graph)) == MLP_ARITHMETIC_SHA256
    assert digest(contract.constants(graph)) == MLP_CONSTANTS_SHA256
