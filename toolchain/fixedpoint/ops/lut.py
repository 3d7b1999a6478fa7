"""lut: y = table[x & (2^bits - 1)]: the address word's bit pattern picks the table entry.

inputs [x] (the address, any shape); param `table` of 2^bits words in y's format (the
activation ROM); attr `function` (optional: what the table holds, for the contract). Words
0..max read entries 0..max; for a signed address, words min..-1 read the upper half.
"""

from __future__ import annotations

import numpy as np
import torch

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.ops import literal
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words


def check(graph, op) -> str | None:
    if len(op.inputs) != 1 or set(op.params) != {"table"}:
        return f"op {op.name} (lut): takes one input and param table"
    depth, table = 1 << graph.tensors[op.inputs[0]].format.bits, graph.param(op, "table")
    if table.words.shape != (depth,):
        return f"op {op.name} (lut): table shape {list(table.words.shape)} is not ({depth},) for its address"
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    table = graph.param(op, "table")
    address_fmt = graph.tensors[op.inputs[0]].format
    # The word's bit pattern is the address: x & (2^bits - 1) picks the same entry as
    # x - min_int does in the table reordered by value, which needs no bit operation.
    by_value = np.roll(table.words, -address_fmt.min_int) if address_fmt.signed else table.words
    values = torch.as_tensor(by_value).to(exact.exact_dtype(exact.largest_word(fmt) + 1))
    address = (x - address_fmt.min_int).to(torch.int64)
    return values.index_select(0, address.reshape(-1)).reshape(x.shape), 0   # faster than values[address]


def reference(graph, op, args):
    table = graph.param(op, "table").words.tolist()
    depth = 1 << graph.tensors[op.inputs[0]].format.bits
    return literal.each_word(args[0], lambda v: (table[v % depth], 0))


def describe(graph, op) -> dict:
    address = graph.tensors[op.inputs[0]].format
    table = op.params["table"]
    depth = 1 << address.bits
    rule = (f"{table}[pattern], pattern = the {address.bits}-bit two's complement pattern of the address word: "
            f"words 0..{address.max_int} read entries 0..{address.max_int}, words {address.min_int}..-1 read "
            f"entries {address.max_int + 1}..{depth - 1}") if address.signed else f"{table}[address]"
    return {"table": table, "depth": depth, "addressing": rule, **({"function": op.attrs["function"]}
                                                                   if "function" in op.attrs else {})}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_DEPTH", described["depth"], described["addressing"])]


def example(rng):
    address, y = random_format(rng, 1, 8, exp=(0, 4)), random_format(rng, 2, 10)
    n = int(rng.integers(1, 9))
    description, words = one_op_graph("lut", {"x": (address, (n,))}, (y, (n,)),
                                      {"table": (y, random_words(rng, y, (1 << address.bits,)))})
    return description, words, {"x": random_words(rng, address, (6, n))}


def surrogate(graph, op, args, params):
    """The table's words at the address, with the table's own slope there as the gradient (its
    central difference, one-sided at the ends: a ROM sigmoid's derivative, read from the ROM)."""
    (x,) = args
    address_fmt = graph.tensors[op.inputs[0]].format
    table = graph.param(op, "table").words
    by_value = np.roll(table, -address_fmt.min_int) if address_fmt.signed else table
    slope = np.gradient(by_value.astype(np.float64)) if len(by_value) > 1 else np.zeros(1)
    index = (x.detach() - address_fmt.min_int).to(torch.int64)
    values = torch.as_tensor(by_value, dtype=torch.float64)[index]
    return values + (x - x.detach()) * torch.as_tensor(slope)[index]


SPEC = OpSpec("lut", check, kernel, reference, describe, constants, example, surrogate=surrogate)
