"""maxpool: y = the largest word of each window's in-image positions (padding never wins).

inputs [x] (C, H, W); attrs `size` (K), `stride`, `pad` ([top, left, bottom, right], each in
0..K-1). y[c,oy,ox] = max of x[c, oy*stride - top + ky, ox*stride - left + kx] over the
ky, kx < K whose position lies inside the image: padded positions are ignored (Darknet
fills them with -inf). Hout = (H + top + bottom - K) // stride + 1.
Darknet pads by size - 1 at the bottom/right (its offset -padding/2 is 0 for size 2): its
size-2 stride-1 pool is pad [0, 0, 1, 1] (H x W in, H x W out); its 2x2 stride-2 pool is
pad [0, 0, 1, 1] too (H/2 on even sizes, as pad 0; (H+1)/2 on odd).
The output format equals the input format (bits, exp, signedness): no word changes.
In the accelerator it moves feature maps only: memory traffic, no compute.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from toolchain.fixedpoint.ops import attributes
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words, traffic_only

KIND = "maxpool"


def output_shape(op, input_shapes, params=None) -> tuple:
    c, h, w = attributes.one_input(op, input_shapes)
    size = attributes.integer(op, "size", 1)
    return (c,) + attributes.window(op, h, w, size, attributes.integer(op, "stride", 1),
                                    attributes.pad(op, below=size))


def check(graph, op) -> str | None:
    return attributes.checked(graph, op, output_shape, attributes.words_kept)


def kernel(graph, op, args, fmt):
    x = attributes.kept_input(graph, op, args, fmt)
    size, stride = int(op.attrs["size"]), int(op.attrs["stride"])
    top, left, bottom, right = attributes.pad(op, below=size)
    if x.is_floating_point():
        h, w = x.shape[2], x.shape[3]
        unreached = (top == left == 0 and (h + bottom - size) // stride == (h - size) // stride
                     and (w + right - size) // stride == (w - size) // stride)
        if unreached:                           # no window reaches the padding: pool the words as they are
            return F.max_pool2d(x, size, stride), 0
        xp = F.pad(x, (left, right, top, bottom), value=-float("inf"))
        return F.max_pool2d(xp, size, stride), 0
    xp = F.pad(x, (left, right, top, bottom), value=torch.iinfo(x.dtype).min)
    hout, wout = (xp.shape[2] - size) // stride + 1, (xp.shape[3] - size) // stride + 1
    out = None
    for ky in range(size):
        for kx in range(size):
            tap = xp[:, :, ky:ky + stride * (hout - 1) + 1:stride, kx:kx + stride * (wout - 1) + 1:stride]
            out = tap.clone() if out is None else torch.maximum(out, tap)
    return out, 0


def reference(graph, op, args):
    size, stride = int(op.attrs["size"]), int(op.attrs["stride"])
    top, left, bottom, right = op.attrs.get("pad", [0, 0, 0, 0])
    out = []
    for sample in args[0]:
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
    return out, 0


def describe(graph, op) -> dict:
    size = int(op.attrs["size"])
    return {"inputs": list(op.inputs), "size": size, **attributes.window_text(op, size),
            "padding": ("padded positions are ignored (never win): the max is over the window's positions "
                        "inside the image"),
            "rule": f"{op.output}[c, oy, ox] = the largest {op.inputs[0]} word of the window; "
                    "the output format is the input's, no word changes"}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_SIZE", described["size"], "the window is SIZE x SIZE")] + \
        attributes.window_constants(prefix, described)


def example(rng):
    x = random_format(rng, 2, 12)
    size = int(rng.integers(1, 4))
    stride = int(rng.integers(1, 3))
    pad = [int(p) for p in rng.integers(0, size, 4)]
    c, h, w = int(rng.integers(1, 4)), int(rng.integers(size, 8)), int(rng.integers(size, 8))
    out = (c, (h + pad[0] + pad[2] - size) // stride + 1, (w + pad[1] + pad[3] - size) // stride + 1)
    description, words = one_op_graph(KIND, {"x": (x, (c, h, w))}, (x, out),
                                      attrs={"size": size, "stride": stride, "pad": pad})
    return description, words, {"x": random_words(rng, x, (3, c, h, w))}


def surrogate(graph, op, args, params):
    """The same max on real words (padding never wins): it moves words, so it is its own surrogate."""
    size, stride = int(op.attrs["size"]), int(op.attrs["stride"])
    top, left, bottom, right = attributes.pad(op, below=size)
    return F.max_pool2d(F.pad(args[0], (left, right, top, bottom), value=-float("inf")), size, stride)


SPEC = OpSpec(KIND, check, kernel, reference, describe, constants, example, cost=traffic_only,
              output_shape=output_shape, surrogate=surrogate, hls="maxpool.cpp", layer="pool")
