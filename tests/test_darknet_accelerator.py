"""The accelerator's integer graph of a Darknet model (toolchain/hw/darknet_accelerator.py).

What this proves: batch norm folds into the conv exactly; the format cascade resolves
default -> kind -> layer; the graph of a small YOLO (two heads, a route of one layer, a
route of two with different exponents, upsample, Darknet's size-2 stride-1 pool) is what
the cfg says, with requantize ops exactly where a route's inputs differ; the engine runs it
word for word and saturation event for event like the slow literal reference; the deployed
heads follow the float model (SQNR rising with the word length); exponents are the argmin
of the error; and a user's file that the graph cannot hold is refused in one line.
"""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import randomised

from toolchain import recipe as recipes
from toolchain.errors import UserError
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.exponents import quantization_error
from toolchain.hw import darknet_accelerator
from toolchain.hw.darknet_accelerator import build_graph, folded, settings
from toolchain.models.darknet_cfg import parse_cfg
from toolchain.pipelines import SCHEMAS

SMOKE = str(Path(__file__).resolve().parents[1] / "recipes" / "yolov3-tiny-smoke.yaml")

SMALL_YOLO = """
[net]
width=32
height=32
channels=3

[convolutional]
batch_normalize=1
filters=4
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=8
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=2

[convolutional]
batch_normalize=1
filters=8
size=3
stride=1
pad=1
activation=leaky

[maxpool]
size=2
stride=1

[convolutional]
size=1
stride=1
pad=1
filters=21
activation=linear

[yolo]
mask=3,4,5
anchors=4,5, 8,9, 10,12, 14,15, 20,22, 28,30
classes=2
num=6

[route]
layers=-4

[convolutional]
batch_normalize=1
filters=4
size=1
stride=1
pad=1
activation=leaky

[upsample]
stride=2

[route]
layers=-1, 2

[convolutional]
size=1
stride=1
pad=1
filters=21
activation=linear

[yolo]
mask=0,1,2
anchors=4,5, 8,9, 10,12, 14,15, 20,22, 28,30
classes=2
num=6
"""


def quantize_section(*overrides):
    return recipes.load(SMOKE, list(overrides), SCHEMAS).quantize


def small_model(seed=0):
    return randomised(parse_cfg(SMALL_YOLO), seed)


def images(count, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (count, 3, 32, 32))


def test_batch_norm_folds_into_the_convolution_exactly():
    model = small_model().double()
    x = torch.rand(2, 3, 32, 32, dtype=torch.float64)
    for index, layer in model.conv_layers():
        source = x if index == 0 else torch.rand(2, layer.conv.in_channels, 16, 16, dtype=torch.float64)
        w, b = folded(layer)
        direct = layer.bn(layer.conv(source)) if layer.bn is not None else layer.conv(source)
        fold = F.conv2d(source, torch.from_numpy(w), torch.from_numpy(b), layer.conv.stride, layer.conv.padding)
        assert torch.allclose(direct, fold, rtol=0, atol=1e-12), index


def test_formats_cascade_from_default_to_kind_to_layer():
    q = quantize_section("quantize.kinds.conv.weight_bits=6", "quantize.kinds.head.activation_bits=16",
                         "quantize.layers.layer2.weight_bits=4", "quantize.layers.layer6.rounding=floor",
                         "quantize.kinds.route.activation_bits=10")
    assert settings(q, 0, "conv") == {"weight_bits": 6, "bias_bits": 16, "accumulator_bits": 32,
                                      "activation_bits": 8, "rounding": "half_up", "overflow": "saturate",
                                      "conv": "direct", "pool": "separate"}
    assert settings(quantize_section(), 6, "head")["activation_bits"] == 16     # the heads' own default
    assert settings(q, 2, "conv")["weight_bits"] == 4                 # its own entry beats its kind
    head = settings(q, 6, "head")
    assert (head["weight_bits"], head["activation_bits"], head["rounding"]) == (6, 16, "floor")   # conv, head, layer
    assert settings(q, 11, "route")["activation_bits"] == 10 and settings(q, 11, "route")["weight_bits"] == 8


def small_graph(*overrides, seed=0, count=6):
    return build_graph(small_model(seed), images(count, seed), quantize_section(*overrides))


def test_the_graph_follows_the_cfg():
    graph, _ = small_graph()
    assert graph.check() is None
    assert graph.inputs == ["image"] and graph.outputs == ["layer6", "layer12"]
    kinds = [(op.name, op.kind) for op in graph.ops if not op.name.startswith("layer11.align")]
    assert kinds == [("layer0.conv", "conv2d"), ("layer0.leaky", "leaky"), ("layer1.maxpool", "maxpool"),
                     ("layer2.conv", "conv2d"), ("layer2.leaky", "leaky"), ("layer3.maxpool", "maxpool"),
                     ("layer4.conv", "conv2d"), ("layer4.leaky", "leaky"), ("layer5.maxpool", "maxpool"),
                     ("layer6.conv", "conv2d"), ("layer6.requantize", "requantize"),
                     ("layer9.conv", "conv2d"), ("layer9.leaky", "leaky"), ("layer10.upsample", "upsample"),
                     ("layer11.concat", "concat"), ("layer12.conv", "conv2d"), ("layer12.requantize", "requantize")]
    ops = {op.name: op for op in graph.ops}
    assert ops["layer9.conv"].inputs == ["layer4"]                    # route -4: no op, layer 4's tensor
    assert ops["layer5.maxpool"].attrs == {"size": 2, "stride": 1, "pad": [0, 0, 1, 1]}
    assert ops["layer1.maxpool"].attrs == {"size": 2, "stride": 2, "pad": [0, 0, 1, 1]}
    assert ops["layer0.conv"].attrs == {"stride": 1, "pad": [1, 1, 1, 1]}
    assert ops["layer6.conv"].attrs["pad"] == [0, 0, 0, 0]            # size 1, pad=1: Darknet pads size // 2
    assert ops["layer0.leaky"].attrs == {"multiplier": 205, "shift": 11}
    shapes = {name: graph.tensors[name].shape for name in ("layer0", "layer5", "layer6", "layer10", "layer11",
                                                           "layer12")}
    assert shapes == {"layer0": (4, 32, 32), "layer5": (8, 8, 8), "layer6": (21, 8, 8), "layer10": (4, 16, 16),
                      "layer11": (12, 16, 16), "layer12": (21, 16, 16)}
    assert [row["tensor"] for row in graph.meta["layers"]][7:9] == ["layer6", "layer4"]   # yolo, route -4
    assert [head["tensor"] for head in graph.meta["heads"]] == ["layer6", "layer12"]


def test_a_route_requantizes_exactly_the_inputs_whose_format_differs():
    for seed in range(4):
        graph, _ = small_graph(seed=seed)
        concat = next(op for op in graph.ops if op.kind == "concat")
        out = graph.tensors[concat.output].format
        for k, (source, name) in enumerate(zip(("layer10", "layer2"), concat.inputs)):
            fmt = graph.tensors[source].format
            same = (fmt.bits, fmt.exp, fmt.signed) == (out.bits, out.exp, out.signed)
            assert (name == source) == same, (seed, k)
            if not same:
                align = next(op for op in graph.ops if op.output == name)
                assert (align.kind, align.inputs, align.name) == ("requantize", [source], f"layer11.align{k}")
                assert graph.tensors[name].format == out


def test_a_route_of_different_exponents_gets_a_requantize_op():
    # 4-bit feature maps over layer 2 and a 12-bit upsampled branch: their exponents must differ
    graph, _ = small_graph("quantize.layers.layer9.activation_bits=12", "quantize.kinds.route.activation_bits=8")
    concat = next(op for op in graph.ops if op.kind == "concat")
    assert concat.inputs[0] == "layer11.in0" and graph.tensors["layer10"].format.bits == 12


def test_the_engine_equals_the_literal_reference_on_the_whole_graph():
    graph, _ = small_graph("quantize.default.accumulator_bits=14", "quantize.kinds.head.activation_bits=6",
                           "quantize.layers.layer4.overflow=wrap", "quantize.default.rounding=half_even")
    x = images(2, seed=9)
    result = engine.run(graph, {"image": x}, chunk=1)
    expected, events = engine.run_reference(graph, {"image": x})
    for name in graph.tensors:
        if name != "image":
            assert result.words(name).tolist() == expected[name], name
            assert result.saturated[name] == events[name], name
    assert sum(events.values()) > 0        # the narrow accumulators did saturate or wrap somewhere


def sqnr(reference: np.ndarray, deployed: np.ndarray) -> float:
    return 10 * math.log10(np.square(reference).sum() / np.square(deployed - reference).sum())


def head_sqnr(model, x, *overrides) -> tuple[list[float], dict]:
    graph, saturated = build_graph(model, x, quantize_section(*overrides))
    result = engine.run(graph, {"image": x}, keep=graph.outputs)
    with torch.no_grad():
        heads = model(torch.from_numpy(x).float() / 255)
    return [sqnr(head.double().numpy(), graph.tensors[name].format.to_float(result.words(name)))
            for name, head in zip(graph.outputs, heads)], saturated


def test_deployed_heads_follow_the_float_model_6_db_per_bit():
    model, x = small_model(3), images(4, seed=3)
    ratios = [head_sqnr(model, x, f"quantize.default.weight_bits={bits}", f"quantize.default.activation_bits={bits}",
                        f"quantize.kinds.head.activation_bits={bits}", "quantize.default.bias_bits=32",
                        "quantize.default.accumulator_bits=48")[0]
              for bits in (4, 6, 8, 10, 12)]
    assert min(ratios[2]) > 30                                   # 8 bits
    for fewer, more in zip(ratios, ratios[1:]):                  # quantization noise: ~6 dB per bit
        assert all(9 < b - a < 15 for a, b in zip(fewer, more)), ratios


def test_an_accumulator_too_narrow_for_its_words_saturates_and_is_counted():
    model, x = small_model(3), images(4, seed=3)
    wide = ("quantize.default.weight_bits=16", "quantize.default.activation_bits=16", "quantize.default.bias_bits=32")
    narrow, saturated = head_sqnr(model, x, *wide)               # 16 x 16-bit products in a 32-bit accumulator
    assert max(narrow) < 20 and sum(n for t, n in saturated.items() if t.endswith(".acc")) > 0
    roomy, saturated = head_sqnr(model, x, *wide, "quantize.default.accumulator_bits=56")
    assert min(roomy) > 70 and sum(saturated.values()) == 0


def test_exponents_are_the_argmin_of_the_error():
    graph, _ = small_graph()
    model = small_model()
    for index in (2, 4, 6, 12):
        w, b = folded(model.layers[index])
        for values, param in ((w, graph.params[f"layer{index}.weight"]), (b, graph.params[f"layer{index}.bias"])):
            fmt = param.format
            errors = {e: quantization_error(values, fmt.with_(exp=e), "l2") for e in range(fmt.exp - 3, fmt.exp + 4)}
            assert min(errors, key=lambda e: (errors[e], -e)) == fmt.exp, index
            assert param.words.tolist() == fmt.quantize(values)[0].tolist()


def test_the_first_convolution_reads_the_image_bytes():
    model = small_model()
    graph, _ = small_graph()
    assert str(graph.tensors["image"].format) == "ufixed<8,8>"
    w, _ = folded(model.layers[0])
    fmt = graph.params["layer0.weight"].format
    # the words stand for w * 256/255, so that byte / 256 times them is byte / 255 times w
    assert np.abs(fmt.to_float(graph.params["layer0.weight"].words) - w * 256 / 255).max() <= fmt.step / 2 + 1e-12


@pytest.mark.parametrize("bits, fraction", [(8, (205, 11)), (2, (3, 5)), (1, (1, 3))])
def test_leaky_bits_choose_how_the_slope_is_built(bits, fraction):
    graph, _ = small_graph(f"quantize.leaky_bits={bits}")
    leaky = [op.attrs for op in graph.ops if op.kind == "leaky"]
    assert leaky and all((a["multiplier"], a["shift"]) == fraction for a in leaky)


def test_calibration_memory_is_released_layer_by_layer():
    build = darknet_accelerator._Builder(small_model(), images(2), quantize_section())
    build.conv(0, small_model().layers[0], "image", "conv")
    assert "layer0.acc" not in build.values and "layer0" in build.values


@pytest.mark.parametrize("edit, message", [
    (lambda text: text, "quantize.layers.layer99: the model has no such layer"),
    (lambda text: text.replace("activation=leaky", "activation=mish", 1), "activation=mish"),
    (lambda text: text.replace("layers=-1, 2", "layers=-1, 2\ngroups=2\ngroup_id=1"), "routes whole layers"),
    (lambda text: text.replace("filters=8\nsize=3", "filters=8\ngroups=2\nsize=3", 1), "ungrouped convolutions"),
])
def test_what_the_graph_cannot_hold_is_refused_in_one_line(edit, message):
    model = randomised(parse_cfg(edit(SMALL_YOLO)))
    q = quantize_section("quantize.layers.layer99.weight_bits=4") if "layer99" in message else quantize_section()
    with pytest.raises(UserError, match=message):
        build_graph(model, images(1), q)


def test_every_conv_layer_equals_onnxruntime_on_its_own_integer_input():
    """Each conv of the quantized model, on the words the engine feeds it: onnxruntime's ConvInteger
    plus the pre-loaded bias is its accumulator, and for the heads (conv then a half-even
    requantize) QLinearConv with the formats' power-of-two scales is its output, word for word."""
    ort = pytest.importorskip("onnxruntime")
    from onnx import TensorProto, helper, numpy_helper
    graph, _ = small_graph("quantize.default.rounding=half_even", "quantize.kinds.head.activation_bits=8")
    x = images(2, seed=4)
    result = engine.run(graph, {"image": x})
    convs = [op for op in graph.ops if op.kind == "conv2d"]
    assert len(convs) == 6
    checked = []
    for op in convs:
        source, acc_fmt = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
        weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
        preload, _ = acc_fmt.requantize(bias.words, bias.format.exp)
        words = result.words(op.inputs[0])
        x_type = (np.uint8, TensorProto.UINT8) if not source.signed else (np.int8, TensorProto.INT8)
        requantize = next((o for o in graph.ops if o.inputs == [op.output] and o.kind == "requantize"), None)
        y_fmt = graph.tensors[requantize.output].format if requantize else acc_fmt.with_(bits=8, exp=0)
        scalar = lambda value, dtype, name: numpy_helper.from_array(np.array(value, dtype), name)
        inits = [scalar(2.0 ** -source.exp, np.float32, "xs"), scalar(0, x_type[0], "xz"),
                 numpy_helper.from_array(weight.words.astype(np.int8), "w"),
                 scalar(2.0 ** -weight.format.exp, np.float32, "ws"), scalar(0, np.int8, "wz"),
                 scalar(2.0 ** -y_fmt.exp, np.float32, "ys"), scalar(0, np.int8, "yz"),
                 numpy_helper.from_array(preload.astype(np.int32), "b")]
        pads = op.attrs["pad"]
        onnx_pads = [pads[0], pads[1], pads[2], pads[3]]
        nodes = [helper.make_node("ConvInteger", ["x", "w"], ["acc"], pads=onnx_pads, strides=[op.attrs["stride"]] * 2)]
        outputs = [helper.make_tensor_value_info("acc", TensorProto.INT32, None)]
        if requantize:          # a head: its input is a signed feature map, its output int8
            nodes.append(helper.make_node("QLinearConv", ["x", "xs", "xz", "w", "ws", "wz", "ys", "yz", "b"], ["y"],
                                          pads=onnx_pads, strides=[op.attrs["stride"]] * 2))
            outputs.append(helper.make_tensor_value_info("y", TensorProto.INT8, None))
        model = helper.make_model(helper.make_graph(
            nodes, "conv", [helper.make_tensor_value_info("x", x_type[1], None)], outputs, inits),
            opset_imports=[helper.make_opsetid("", 13)])
        session = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
        answers = session.run(None, {"x": words.astype(x_type[0])})
        assert np.array_equal(result.words(op.output), answers[0].astype(np.int64) + preload[None, :, None, None]), op
        if requantize:
            assert np.array_equal(result.words(requantize.output), answers[1].astype(np.int64)), op
            checked.append(op.name)
    assert checked == ["layer6.conv", "layer12.conv"]


def test_channels_last_words_give_the_same_words():
    """The engine keeps the images' H, W, C memory order (faster convolutions); the words and
    saturation events must not depend on it."""
    graph, _ = small_graph("quantize.default.accumulator_bits=14")
    nhwc = np.random.default_rng(8).integers(0, 256, (3, 32, 32, 3)).astype(np.uint8)
    last = engine.run(graph, {"image": nhwc.transpose(0, 3, 1, 2)})
    plain = engine.run(graph, {"image": np.ascontiguousarray(nhwc.transpose(0, 3, 1, 2))})
    assert last.values["layer0"].is_contiguous(memory_format=torch.channels_last)
    for name in graph.tensors:
        assert np.array_equal(last.words(name), plain.words(name)), name
    assert last.saturated == plain.saturated and sum(last.saturated.values()) > 0


def test_winograd_layers_give_the_direct_graphs_words_everywhere():
    """`conv: winograd` puts every 3x3 stride-1 conv into F(2x2, 3x3) with bound word lengths;
    the whole graph then computes the same words as the direct one, tensor for tensor."""
    direct, _ = small_graph("quantize.default.accumulator_bits=14")
    fast, _ = small_graph("quantize.default.accumulator_bits=14", "quantize.default.conv=winograd")
    forms = {op.name: op.attrs.get("algorithm", "direct") for op in fast.ops if op.kind == "conv2d"}
    assert forms == {"layer0.conv": "winograd", "layer2.conv": "winograd", "layer4.conv": "winograd",
                     "layer6.conv": "direct", "layer9.conv": "direct", "layer12.conv": "direct"}   # 1x1 stay direct
    assert fast.ops[0].attrs["u_bits"] == 12                                       # 8-bit weights
    x = images(3, seed=6)
    a, b = engine.run(direct, {"image": x}), engine.run(fast, {"image": x})
    for name in direct.tensors:
        assert np.array_equal(a.words(name), b.words(name)), name
    assert a.saturated == b.saturated and sum(a.saturated.values()) > 0
    one = small_graph("quantize.layers.layer2.conv=winograd")[0]
    assert [op.name for op in one.ops if op.attrs.get("algorithm") == "winograd"] == ["layer2.conv"]


@pytest.mark.parametrize("conv", ["direct", "winograd"])
def test_fused_conv_pool_gives_the_separate_ops_words(conv):
    """`pool: fused` turns each conv -> leaky -> 2x2 stride-2 max-pool into one conv_pool op; the
    graph then computes the same words (and the same saturation events, summed) as apart."""
    apart, _ = small_graph("quantize.default.accumulator_bits=14", f"quantize.default.conv={conv}")
    fused, _ = small_graph("quantize.default.accumulator_bits=14", f"quantize.default.conv={conv}",
                           "quantize.default.pool=fused")
    assert fused.check() is None
    kinds = [op.kind for op in fused.ops]
    # layers 0+1 only: layer 2's map is also routed (layer 11), so it must be stored; layer 5's pool is stride 1
    assert kinds.count("conv_pool") == 1 and "layer2" in fused.tensors
    assert "layer0" not in fused.tensors and "layer0.acc" not in fused.tensors
    assert [row.get("fused_into") for row in fused.meta["layers"][:2]] == ["layer1", None]
    x = images(3, seed=12)
    a, b = engine.run(apart, {"image": x}), engine.run(fused, {"image": x})
    for name in fused.tensors:
        assert np.array_equal(a.words(name), b.words(name)), name
    assert b.saturated["layer1"] == a.saturated["layer0.acc"] + a.saturated["layer0"] + a.saturated["layer1"]
    rebuilt = IntegerGraph.from_description(fused.describe(), {n: p.words for n, p in fused.params.items()}, "test")
    assert np.array_equal(engine.run(rebuilt, {"image": x}).words("layer12"), a.words("layer12"))


def test_a_fused_op_whose_pool_is_not_a_2x2_tile_is_refused():
    fused, _ = small_graph("quantize.default.pool=fused")
    op = next(op for op in fused.ops if op.kind == "conv_pool")
    op.attrs["pool"] = {"size": 2, "stride": 1, "pad": [0, 0, 1, 1]}
    assert "the pool must be 2x2 with stride 2" in fused.check()
