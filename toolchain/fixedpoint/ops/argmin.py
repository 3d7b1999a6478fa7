"""argmin: y = the index of the smallest of x's last axis; of equal minima the lowest index.

inputs [x]; no attrs. The running minimum starts at output 0 and is replaced only by a
strictly smaller word. Follows `interval_distance`, whose keys all differ.
"""

from __future__ import annotations

import torch

from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words


def check(graph, op) -> str | None:
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    return torch.argmin(x, dim=-1).to(torch.float32), 0       # the first of equal minima: the lowest index


def reference(graph, op, args):
    def pick(row):
        if isinstance(row[0], list):
            return [pick(r) for r in row]
        best = 0
        for k in range(1, len(row)):
            if row[k] < row[best]:
                best = k
        return best
    return pick(args[0]), 0


def describe(graph, op) -> dict:
    n = graph.tensors[op.inputs[0]].shape[-1]
    return {"ties": "first", "order": f"outputs 0..{n - 1}",
            "rule": ("the running minimum starts at output 0 and is replaced only by a strictly smaller output, "
                     "so of equal minima the lowest index wins")}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_TIES_FIRST", 1, described["rule"])]


def example(rng):
    x = random_format(rng, 1, 4)
    n = int(rng.integers(1, 7))
    description, words = one_op_graph("argmin", {"x": (x, (n,))}, (random_format(rng, 4, 4, signed=False), ()))
    return description, words, {"x": random_words(rng, x, (9, n))}


SPEC = OpSpec("argmin", check, kernel, reference, describe, constants, example)
