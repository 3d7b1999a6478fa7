"""The bit-true engine: runs an integer graph exactly as the hardware computes it.

Each op is computed by its kernel in `fixedpoint/ops/` (looked up by kind); this module
carries the words from op to op, in chunks of samples, and drops what no later op reads.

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

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops import REGISTRY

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
        values[name] = inputs[name].to(exact.exact_dtype(exact.largest_word(fmt) + 1))
    saturated = {}
    for i, op in enumerate(graph.ops):
        out_fmt = graph.tensors[op.output].format
        values[op.output], saturated[op.output] = REGISTRY[op.kind].kernel(graph, op, [values[n] for n in op.inputs],
                                                                             out_fmt)
        for name in set(op.inputs):
            if last_read[name] == i and name not in keep:
                del values[name]
    return Run(values, saturated)


def run_reference(graph: IntegerGraph, inputs: dict[str, np.ndarray]) -> tuple[dict, dict]:
    """Every tensor as nested lists of Python ints, and its saturation events, op after op by
    the ops' slow literal references (`reference` in each op's module): what `run` must equal
    word for word and event for event, on any graph."""
    values = {name: np.asarray(words).tolist() for name, words in inputs.items()}
    events = {}
    for op in graph.ops:
        values[op.output], events[op.output] = REGISTRY[op.kind].reference(graph, op, [values[n] for n in op.inputs])
    return values, events
