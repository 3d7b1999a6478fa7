"""Seed 001's CNN accelerator as a hardware model: the integer graph of a Darknet model.

The accelerator computes each layer of YOLOv3-tiny (or the pruned TYDET) in dynamic fixed
point, batch norm folded into the convolutions; the [yolo] heads' raw words go to the
processor, which decodes them and runs NMS in float. Darknet layer i becomes ops whose
names start with `layer<i>`:

    input          `image` (3, H, W): the letterboxed image's bytes as ufixed<8,8>. The float
                   model reads byte / 255; the 256 / 255 is folded into the first
                   convolution's weights, so the words are exactly the camera's bytes.
    convolutional  conv2d -> `layer<i>.acc` (the accumulator), then leaky -> `layer<i>`, or,
                   for a linear (head) layer, requantize -> `layer<i>`. Batch norm folded:
                   w' = w * g / sqrt(var + eps), b' = beta - mean * g / sqrt(var + eps).
                   Leaky's 0.1 is m / 2^s with an m of `quantize.leaky_bits` bits
                   (`ops.leaky.leaky_slope`: 8 bits 205/2048, 2 bits the shift-add 3/32, 1 bit
                   the single shift 1/8); the float model keeps 0.1, so the difference shows.
    maxpool        maxpool with Darknet's windows (from -(padding // 2); outside is -inf)
    upsample       upsample (nearest neighbour)
    route          one source: no op, the layer's tensor is its source's; several: concat,
                   after a requantize (`layer<i>.align<k>`) of each source whose format
                   differs from the concat's
    yolo           no op: the previous layer's tensor is a graph output (the raw head words)

Formats per layer come from the recipe's cascade: `quantize.default`, then
`quantize.kinds.<input|conv|head|route>` (head: a convolution feeding a [yolo] layer), then
`quantize.layers.layer<i>`; each level may set word lengths, rounding, overflow and the
conv's hardware form (`conv: winograd`: F(2x2, 3x3) in `fixedpoint/winograd.py`, its word
lengths from the bounds and U' a parameter of its own, for the 3x3 stride-1 layers; the
others stay direct; `pool: fused`: a conv and the 2x2 stride-2 max-pool after it as one
`conv_pool` op, applied to the finished graph by `conv_pool.fuse`) (the
recipe schema gives the heads' raw words 16 bits of their own: they go to the processor).
Exponents: weights and biases by the argmin of the error on their own values; every other
tensor on calibration images, with the upstream layers already quantized, so each choice
sees the errors before it; an accumulator's exponent is its input's plus its weight's.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from toolchain.errors import UserError
from toolchain.fixedpoint import winograd
from toolchain.fixedpoint.exponents import best_exponent
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.fixedpoint.ops import conv_pool, spec
from toolchain.fixedpoint.ops.leaky import leaky_slope
from toolchain.models.darknet import LEAKY_SLOPE, ConvLayer, DarknetModel
from toolchain.models.darknet_cfg import conv_padding, layer_sections, maxpool_geometry, resolve_references

KINDS = ("conv", "head", "route")
_CASCADE = {"conv": ("conv",), "head": ("conv", "head"), "route": ("route",)}   # a head is a conv too
INPUT_FORMAT = Fixed(8, 8, signed=False, rounding="half_up")
BYTE_SCALE = 256 / 255              # folded into the first convolution: byte / 256 * 256/255 = byte / 255
SEARCH_VALUES = 1 << 20             # the exponent search sees at most this many values per tensor


def layer_name(index: int) -> str:
    return f"layer{index}"


def settings(quantize, index: int, kind: str) -> dict:
    """The resolved formats of one layer: default, then its kind (a head: conv, then head), then its own entry."""
    resolved = dict(quantize.default.to_dict())
    kinds = quantize.kinds.to_dict()
    for level in [kinds.get(k, {}) for k in _CASCADE[kind]] + [quantize.layers.to_dict().get(layer_name(index), {})]:
        resolved.update({key: value for key, value in level.items() if value is not None})
    return resolved


def check_layer_names(model: DarknetModel, quantize) -> None:
    """A `quantize.layers` entry must name a layer the graph has (a typo would be ignored silently)."""
    known = {layer_name(i) for i, s in enumerate(layer_sections(model.sections)) if s.type != "yolo"}
    for name in quantize.layers:
        if name not in known:
            raise UserError(f"quantize.layers.{name}: the model has no such layer (it has layer0 .. "
                            f"layer{len(model.layers) - 1}; [yolo] layers have no formats of their own)")


def folded(layer: ConvLayer) -> tuple[np.ndarray, np.ndarray]:
    """The convolution with its batch norm folded in, as the hardware computes it (float64)."""
    w = layer.conv.weight.detach().double().cpu().numpy()
    if layer.bn is None:
        return w, layer.conv.bias.detach().double().cpu().numpy()
    bn = layer.bn
    scale = (bn.weight.detach().double() / torch.sqrt(bn.running_var.detach().double() + bn.eps)).cpu().numpy()
    bias = bn.bias.detach().double().cpu().numpy() - bn.running_mean.detach().double().cpu().numpy() * scale
    return w * scale[:, None, None, None], bias


def _sample(values: torch.Tensor) -> np.ndarray:
    """At most SEARCH_VALUES of a tensor for the exponent search: every k-th, plus both extremes."""
    flat = values.detach().reshape(-1)
    if flat.numel() <= SEARCH_VALUES:
        return flat.double().numpy()
    step = math.ceil(flat.numel() / SEARCH_VALUES)
    return torch.cat([flat[::step], flat.min().view(1), flat.max().view(1)]).double().numpy()


def _format(bits: int, values, s: dict, norm: str, signed: bool = True) -> Fixed:
    fmt = Fixed(int(bits), 0, signed=signed, rounding=s["rounding"], overflow=s["overflow"])
    return fmt.with_(exp=best_exponent(values, fmt, norm))


class _Builder:
    """Adds a layer's ops to the graph and runs them at once on the calibration words."""

    def __init__(self, model: DarknetModel, calibration: np.ndarray, quantize):
        self.model, self.q = model, quantize
        channels, height, width = model.channels, model.net_height, model.net_width
        self.tensors = {"image": Tensor(INPUT_FORMAT, (channels, height, width))}
        self.params: dict[str, Param] = {}
        self.ops: list[Op] = []
        self.values = {"image": torch.as_tensor(np.asarray(calibration, np.int64)).to(torch.float32)}
        self.saturated: dict[str, int] = {}
        self.float_steps: list[dict] = []

    def graph(self, outputs: list[str], meta: dict) -> IntegerGraph:
        return IntegerGraph(["image"], outputs, self.tensors, self.params, self.ops, meta)

    def add(self, op: Op, fmt: Fixed, shape: tuple) -> torch.Tensor:
        self.tensors[op.output] = Tensor(fmt, tuple(int(s) for s in shape))
        self.ops.append(op)
        graph = self.graph([], {})
        problem = spec(op.kind).check(graph, op)
        if problem:
            raise ValueError(problem)
        words, count = spec(op.kind).kernel(graph, op, [self.values[n] for n in op.inputs], fmt)
        self.values[op.output] = words
        self.saturated[op.output] = count
        return words

    def real(self, name: str) -> torch.Tensor:
        return self.values[name].double() * self.tensors[name].format.step

    def conv(self, index: int, layer: ConvLayer, source: str, kind: str) -> str:
        s = settings(self.q, index, kind)
        name = layer_name(index)
        w, b = folded(layer)
        if source == "image":
            w = w * BYTE_SCALE
        w_fmt = _format(s["weight_bits"], w, s | {"overflow": "saturate"}, self.q.norm)
        b_fmt = _format(s["bias_bits"], b, s | {"overflow": "saturate"}, self.q.norm)
        self.params[f"{name}.weight"] = Param(w_fmt, w_fmt.quantize(w)[0])
        self.params[f"{name}.bias"] = Param(b_fmt, b_fmt.quantize(b)[0])
        x_fmt = self.tensors[source].format
        acc_fmt = Fixed(int(s["accumulator_bits"]), x_fmt.exp + w_fmt.exp, rounding=s["rounding"],
                        overflow=s["overflow"])
        pad = conv_padding(layer_sections(self.model.sections)[index])
        stride = layer.conv.stride[0]
        attrs = {"stride": int(stride), "pad": [pad] * 4}
        words = self.params[f"{name}.weight"].words
        roles = {"weight": f"{name}.weight", "bias": f"{name}.bias"}
        if s["conv"] == "winograd" and winograd.applies(words.shape, stride):
            attrs |= {"algorithm": "winograd", **winograd.bounds(words, max(-x_fmt.min_int, x_fmt.max_int),
                                                                 max(-w_fmt.min_int, w_fmt.max_int))}
            # U' = G' g G'^T, the words the accelerator stores (4 x U, at the weights' exponent)
            self.params[f"{name}.winograd"] = Param(Fixed(attrs["u_bits"], w_fmt.exp),
                                                    winograd.transform_weights(words))
            roles["transformed"] = f"{name}.winograd"
        conv = Op(f"{name}.conv", "conv2d", [source], f"{name}.acc", roles, attrs)
        shape = spec(conv.kind).output_shape(conv, [self.tensors[source].shape],
                                     {role: self.params[pname] for role, pname in roles.items()})
        self.add(conv, acc_fmt, shape)
        acc = self.real(f"{name}.acc")
        if layer.activation == "leaky":
            reference = torch.where(acc >= 0, acc, acc * LEAKY_SLOPE)
            m, shift = leaky_slope(LEAKY_SLOPE, int(self.q.leaky_bits))
            out_fmt = _format(s["activation_bits"], _sample(reference), s, self.q.norm)
            self.add(Op(f"{name}.leaky", "leaky", [f"{name}.acc"], name, attrs={"multiplier": m, "shift": shift}),
                     out_fmt, shape)
        elif layer.activation == "linear":
            out_fmt = _format(s["activation_bits"], _sample(acc), s, self.q.norm)
            self.add(Op(f"{name}.requantize", "requantize", [f"{name}.acc"], name), out_fmt, shape)
        else:
            raise UserError(f"layer {index} ([convolutional]): activation={layer.activation}; the integer graph "
                            f"computes leaky and linear layers only")
        del self.values[f"{name}.acc"]           # only its activation reads it
        return name

    def concat(self, index: int, sources: list[str]) -> str:
        s = settings(self.q, index, "route")
        name = layer_name(index)
        reference = torch.cat([self.real(n) for n in sources], dim=1)
        out_fmt = _format(s["activation_bits"], _sample(reference), s, self.q.norm)
        aligned = []
        for k, source in enumerate(sources):
            fmt = self.tensors[source].format
            if (fmt.bits, fmt.exp, fmt.signed) == (out_fmt.bits, out_fmt.exp, out_fmt.signed):
                aligned.append(source)
                continue
            target = f"{name}.in{k}"
            self.add(Op(f"{name}.align{k}", "requantize", [source], target), out_fmt, self.tensors[source].shape)
            aligned.append(target)
        shape = spec("concat").output_shape(Op(name, "concat", aligned, name), [self.tensors[n].shape for n in aligned],
                                            {})
        self.add(Op(f"{name}.concat", "concat", aligned, name), out_fmt, shape)
        return name

    def same_format(self, index: int, kind: str, source: str, attrs: dict) -> str:
        name = layer_name(index)
        op = Op(f"{name}.{kind}", kind, [source], name, attrs=attrs)
        shape = spec(kind).output_shape(op, [self.tensors[source].shape], {})
        self.add(op, self.tensors[source].format, shape)
        return name


def build_graph(model: DarknetModel, calibration: np.ndarray, quantize) -> tuple[IntegerGraph, dict]:
    """Quantize a Darknet model into the accelerator's integer graph.

    `calibration` is (N, C, H, W) image bytes (letterboxed, as the network reads them);
    `quantize` is the recipe's section (norm, leaky_bits, default, kinds, layers). Returns the
    graph and the saturation counts on the calibration images per tensor.
    """
    check_layer_names(model, quantize)
    model = model.cpu().eval()
    sections = layer_sections(model.sections)
    feeds_head = {i - 1 for i, s in enumerate(sections) if s.type == "yolo"}
    build = _Builder(model, calibration, quantize)
    tensor_of: list[str] = []           # Darknet layer index -> the tensor holding its output
    outputs, heads, layers = [], [], []
    with torch.no_grad():
        for index, (section, layer) in enumerate(zip(sections, model.layers)):
            previous = tensor_of[-1] if tensor_of else "image"
            kind = section.type
            if kind == "convolutional":
                if layer.conv.groups != 1:
                    raise UserError(f"{section.where('groups')}: the integer graph has ungrouped convolutions only")
                tensor = build.conv(index, layer, previous, "head" if index in feeds_head else "conv")
            elif kind == "maxpool":
                size, stride, padding = maxpool_geometry(section)
                before = padding // 2
                tensor = build.same_format(index, "maxpool", previous, {
                    "size": size, "stride": stride, "pad": [before, before, padding - before, padding - before]})
            elif kind == "upsample":
                if section.get_float("scale", 1.0) != 1.0:
                    raise UserError(f"{section.where('scale')}: the integer graph upsamples without scaling")
                tensor = build.same_format(index, "upsample", previous, {"stride": section.get_int("stride", 2)})
            elif kind == "route":
                if section.get_int("groups", 1) != 1:
                    raise UserError(f"{section.where('groups')}: the integer graph routes whole layers only")
                sources = [tensor_of[i] for i in resolve_references(section, index)]
                tensor = sources[0] if len(sources) == 1 else build.concat(index, sources)
            elif kind == "yolo":
                tensor = previous
                outputs.append(tensor)
                heads.append({"tensor": tensor, "layer": index})
            else:
                raise UserError(f"{section.where()}: [{kind}] layers are not in the integer graph (it has "
                                f"convolutional, maxpool, upsample, route and yolo)")
            tensor_of.append(tensor)
            layers.append({"index": index, "type": kind, "tensor": tensor, "op": tensor == layer_name(index)})
    fused = {f"{layer_name(row['index'])}.conv" for row in layers
             if row["type"] == "convolutional" and settings(quantize, row["index"], "head" if row["index"] in feeds_head
                                                            else "conv")["pool"] == "fused"}
    graph = conv_pool.fuse(build.graph(outputs, {}), fused) if fused else build.graph(outputs, {})
    for row in layers:
        if row["tensor"] not in graph.tensors:       # a conv whose full-size map the fused op never stores
            row["op"] = False
            row["fused_into"] = next(op.output for op in graph.ops if op.name == f"{row['tensor']}.conv_pool")
    meta = {"family": "detector", "heads": heads, "layers": layers, "input": {
        "tensor": "image", "format": str(INPUT_FORMAT),
        "words": "the letterboxed RGB image's bytes, channel-major (C, H, W), R first; the float network reads "
                 "byte / 255, and 256/255 is folded into the first convolution's weights"}}
    graph.meta = meta
    return graph, build.saturated


def image_words(images, indices) -> np.ndarray:
    """(N, C, H, W) uint8 bytes of letterboxed images (`data.detection_batches.DetectionImages`,
    the resized image on grey at the network size, as the float model reads it): the input
    words as they are (a copy in int64 would be 8 times the memory), in H, W, C memory order.
    The engine keeps that channels-last layout through the network, where PyTorch's CPU
    convolutions run about twice as fast (the words are the same)."""
    return images.rendered(indices)[0].transpose(0, 3, 1, 2)
