"""The ops' slow literal references, called by their attributes as the CNN op tests call them.

The references themselves live beside each op (`reference` in `toolchain/fixedpoint/ops/*.py`,
written from the op's text alone: nested Python loops, Python ints, no torch); these wrap one
op in a graph of its own so a test can name the attributes directly. Tensors are nested
lists [n][c][y][x].
"""

from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.fixedpoint.ops import literal, spec


def _reference(kind, args, in_fmts, out_fmt, params=None, attrs=None):
    names = [f"x{i}" for i in range(len(args))]
    tensors = {name: Tensor(fmt, ()) for name, fmt in zip(names, in_fmts)} | {"y": Tensor(out_fmt, ())}
    params = params or {}
    op = Op(kind, kind, names, "y", {role: role for role in params}, attrs or {})
    return spec(kind).reference(IntegerGraph(names, ["y"], tensors, params, [op]), op, list(args))


def ref_requantize(value: int, from_exp: int, fmt: Fixed) -> tuple[int, int]:
    return literal.requantize(value, from_exp, fmt)


def ref_conv2d(x, weight: Param, bias: Param, acc: Fixed, stride: int, pad) -> tuple[list, int]:
    return _reference("conv2d", [x], [Fixed(2, acc.exp - weight.format.exp)], acc, {"weight": weight, "bias": bias},
                      {"stride": stride, "pad": list(pad)})


def ref_leaky(x, x_fmt: Fixed, m: int, s: int, out: Fixed) -> tuple[list, int]:
    return _reference("leaky", [x], [x_fmt], out, attrs={"multiplier": m, "shift": s})


def ref_maxpool(x, size: int, stride: int, pad) -> list:
    return _reference("maxpool", [x], [Fixed(2, 0)], Fixed(2, 0), attrs={"size": size, "stride": stride,
                                                                            "pad": list(pad)})[0]


def ref_upsample(x, stride: int) -> list:
    return _reference("upsample", [x], [Fixed(2, 0)], Fixed(2, 0), attrs={"stride": stride})[0]


def ref_concat(*xs) -> list:
    return _reference("concat", xs, [Fixed(2, 0)] * len(xs), Fixed(2, 0))[0]
