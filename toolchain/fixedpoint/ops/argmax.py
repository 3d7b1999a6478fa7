"""argmax: y = the index of the largest of x's last axis (the max circuit).

inputs [x]; attr `ties`: first (default: the running maximum is replaced only by a strictly
greater word, so of equal maxima the lowest index wins) or last (greater or equal: the
highest index wins). The output is the index, an unsigned word.
"""

from __future__ import annotations

import torch

from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words

TIES = ("first", "last")


def check(graph, op) -> str | None:
    if op.attrs.get("ties", "first") not in TIES:
        return f"op {op.name} (argmax): ties {op.attrs['ties']!r} is not first or last"
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    # torch.argmax returns the first of equal maxima: the lowest index wins a tie ("first");
    # for "last", the first maximum of the reversed outputs is the last one.
    if op.attrs.get("ties", "first") == "last":
        return (x.shape[-1] - 1 - torch.argmax(x.flip(-1), dim=-1)).to(torch.float32), 0
    return torch.argmax(x, dim=-1).to(torch.float32), 0


def reference(graph, op, args):
    last = op.attrs.get("ties", "first") == "last"

    def pick(row):
        if isinstance(row[0], list):
            return [pick(r) for r in row]
        best = 0
        for k in range(1, len(row)):
            if row[k] > row[best] or (last and row[k] == row[best]):
                best = k
        return best
    return pick(args[0]), 0


def describe(graph, op) -> dict:
    n = graph.tensors[op.inputs[0]].shape[-1]
    ties = op.attrs.get("ties", "first")
    return {"ties": ties, "order": f"outputs 0..{n - 1}",
            "rule": ("the running maximum starts at output 0 and is replaced only by a strictly greater output, "
                     "so of equal maxima the lowest index wins") if ties == "first" else
                    "the running maximum is replaced by a greater or equal output: the highest index wins"}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_TIES_FIRST", int(described["ties"] == "first"), described["rule"])]


def example(rng):
    x = random_format(rng, 1, 4)             # few bits: ties are common
    n = int(rng.integers(1, 7))
    description, words = one_op_graph("argmax", {"x": (x, (n,))}, (random_format(rng, 4, 4, signed=False), ()),
                                      attrs={"ties": TIES[int(rng.integers(2))]})
    return description, words, {"x": random_words(rng, x, (9, n))}


SPEC = OpSpec("argmax", check, kernel, reference, describe, constants, example)
