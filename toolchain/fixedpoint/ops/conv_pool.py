"""conv_pool: conv2d, leaky and a 2x2 stride-2 maxpool as one op (seed 001's writeOutputBufMaxPool).

A convolution followed by a 2x2 stride-2 max-pool runs as one op: the activation on each
output word, then the largest of each 2x2 output tile (with Winograd, the tile A^T M A
produces), so the conv's full-size map is never stored:

conv_pool   inputs [x]; params those of its conv2d (weight, bias, and transformed for
            winograd); attrs `conv` (the conv2d's attrs), `leaky` (multiplier, shift),
            `pool` (size 2, stride 2, pad [0, 0, bottom, right]) and `accumulator` (the
            conv's accumulator format as text). The output tensor is the pooled map, in the
            activation's format. Its words are, by definition, those of the three ops run
            apart (`parts` builds them), and so are its saturation events (their sum).

Everything else is composed from the parts' specs too: its check is theirs, its contract
entry lists theirs, its constants are theirs under the parts' names, and its cost is the
conv's on the full-size map (the pool moves no word off the chip). `fuse(graph, convs)` is
the graph edit that makes it: every conv2d named in `convs` whose output only a leaky reads,
whose output only such a max-pool reads, none of them a graph output, becomes one conv_pool
op named `<conv>_pool`; the two intermediate tensors leave the graph.
"""

from __future__ import annotations

import copy
from dataclasses import replace

from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.ops import conv2d, leaky, maxpool
from toolchain.fixedpoint.ops.spec import OpSpec, identifier, one_op_graph, random_format
from toolchain.fixedpoint.ops.spec import roles as roles_of

KIND = "conv_pool"
PARTS = (conv2d.SPEC, leaky.SPEC, maxpool.SPEC)


def parts(graph, op):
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
    conv = replace(op, name=f"{op.name}.conv", kind=conv2d.KIND, inputs=[source], output=f"{op.name}.acc",
                   params=dict(op.params), attrs=dict(op.attrs["conv"]))
    act = replace(op, name=f"{op.name}.leaky", kind=leaky.KIND, inputs=[conv.output], output=f"{op.name}.act",
                  params={}, attrs=dict(op.attrs["leaky"]))
    pooled = replace(op, name=f"{op.name}.pool", kind=maxpool.KIND, inputs=[act.output], output=op.output,
                     params={}, attrs=dict(pool))
    shape = conv2d.output_shape(conv, [graph.tensors[source].shape], roles_of(graph, op))
    tensors = {source: graph.tensors[source], conv.output: replace(out, format=acc, shape=shape),
               act.output: replace(out, shape=shape), op.output: out}
    ops = [conv, act, pooled]
    return replace(graph, inputs=[source], outputs=[op.output], tensors=tensors, ops=ops, meta={}), ops


def _specs(ops):
    return zip(PARTS, ops)


def check(graph, op) -> str | None:
    """Each part checked as itself."""
    try:
        sub, ops = parts(graph, op)
    except (KeyError, TypeError, ValueError) as exc:
        return f"op {op.name} (conv_pool): {exc}" if not str(exc).startswith("op ") else str(exc)
    for spec, part in _specs(ops):
        problem = spec.check(sub, part)
        if problem:
            return problem
    return None


def kernel(graph, op, args, fmt):
    sub, ops = parts(graph, op)
    values, events = {op.inputs[0]: args[0]}, 0
    for spec, part in _specs(ops):
        values[part.output], count = spec.kernel(sub, part, [values[n] for n in part.inputs],
                                                 sub.tensors[part.output].format)
        events += count
        for name in part.inputs:
            if name != op.inputs[0]:
                del values[name]             # the full-size maps are not kept, as in the circuit
    return values[op.output], events


def reference(graph, op, args):
    sub, ops = parts(graph, op)
    value, events = args[0], 0
    for spec, part in _specs(ops):
        value, count = spec.reference(sub, part, [value])
        events += count
    return value, events


def describe(graph, op) -> dict:
    """Each part as it is described alone."""
    sub, ops = parts(graph, op)
    internal = {name: {"format": str(sub.tensors[name].format), "bits": sub.tensors[name].format.bits,
                       "exp": sub.tensors[name].format.exp, "shape": list(sub.tensors[name].shape), "what": what}
                for name, what in ((ops[0].output, "the conv's accumulator, full size, in registers"),
                                   (ops[1].output, "the activation's words, full size, before the pool"))}
    return {"inputs": list(op.inputs), "accumulator": op.attrs["accumulator"], "internal": internal,
            "parts": [{"name": part.name, "op": part.kind, "input": part.inputs[0], "output": part.output,
                       **spec.describe(sub, part)} for spec, part in _specs(ops)],
            "rule": (f"{op.output} = the 2x2 max-pool of leaky of the conv, computed as one op: the activation on "
                     "each accumulator word, then the largest of each 2x2 output tile; the full-size maps "
                     f"({ops[0].output}, {ops[1].output}) are never stored")}


def constants(prefix, described) -> list[tuple]:
    rows = []
    for name, tensor in described["internal"].items():
        rows += [(f"{identifier(name)}_BITS", tensor["bits"], f"internal {tensor['format']}: {tensor['what']}"),
                 (f"{identifier(name)}_EXP", tensor["exp"], "a word w stands for w * 2^-EXP")]
    for spec, part in zip(PARTS, described["parts"]):
        rows += spec.constants(f"OP_{identifier(part['name'])}", part)
    return rows


def cost(graph, op, tiles):
    """The conv's compute on the full-size map it computes; the pooled map is what it stores."""
    sub, ops = parts(graph, op)
    conv_cost = conv2d.cost(sub, ops[0], tiles, full_size=sub.tensors[ops[0].output].shape)
    return replace(conv_cost, form=conv_cost.form + " + pool")


def example(rng):
    """A conv2d example (even-sized output) fused with a leaky and a 2x2/2 pool."""
    while True:
        description, words, inputs = conv2d.example(rng)
        _, h, w = description["tensors"]["y"]["shape"]
        if h >= 2 and w >= 2:
            break
    conv = description["ops"][0]
    cout = description["tensors"]["y"]["shape"][0]
    out = random_format(rng, 2, 10)
    m, s = leaky.leaky_slope(0.1, int(rng.integers(1, 9)))
    pool = {"size": 2, "stride": 2, "pad": [0, 0, h % 2, w % 2]}
    pooled = (cout, (h + h % 2) // 2, (w + w % 2) // 2)
    fused, _ = one_op_graph(KIND, {"x": (Fixed.parse(description["tensors"]["x"]["format"]),
                                         tuple(description["tensors"]["x"]["shape"]))}, (out, pooled),
                            attrs={"conv": conv["attrs"], "leaky": {"multiplier": m, "shift": s}, "pool": pool,
                                   "accumulator": description["tensors"]["y"]["format"]},
                            param_roles=conv["params"])
    fused["params"] = description["params"]
    return fused, words, inputs


def fuse(graph, convs: set[str]):
    """A copy of the graph with each named conv2d -> leaky -> 2x2/2 maxpool chain as one op."""
    graph = copy.deepcopy(graph)
    readers: dict[str, list] = {}
    for op in graph.ops:
        for name in op.inputs:
            readers.setdefault(name, []).append(op)
    ops, dropped = [], set()
    for op in graph.ops:
        if op.name in dropped:
            continue
        chain = _chain(graph, op, readers) if op.kind == conv2d.KIND and op.name in convs else None
        if chain is None:
            ops.append(op)
            continue
        act, pool = chain
        ops.append(replace(op, name=f"{op.name}_pool", kind=KIND, inputs=list(op.inputs), output=pool.output,
                           params=dict(op.params),
                           attrs={"conv": dict(op.attrs), "leaky": dict(act.attrs), "pool": dict(pool.attrs),
                                  "accumulator": str(graph.tensors[op.output].format)}))
        dropped |= {act.name, pool.name}
        del graph.tensors[op.output], graph.tensors[act.output]
    graph.ops = ops
    return graph


def _chain(graph, conv, readers: dict):
    after = readers.get(conv.output, [])
    if len(after) != 1 or after[0].kind != leaky.KIND or conv.output in graph.outputs:
        return None
    act = after[0]
    after = readers.get(act.output, [])
    if len(after) != 1 or after[0].kind != maxpool.KIND or act.output in graph.outputs:
        return None
    pool = after[0]
    a = pool.attrs
    if a.get("size") != 2 or a.get("stride") != 2 or list(a.get("pad", [0, 0, 0, 0]))[:2] != [0, 0]:
        return None
    return act, pool


def surrogate(graph, op, args, params):
    """Its parts' surrogates in turn (the parts' own roundings and saturations are the
    straight-through part; the mask is the pooled output's)."""
    sub, ops = parts(graph, op)
    value = args[0]
    for spec, part in _specs(ops):
        value = spec.surrogate(sub, part, [value], params if part.params else {})
    return value


def refresh(graph, op):
    """Its conv's: a Winograd U' made again from the (trained) weights."""
    return conv2d.SPEC.refresh(graph, replace(op, kind=conv2d.KIND, attrs=dict(op.attrs["conv"])))


SPEC = OpSpec(KIND, check, kernel, reference, describe, constants, example, cost=cost, surrogate=surrogate,
              trained=conv2d.SPEC.trained, refresh=refresh, hls="conv_pool.cpp", layer="conv")
