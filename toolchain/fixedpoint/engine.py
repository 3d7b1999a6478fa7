"""The bit-true engine: runs an integer graph exactly as the hardware computes it.

Words are carried in float64 (or float32) tensors, which hold integers exactly while every
partial sum stays below 2^53 (2^24): each op checks the bound its formats imply and uses the
narrowest exact type, so PyTorch's fast kernels do the arithmetic and no result differs
from integer arithmetic by a single bit. Beyond 2^53 it computes in int64.

Accumulators follow the MAC hardware: the bias is pre-loaded, then input i is added at step
i. A wrapping accumulator gives the exact sum modulo 2^bits whatever the order, so one
matrix product serves; a saturating one needs the step order only if some partial sum can
leave the range, and then the engine steps through the inputs as the MACs do.

`run(graph, inputs)` returns every tensor's words (or those named in `keep`) and, per
tensor, the number of words that had to be saturated or wrapped on the way into it (its
saturation events). Samples go through in chunks that hold at most `MEMORY_WORDS` words
of all tensors together, and a tensor no later op reads is dropped as soon as it is not
needed (unless kept): a CNN's feature maps of hundreds of images never sit in memory at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from toolchain.fixedpoint import cnn_ops, conv_pool, interval_ops
# the exact-integer primitives, also this module's public names (`engine.partial_sum_bound`, ...)
from toolchain.fixedpoint.exact import (exact_dtype, fit, largest_word, partial_sum_bound, requantize,  # noqa: F401
                                        shift_round)
from toolchain.fixedpoint.graph import IntegerGraph, Op

@dataclass
class Run:
    values: dict[str, torch.Tensor]
    saturated: dict[str, int] = field(default_factory=dict)

    def words(self, name: str) -> np.ndarray:
        return self.values[name].to(torch.int64).numpy()


MEMORY_WORDS = 1 << 25          # words of all tensors of one chunk: 32 M (128 MB in float32)
MOST_SAMPLES = 1 << 14          # samples per chunk at most (a chunk of small vectors stays in cache)


def chunk_size(graph: IntegerGraph) -> int:
    """Samples per chunk: as many as keep every tensor of the chunk within MEMORY_WORDS."""
    per_sample = sum(max(1, math.prod(t.shape)) for t in graph.tensors.values())
    return max(1, min(MOST_SAMPLES, MEMORY_WORDS // per_sample))


def run(graph: IntegerGraph, inputs: dict[str, np.ndarray | torch.Tensor], keep: list[str] | None = None,
        chunk: int | None = None) -> Run:
    """Run the graph on a batch of input words (first axis = samples), `chunk` samples at a
    time (default `chunk_size`); return the tensors named in `keep` (default: all of them)."""
    count = len(next(iter(inputs.values())))
    keep = list(graph.tensors) if keep is None else list(keep)
    chunk = chunk or chunk_size(graph)
    tensors = {name: torch.as_tensor(np.asarray(words)) for name, words in inputs.items()}
    pieces: list[Run] = []
    for start in range(0, max(count, 1), chunk):
        batch = {name: words[start:start + chunk] for name, words in tensors.items()}
        piece = _run_chunk(graph, batch, set(keep))
        pieces.append(Run({name: piece.values[name] for name in keep}, piece.saturated))
    values = {name: torch.cat([p.values[name] for p in pieces]) for name in keep}
    saturated = {name: sum(p.saturated[name] for p in pieces) for name in pieces[0].saturated}
    return Run(values, saturated)


def _run_chunk(graph: IntegerGraph, inputs: dict[str, torch.Tensor], keep: set[str]) -> Run:
    last_read = {name: i for i, op in enumerate(graph.ops) for name in op.inputs}
    values = {}
    for name in graph.inputs:
        fmt = graph.tensors[name].format
        values[name] = inputs[name].to(exact_dtype(largest_word(fmt) + 1))
    saturated = {}
    for i, op in enumerate(graph.ops):
        out_fmt = graph.tensors[op.output].format
        values[op.output], saturated[op.output] = KERNELS[op.kind](graph, op, [values[n] for n in op.inputs], out_fmt)
        for name in set(op.inputs):
            if last_read[name] == i and name not in keep:
                del values[name]
    return Run(values, saturated)


def _offset(graph, op: Op, args, fmt) -> tuple[torch.Tensor, int]:
    (x,) = args
    dtype = exact_dtype(largest_word(graph.tensors[op.inputs[0]].format) + abs(op.attrs["offset"]) + 1)
    return fit(x.to(dtype) - op.attrs["offset"], fmt)


def _requantize(graph, op: Op, args, fmt) -> tuple[torch.Tensor, int]:
    (x,) = args
    return requantize(x, graph.tensors[op.inputs[0]].format.exp, fmt)


def _lut(graph, op: Op, args, fmt) -> tuple[torch.Tensor, int]:
    (x,) = args
    table = graph.param(op, "table")
    address_fmt = graph.tensors[op.inputs[0]].format
    # The word's bit pattern is the address: x & (2^bits - 1) picks the same entry as
    # x - min_int does in the table reordered by value, which needs no bit operation.
    by_value = np.roll(table.words, -address_fmt.min_int) if address_fmt.signed else table.words
    values = torch.as_tensor(by_value).to(exact_dtype(largest_word(fmt) + 1))
    address = (x - address_fmt.min_int).to(torch.int64)
    return values.index_select(0, address.reshape(-1)).reshape(x.shape), 0   # faster than values[address]


def _argmax(graph, op: Op, args, fmt) -> tuple[torch.Tensor, int]:
    (x,) = args
    # torch.argmax returns the first of equal maxima: the lowest index wins a tie ("first");
    # for "last", the first maximum of the reversed outputs is the last one.
    if op.attrs.get("ties", "first") == "last":
        return (x.shape[-1] - 1 - torch.argmax(x.flip(-1), dim=-1)).to(torch.float32), 0
    return torch.argmax(x, dim=-1).to(torch.float32), 0


def _argmin(graph, op: Op, args, fmt) -> tuple[torch.Tensor, int]:
    (x,) = args
    return torch.argmin(x, dim=-1).to(torch.float32), 0       # the first of equal minima: the lowest index


def _dense(graph, op: Op, args, fmt) -> tuple[torch.Tensor, int]:
    (x,) = args
    x_fmt = graph.tensors[op.inputs[0]].format
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    acc_exp = x_fmt.exp + weight.format.exp
    if fmt.exp != acc_exp:
        raise ValueError(f"op {op.name}: accumulator exponent {fmt.exp} is not input + weight = {acc_exp}")
    # Pre-loading the bias aligns it to the accumulator's step (rounding if it has more fraction bits).
    preload, preload_saturated = fmt.requantize(bias.words, bias.format.exp)
    bound = float(partial_sum_bound(largest_word(x_fmt), weight.words, preload))
    dtype = exact_dtype(bound + 1)
    w = torch.as_tensor(weight.words).to(dtype)
    b = torch.as_tensor(preload).to(dtype)
    x = x.to(dtype)
    if fmt.overflow == "wrap" or (fmt.min_int <= -bound and bound <= fmt.max_int):
        # Partial sums never leave the range (or wrap, which is order-free): one product.
        # (An unsigned accumulator can dip below 0 mid-sum with a negative weight.)
        acc = b + x @ w
        acc, count = fit(acc, fmt)
        return acc, count + preload_saturated * len(x)
    # A saturating accumulator that can overflow: clamp after each input, as the MACs do.
    acc = b.expand(len(x), -1).clone()
    hit = torch.zeros_like(acc, dtype=torch.bool)
    for i in range(w.shape[0]):
        acc = acc + x[:, i:i + 1] * w[i]
        hit |= (acc < fmt.min_int) | (acc > fmt.max_int)
        acc = acc.clamp(fmt.min_int, fmt.max_int)
    return acc, int(hit.sum()) + preload_saturated * len(x)


KERNELS = {"offset": _offset, "dense": _dense, "requantize": _requantize, "lut": _lut, "argmax": _argmax,
           "argmin": _argmin,
           **cnn_ops.KERNELS,       # conv2d, leaky, maxpool, upsample, concat: see cnn_ops
           conv_pool.KIND: conv_pool.kernel, **{kind: interval_ops.kernel for kind in interval_ops.KINDS}}
