"""concat: y = the inputs stacked on the channel axis in order (Darknet's route).

inputs [a, b, ...] (C_i, H, W), their H, W equal. Every input must have the output's format
(bits, exp, signedness): a route of different exponents needs requantize ops before it,
inserted by whoever builds the graph. No word changes; memory traffic only.
"""

from __future__ import annotations

import torch

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.ops import attributes
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words, traffic_only

KIND = "concat"


def output_shape(op, input_shapes, params=None) -> tuple:
    if not input_shapes:
        raise ValueError(f"op {op.name} (concat): no inputs")
    shapes = [attributes.chw(op, s) for s in input_shapes]
    if len({s[1:] for s in shapes}) != 1:
        raise ValueError(f"op {op.name} (concat): inputs of different H x W {[list(s) for s in shapes]}")
    return (sum(s[0] for s in shapes),) + shapes[0][1:]


def format_problem(op, input_formats, out) -> str | None:
    return attributes.words_kept(op, input_formats, out, route=True)


def check(graph, op) -> str | None:
    return attributes.checked(graph, op, output_shape, format_problem)


def kernel(graph, op, args, fmt):
    problem = format_problem(op, [graph.tensors[n].format for n in op.inputs], fmt)
    if problem:
        raise ValueError(problem)
    dtype = exact.exact_dtype(exact.largest_word(fmt) + 1)
    return torch.cat([a.to(dtype) for a in args], dim=1), 0


def reference(graph, op, args):
    return [sum((x[n] for x in args), []) for n in range(len(args[0]))], 0


def describe(graph, op) -> dict:
    channels, first = [], 0
    for name in op.inputs:
        count = int(graph.tensors[name].shape[0])
        channels.append({"input": name, "channels": f"{first}..{first + count - 1}"})
        first += count
    return {"inputs": list(op.inputs), "axis": "channel", "channels": channels,
            "rule": (f"{op.output} = {', '.join(op.inputs)} stacked on the channel axis in this order; every input "
                     "has the output's format (bits, exp, signedness), so no word changes")}


def constants(prefix, described) -> list[tuple]:
    return []                                   # it moves no word


def example(rng):
    x = random_format(rng, 2, 12)
    h, w = int(rng.integers(1, 5)), int(rng.integers(1, 5))
    channels = [int(c) for c in rng.integers(1, 4, int(rng.integers(1, 4)))]
    inputs = {f"x{i}": (x, (c, h, w)) for i, c in enumerate(channels)}
    description, words = one_op_graph(KIND, inputs, (x, (sum(channels), h, w)))
    return description, words, {name: random_words(rng, x, (2,) + shape) for name, (_, shape) in inputs.items()}


def surrogate(graph, op, args, params):
    return torch.cat(args, dim=1)


SPEC = OpSpec(KIND, check, kernel, reference, describe, constants, example, cost=traffic_only,
              output_shape=output_shape, surrogate=surrogate, hls="concat.cpp", layer="route")
