"""leaky: y = requantize(x * 2^s where x >= 0, x * m where x < 0): slope m / 2^s, integers only.

inputs [x] (C, H, W); attrs `multiplier` (int m), `shift` (int s, 0..62); the slope is
m / 2^s (Darknet's 0.1 as 13/128 or 205/2048, see `leaky_slope`). With x at exponent e:
    t = x * 2^s   where x >= 0
    t = x * m     where x < 0                          (an integer at exponent e + s)
    y = fit(shift_round(t, e + s - y.exp, y.rounding), y)   (= `requantize`)
It is the output stage of a leaky conv layer: the accelerator writes its words.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.ops import attributes, conv2d, literal
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words

KIND = "leaky"


def leaky_slope(slope: float, bits: int) -> tuple[int, int]:
    """The nearest m / 2^s to `slope` (>= 0) with 0 <= m < 2^bits; of equally near ones the
    smallest shift (so the fraction is in lowest terms): leaky_slope(0.1, 4) = (13, 7),
    leaky_slope(0.1, 8) = (205, 11)."""
    if not slope >= 0 or not np.isfinite(slope):
        raise ValueError(f"leaky slope {slope!r} must be a finite number >= 0")
    if not 1 <= bits <= 62:
        raise ValueError(f"multiplier width {bits} is outside 1..62")
    best = None
    for shift in range(0, 63):
        m = int(np.floor(slope * 2.0 ** shift + 0.5))
        if m >= 1 << bits:
            break
        error = abs(m / 2.0 ** shift - slope)
        if best is None or error < best[0]:
            best = (error, m, shift)
    if best is None:
        raise ValueError(f"leaky slope {slope} needs more than {bits} bits even unshifted")
    return best[1], best[2]


def output_shape(op, input_shapes, params=None) -> tuple:
    c, h, w = attributes.one_input(op, input_shapes)
    attributes.integer(op, "multiplier")
    if attributes.integer(op, "shift", 0) > 62:
        raise ValueError(f"op {op.name} (leaky): shift {op.attrs['shift']} is above 62")
    return (c, h, w)


def check(graph, op) -> str | None:
    return attributes.checked(graph, op, output_shape)


def _input_bound(graph, op, x) -> float:
    """The largest |word| op's input can hold: from its producer's bound when a conv2d wrote
    it (a 32-bit accumulator holds far smaller sums than its format allows, and a narrower
    exact type is faster), else from the words themselves."""
    producer = next((o for o in graph.ops if o.output == op.inputs[0]), None)
    bound = conv2d.sum_bound(graph, producer) if producer is not None else None
    return float(bound) if bound is not None else float(exact.largest_word_of(x))


def kernel(graph, op, args, fmt):
    (x,) = args
    x_fmt = graph.tensors[op.inputs[0]].format
    m, s = int(op.attrs["multiplier"]), int(op.attrs["shift"])
    shift = x_fmt.exp + s - fmt.exp          # t (at exp x.exp + s) is shifted right by this into y
    dtype = exact.exact_dtype(_input_bound(graph, op, x) * max(1 << s, abs(m)) + 2.0 ** max(shift, 0) + 1)
    if not dtype.is_floating_point:
        x = x.to(torch.int64)
        return exact.requantize(torch.where(x >= 0, x * (1 << s), x * m), x_fmt.exp + s, fmt)
    # v = x * 2^(s - shift) (a power of two: exact), then where x < 0 times m / 2^s, which is
    # x * m / 2^shift, exact while x * m is an integer below the bound: v = t / 2^shift, rounded
    # in place as `format.shift_round` rounds. One new buffer, every other pass in place (a
    # fresh feature map costs more to allocate than to compute).
    # Elementwise, so computed on the words in their memory order: a channels-last map as
    # its contiguous (N, H, W, C) view, where every pass and the range check run at full speed.
    last = x.dim() == 4 and not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last)
    dense = x.permute(0, 2, 3, 1) if last else x
    v = dense.to(dtype, copy=True).mul_(2.0 ** (s - shift))
    F.leaky_relu(v, m / 2 ** s, inplace=True)
    if shift > 0:
        exact.round_in_place(v, fmt.rounding)
    v, count = exact.fit(v, fmt, in_place=True)
    v = v.to(exact.exact_dtype(exact.largest_word(fmt) + 1))
    return (v.permute(0, 3, 1, 2) if last else v), count


def reference(graph, op, args):
    x_fmt, out = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    m, s = int(op.attrs["multiplier"]), int(op.attrs["shift"])
    return literal.each_word(args[0], lambda v: literal.requantize(v * 2 ** s if v >= 0 else v * m, x_fmt.exp + s,
                                                                   out))


def describe(graph, op) -> dict:
    x, y = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    m, s = int(op.attrs["multiplier"]), int(op.attrs["shift"])
    shift = x.exp + s - y.exp                      # > 0: t has more fraction bits than y, shift right
    xn = op.inputs[0]
    scale = (f"t = {xn} << {s} where {xn} >= 0, {xn} * {m} where {xn} < 0; "
             f"y = requantize(t) from exp {xn}.exp + {s} = {x.exp + s}: ")
    return {"inputs": list(op.inputs), "multiplier": m, "shift": s, "slope": m / 2 ** s, "slope_text": f"{m} / 2^{s}",
            "output_shift": abs(shift), "direction": "right" if shift > 0 else "left" if shift < 0 else "none",
            "rounding": y.rounding if shift > 0 else "exact", "overflow": y.overflow,
            "rule": scale + (f"{op.output} = {y.overflow}_{y.bits}(round_{y.rounding}(t >> {shift}))" if shift > 0
                             else f"{op.output} = {y.overflow}_{y.bits}(t << {-shift})")}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_MULTIPLIER", described["multiplier"], f"slope {described['slope_text']} for x < 0"),
            (f"{prefix}_SLOPE_SHIFT", described["shift"], "slope = MULTIPLIER / 2^SLOPE_SHIFT; x >= 0 is "
                                                          "shifted left by it"),
            (f"{prefix}_SHIFT", attributes.signed_shift(described["output_shift"], described["direction"]),
             described["rule"])]


def example(rng):
    x, y = random_format(rng, 2, 16), random_format(rng, 2, 10)
    m, s = leaky_slope(float(rng.choice([0.1, 0.125, 0.3, 1.0])), int(rng.integers(1, 9)))
    shape = (int(rng.integers(1, 4)), int(rng.integers(1, 6)), int(rng.integers(1, 6)))
    description, words = one_op_graph(KIND, {"x": (x, shape)}, (y, shape), attrs={"multiplier": m, "shift": s})
    return description, words, {"x": random_words(rng, x, (3,) + shape)}


def surrogate(graph, op, args, params):
    x_fmt, y_fmt = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    slope = int(op.attrs["multiplier"]) / 2 ** int(op.attrs["shift"])
    return F.leaky_relu(args[0], slope) * 2.0 ** (y_fmt.exp - x_fmt.exp)


SPEC = OpSpec(KIND, check, kernel, reference, describe, constants, example, activation=True,
              output_shape=output_shape, surrogate=surrogate, hls="leaky.cpp")
