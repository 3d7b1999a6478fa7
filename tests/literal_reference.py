"""The slow literal reference of the CNN's integer ops, and of a whole graph made of them.

Written from `toolchain/fixedpoint/cnn_ops.py`'s docstring alone: nested Python loops over
output positions, Python ints, no torch, no numpy arithmetic. Tests compare the engine with
it word for word and saturation event for event (`test_cnn_ops` op by op,
`test_darknet_accelerator` on the graph of a whole Darknet model). Tensors are nested lists
[n][c][y][x].
"""

from conftest import ref_shift

from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Param


def ref_fit(value: int, fmt: Fixed) -> tuple[int, int]:
    if fmt.min_int <= value <= fmt.max_int:
        return value, 0
    if fmt.overflow == "saturate":
        return (fmt.min_int if value < fmt.min_int else fmt.max_int), 1
    span = 1 << fmt.bits
    value %= span
    return (value - span if fmt.signed and value > fmt.max_int else value), 1


def ref_requantize(value: int, from_exp: int, fmt: Fixed) -> tuple[int, int]:
    return ref_fit(ref_shift(value, from_exp - fmt.exp, fmt.rounding), fmt)


def ref_conv2d(x, weight: Param, bias: Param, acc: Fixed, stride: int, pad) -> tuple[list, int]:
    """x: nested lists [n][ci][y][x]. The exact sum from the preload, fitted once."""
    top, left, bottom, right = pad
    w = weight.words.tolist()
    cout, cin, k = len(w), len(w[0]), len(w[0][0])
    events = 0
    preload = []
    for co in range(cout):
        word, over = ref_requantize(int(bias.words[co]), bias.format.exp, acc)
        preload.append((word, over))
    out = []
    for sample in x:
        h, wd = len(sample[0]), len(sample[0][0])
        hout, wout = (h + top + bottom - k) // stride + 1, (wd + left + right - k) // stride + 1
        planes = []
        for co in range(cout):
            rows = []
            for oy in range(hout):
                row = []
                for ox in range(wout):
                    total, over = preload[co]
                    events += over
                    for ci in range(cin):
                        for ky in range(k):
                            iy = oy * stride - top + ky
                            if not 0 <= iy < h:
                                continue
                            for kx in range(k):
                                ix = ox * stride - left + kx
                                if 0 <= ix < wd:
                                    total += sample[ci][iy][ix] * w[co][ci][ky][kx]
                    word, over = ref_fit(total, acc)
                    events += over
                    row.append(word)
                rows.append(row)
            planes.append(rows)
        out.append(planes)
    return out, events


def ref_leaky(x, x_fmt: Fixed, m: int, s: int, out: Fixed) -> tuple[list, int]:
    events = 0

    def one(v):
        nonlocal events
        t = v * 2 ** s if v >= 0 else v * m
        word, over = ref_requantize(t, x_fmt.exp + s, out)
        events += over
        return word
    return [[[[one(v) for v in row] for row in plane] for plane in sample] for sample in x], events


def ref_maxpool(x, size: int, stride: int, pad) -> list:
    top, left, bottom, right = pad
    out = []
    for sample in x:
        planes = []
        for plane in sample:
            h, w = len(plane), len(plane[0])
            hout, wout = (h + top + bottom - size) // stride + 1, (w + left + right - size) // stride + 1
            rows = []
            for oy in range(hout):
                row = []
                for ox in range(wout):
                    best = None
                    for ky in range(size):
                        for kx in range(size):
                            iy, ix = oy * stride - top + ky, ox * stride - left + kx
                            if 0 <= iy < h and 0 <= ix < w and (best is None or plane[iy][ix] > best):
                                best = plane[iy][ix]
                    row.append(best)
                rows.append(row)
            planes.append(rows)
        out.append(planes)
    return out


def ref_upsample(x, stride: int) -> list:
    return [[[[plane[oy // stride][ox // stride] for ox in range(len(plane[0]) * stride)]
              for oy in range(len(plane) * stride)] for plane in sample] for sample in x]


def ref_concat(*xs) -> list:
    return [sum((x[n] for x in xs), []) for n in range(len(xs[0]))]


def ref_requantize_map(x, from_exp: int, fmt: Fixed) -> tuple[list, int]:
    events = 0

    def one(v):
        nonlocal events
        word, over = ref_requantize(v, from_exp, fmt)
        events += over
        return word
    return [[[[one(v) for v in row] for row in plane] for plane in sample] for sample in x], events


def run_graph(graph: IntegerGraph, inputs: dict) -> tuple[dict, dict]:
    """Every tensor of a CNN graph (conv2d, leaky, maxpool, upsample, concat, requantize) as
    nested lists, and its saturation events, op after op by the references above."""
    values = {name: words.tolist() for name, words in inputs.items()}
    events = {}
    for op in graph.ops:
        args = [values[n] for n in op.inputs]
        fmt = graph.tensors[op.output].format
        in_fmt = graph.tensors[op.inputs[0]].format
        count = 0
        if op.kind == "conv2d":
            out, count = ref_conv2d(args[0], graph.param(op, "weight"), graph.param(op, "bias"), fmt,
                                    op.attrs["stride"], op.attrs["pad"])
        elif op.kind == "leaky":
            out, count = ref_leaky(args[0], in_fmt, op.attrs["multiplier"], op.attrs["shift"], fmt)
        elif op.kind == "requantize":
            out, count = ref_requantize_map(args[0], in_fmt.exp, fmt)
        elif op.kind == "maxpool":
            out = ref_maxpool(args[0], op.attrs["size"], op.attrs["stride"], op.attrs["pad"])
        elif op.kind == "upsample":
            out = ref_upsample(args[0], op.attrs["stride"])
        elif op.kind == "concat":
            out = ref_concat(*args)
        else:
            raise ValueError(f"no literal reference for {op.kind}")
        values[op.output], events[op.output] = out, count
    return values, events
