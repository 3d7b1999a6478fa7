"""upsample: y = each word repeated stride x stride (nearest neighbour).

inputs [x] (C, H, W); attr `stride` (S). y[c, oy, ox] = x[c, oy // S, ox // S]; shape
(C, H*S, W*S); the format is the input's (no word changes). Memory traffic only.
"""

from __future__ import annotations

from toolchain.fixedpoint.ops import attributes
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words, traffic_only

KIND = "upsample"


def output_shape(op, input_shapes, params=None) -> tuple:
    c, h, w = attributes.one_input(op, input_shapes)
    stride = attributes.integer(op, "stride", 1)
    return (c, h * stride, w * stride)


def check(graph, op) -> str | None:
    return attributes.checked(graph, op, output_shape, attributes.words_kept)


def kernel(graph, op, args, fmt):
    x = attributes.kept_input(graph, op, args, fmt)
    s = int(op.attrs["stride"])
    n, c, h, w = x.shape
    return x[:, :, :, None, :, None].expand(n, c, h, s, w, s).reshape(n, c, h * s, w * s), 0


def reference(graph, op, args):
    stride = int(op.attrs["stride"])
    return [[[[plane[oy // stride][ox // stride] for ox in range(len(plane[0]) * stride)]
              for oy in range(len(plane) * stride)] for plane in sample] for sample in args[0]], 0


def describe(graph, op) -> dict:
    stride = int(op.attrs["stride"])
    return {"inputs": list(op.inputs), "stride": stride,
            "rule": f"{op.output}[c, oy, ox] = {op.inputs[0]}[c, oy // {stride}, ox // {stride}] "
                    f"(nearest neighbour: each word repeated {stride} x {stride}; the format is the input's)"}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_STRIDE", described["stride"], "")]


def example(rng):
    x = random_format(rng, 2, 12)
    s, c, h, w = int(rng.integers(1, 4)), int(rng.integers(1, 4)), int(rng.integers(1, 5)), int(rng.integers(1, 5))
    description, words = one_op_graph(KIND, {"x": (x, (c, h, w))}, (x, (c, h * s, w * s)), attrs={"stride": s})
    return description, words, {"x": random_words(rng, x, (2, c, h, w))}


def surrogate(graph, op, args, params):
    s = int(op.attrs["stride"])
    n, c, h, w = args[0].shape
    return args[0][:, :, :, None, :, None].expand(n, c, h, s, w, s).reshape(n, c, h * s, w * s)


SPEC = OpSpec(KIND, check, kernel, reference, describe, constants, example, cost=traffic_only,
              output_shape=output_shape, surrogate=surrogate, hls="upsample.cpp", layer="upsample")
