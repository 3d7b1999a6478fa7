"""requantize: y = x shifted to the output exponent, rounded and saturated/wrapped.

inputs [x] of any shape; no attrs. With s = x.exp - y.exp: s > 0 shifts right by s with
y's rounding, s < 0 shifts left (exact), then y's overflow keeps the word in y's bits.
It is also the output stage of a linear conv layer and the alignment before a route.
"""

from __future__ import annotations

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.ops import literal
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words


def check(graph, op) -> str | None:
    if len(op.inputs) != 1:
        return f"op {op.name} (requantize): takes one input, has {len(op.inputs)}"
    if tuple(graph.tensors[op.inputs[0]].shape) != tuple(graph.tensors[op.output].shape):
        return (f"op {op.name} (requantize) writes {op.output} of shape {list(graph.tensors[op.output].shape)}, "
                f"its input gives {list(graph.tensors[op.inputs[0]].shape)}")
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    return exact.requantize(x, graph.tensors[op.inputs[0]].format.exp, fmt)


def reference(graph, op, args):
    from_exp, fmt = graph.tensors[op.inputs[0]].format.exp, graph.tensors[op.output].format
    return literal.each_word(args[0], lambda v: literal.requantize(v, from_exp, fmt))


def describe(graph, op) -> dict:
    source, target = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    shift = source.exp - target.exp
    return {"shift": abs(shift), "direction": "right" if shift > 0 else "left" if shift < 0 else "none",
            "rounding": target.rounding if shift > 0 else "exact", "overflow": target.overflow,
            "rule": (f"{op.output} = {target.overflow}_{target.bits}(round_{target.rounding}({op.inputs[0]} >> "
                     f"{shift}))" if shift > 0 else
                     f"{op.output} = {target.overflow}_{target.bits}({op.inputs[0]} << {-shift})")}


def constants(prefix, described) -> list[tuple]:
    signed_shift = described["shift"] * (-1 if described["direction"] == "left" else 1)
    return [(f"{prefix}_SHIFT", signed_shift, described["rule"])]


def example(rng):
    x, y = random_format(rng, 2, 20), random_format(rng, 2, 12)
    shape = (int(rng.integers(1, 4)), int(rng.integers(1, 5)), int(rng.integers(1, 5)))
    description, words = one_op_graph("requantize", {"x": (x, shape)}, (y, shape))
    return description, words, {"x": random_words(rng, x, (3,) + shape)}


def surrogate(graph, op, args, params):
    return args[0] * 2.0 ** (graph.tensors[op.output].format.exp - graph.tensors[op.inputs[0]].format.exp)


SPEC = OpSpec("requantize", check, kernel, reference, describe, constants, example, activation=True,
              surrogate=surrogate, hls="requantize.cpp")
