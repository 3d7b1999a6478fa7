"""The fused conv + leaky + 2x2 max-pool op of seed 001's accelerator (writeOutputBufMaxPool).

A convolution followed by a 2x2 stride-2 max-pool runs as one op: the activation on each
output word, then the largest of each 2x2 output tile (with Winograd, the tile A^T M A
produces), so the conv's full-size map is never stored:

conv_pool   inputs [x]; params those of its conv2d (weight, bias, and transformed for
            winograd); attrs `conv` (the conv2d's attrs), `leaky` (multiplier, shift),
            `pool` (size 2, stride 2, pad [0, 0, bottom, right]) and `accumulator` (the
            conv's accumulator format as text). The output tensor is the pooled map, in the
            activation's format. Its words are, by definition, those of the three ops run
            apart (`parts` builds them), and so are its saturation events (their sum).

`fuse(graph, convs)` is the graph edit: every conv2d named in `convs` whose output only a
leaky reads, whose output only such a max-pool reads, none of them a graph output, becomes
one conv_pool op named `<conv>_pool`; the two intermediate tensors leave the graph.
"""

from __future__ import annotations

import copy

from toolchain.fixedpoint import cnn_ops
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Tensor

KIND = "conv_pool"


def parts(graph: IntegerGraph, op: Op) -> tuple[IntegerGraph, list[Op]]:
    """The three ops the fused op stands for, in a graph of their own (input, accumulator,
    activation, output tensors); a ValueError naming the op where its attrs do not fit."""
    for key in ("conv", "leaky", "pool", "accumulator"):
        if key not in op.attrs:
            raise ValueError(f"op {op.name} (conv_pool): attribute {key} is missing")
    pool = op.attrs["pool"]
    if not isinstance(pool, dict) or pool.get("size") != 2 or pool.get("stride") != 2 or \
            list(pool.get("pad", [0, 0, 0, 0]))[:2] != [0, 0]:
        raise ValueError(f"op {op.name} (conv_pool): the pool must be 2x2 with stride 2 from the top-left corner "
                         f"(the conv's output tiles), not {pool!r}")
    try:
        acc = Fixed.parse(op.attrs["accumulator"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"op {op.name} (conv_pool): accumulator {op.attrs['accumulator']!r}: {exc}") from None
    (source,) = op.inputs
    out = graph.tensors[op.output]
    conv = Op(f"{op.name}.conv", "conv2d", [source], f"{op.name}.acc", dict(op.params), dict(op.attrs["conv"]))
    leaky = Op(f"{op.name}.leaky", "leaky", [conv.output], f"{op.name}.act", attrs=dict(op.attrs["leaky"]))
    maxpool = Op(f"{op.name}.pool", "maxpool", [leaky.output], op.output, attrs=dict(pool))
    roles = {role: graph.params[name] for role, name in op.params.items()}
    shape = cnn_ops.output_shape(conv, [graph.tensors[source].shape], roles)
    tensors = {source: graph.tensors[source], conv.output: Tensor(acc, shape), leaky.output: Tensor(out.format, shape),
               op.output: out}
    return IntegerGraph([source], [op.output], tensors, graph.params, [conv, leaky, maxpool]), [conv, leaky, maxpool]


def check_op(op: Op, graph: IntegerGraph) -> str | None:
    """`IntegerGraph.check` for a conv_pool op: each of its parts checked as itself."""
    try:
        sub, ops = parts(graph, op)
    except (KeyError, TypeError, ValueError) as exc:
        return f"op {op.name} (conv_pool): {exc}" if not str(exc).startswith("op ") else str(exc)
    for part in ops:
        problem = cnn_ops.check_op(part, sub.tensors, sub.params)
        if problem:
            return problem
    return None


def kernel(graph: IntegerGraph, op: Op, args, fmt):
    sub, ops = parts(graph, op)
    values, events = {op.inputs[0]: args[0]}, 0
    for part in ops:
        values[part.output], count = cnn_ops.KERNELS[part.kind](sub, part, [values[n] for n in part.inputs],
                                                                 sub.tensors[part.output].format)
        events += count
        for name in part.inputs:
            if name != op.inputs[0]:
                del values[name]             # the full-size maps are not kept, as in the circuit
    return values[op.output], events


def fuse(graph: IntegerGraph, convs: set[str]) -> IntegerGraph:
    """A copy of the graph with each named conv2d -> leaky -> 2x2/2 maxpool chain as one op."""
    graph = copy.deepcopy(graph)
    readers: dict[str, list[Op]] = {}
    for op in graph.ops:
        for name in op.inputs:
            readers.setdefault(name, []).append(op)
    ops, dropped = [], set()
    for op in graph.ops:
        if op.name in dropped:
            continue
        chain = _chain(graph, op, readers) if op.kind == "conv2d" and op.name in convs else None
        if chain is None:
            ops.append(op)
            continue
        leaky, pool = chain
        ops.append(Op(f"{op.name}_pool", KIND, list(op.inputs), pool.output, dict(op.params), {
            "conv": dict(op.attrs), "leaky": dict(leaky.attrs), "pool": dict(pool.attrs),
            "accumulator": str(graph.tensors[op.output].format)}))
        dropped |= {leaky.name, pool.name}
        del graph.tensors[op.output], graph.tensors[leaky.output]
    graph.ops = ops
    return graph


def _chain(graph: IntegerGraph, conv: Op, readers: dict) -> tuple[Op, Op] | None:
    after = readers.get(conv.output, [])
    if len(after) != 1 or after[0].kind != "leaky" or conv.output in graph.outputs:
        return None
    leaky = after[0]
    after = readers.get(leaky.output, [])
    if len(after) != 1 or after[0].kind != "maxpool" or leaky.output in graph.outputs:
        return None
    pool = after[0]
    a = pool.attrs
    if a.get("size") != 2 or a.get("stride") != 2 or list(a.get("pad", [0, 0, 0, 0]))[:2] != [0, 0]:
        return None
    return leaky, pool
