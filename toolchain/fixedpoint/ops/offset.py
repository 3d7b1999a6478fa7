"""offset: y = x - attrs.offset, an integer subtraction (e.g. a code's top bit inverted).

inputs [x]; attr `offset` (an integer). The difference is saturated or wrapped into y's
format. For an unsigned B-bit x, a signed B-bit y and offset 2^(B-1) it is the same as
inverting the top bit and reading the pattern as two's complement.
"""

from __future__ import annotations

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.ops import attributes, literal
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words


def check(graph, op) -> str | None:
    try:
        attributes.integer(op, "offset")
    except ValueError as exc:
        return str(exc)
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    dtype = exact.exact_dtype(exact.largest_word(graph.tensors[op.inputs[0]].format) + abs(op.attrs["offset"]) + 1)
    return exact.fit(x.to(dtype) - op.attrs["offset"], fmt)


def reference(graph, op, args):
    fmt = graph.tensors[op.output].format
    return literal.each_word(args[0], lambda v: literal.fit(v - op.attrs["offset"], fmt))


def describe(graph, op) -> dict:
    source, target = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    offset = op.attrs["offset"]
    top_bit = (not source.signed and target.signed and source.bits == target.bits
               and offset == 1 << (source.bits - 1))
    return {"offset": offset, "overflow": target.overflow,
            "rule": (f"{op.output} = {op.inputs[0]} - {offset}, an integer subtraction (the value changes, not "
                     "only its label)" + (f"; for {source.bits}-bit words the same as inverting the top bit and "
                                          "reading the pattern as two's complement" if top_bit else ""))}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_OFFSET", described["offset"], described["rule"])]


def example(rng):
    x = random_format(rng, 2, 10, signed=False, exp=(0, 0))
    y = random_format(rng, 2, 10, signed=True, exp=(0, 0))
    n = int(rng.integers(1, 9))
    description, words = one_op_graph("offset", {"x": (x, (n,))}, (y, (n,)),
                                      attrs={"offset": int(rng.integers(-4, 1 << x.bits))})
    return description, words, {"x": random_words(rng, x, (5, n))}


def surrogate(graph, op, args, params):
    return args[0] - op.attrs["offset"]


SPEC = OpSpec("offset", check, kernel, reference, describe, constants, example, surrogate=surrogate)
