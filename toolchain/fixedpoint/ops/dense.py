"""dense: y = preload(bias) + sum_i x_i * w_i on serial MACs, input i added at step i.

inputs [x], a vector of N words; params `weight` (N, M), stored input-major: w[i, j] feeds
output j from input i, and `bias` (M,). The output tensor is the accumulator; its exponent
must be x.exp + weight.exp. Each of the M MACs is pre-loaded with its bias aligned to the
accumulator's step (`accumulator.bias_alignment`), then adds one input's product per clock.
A saturating accumulator is clamped after every step (a word that had to be clamped at any
step is one saturation event); a wrapping one keeps the sum modulo 2^bits, and a final sum
that differs from the true sum is one event. A pre-load that did not fit is one event per
sample. The kernel forms one matrix product where no partial sum can leave the range (or
the accumulator wraps, which is order-free) and steps through the inputs otherwise.
"""

from __future__ import annotations

import torch

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.ops import accumulator, literal
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_format, random_words


def check(graph, op) -> str | None:
    if len(op.inputs) != 1 or set(op.params) != {"weight", "bias"}:
        return f"op {op.name} (dense): takes one input and params bias, weight"
    x, out = graph.tensors[op.inputs[0]], graph.tensors[op.output]
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    if weight.words.ndim != 2 or tuple(x.shape) != (weight.words.shape[0],):
        return f"op {op.name} (dense): weight {list(weight.words.shape)} does not take the input {list(x.shape)}"
    if bias.words.shape != (weight.words.shape[1],) or tuple(out.shape) != bias.words.shape:
        return (f"op {op.name} (dense): bias {list(bias.words.shape)} and output {list(out.shape)} must be "
                f"({weight.words.shape[1]},)")
    acc_exp = x.format.exp + weight.format.exp
    if out.format.exp != acc_exp:
        return f"op {op.name}: accumulator exponent {out.format.exp} is not input + weight = {acc_exp}"
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    x_fmt = graph.tensors[op.inputs[0]].format
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    acc_exp = x_fmt.exp + weight.format.exp
    if fmt.exp != acc_exp:
        raise ValueError(f"op {op.name}: accumulator exponent {fmt.exp} is not input + weight = {acc_exp}")
    # Pre-loading the bias aligns it to the accumulator's step (rounding if it has more fraction bits).
    preload, preload_saturated = fmt.requantize(bias.words, bias.format.exp)
    bound = float(exact.partial_sum_bound(exact.largest_word(x_fmt), weight.words, preload))
    dtype = exact.exact_dtype(bound + 1)
    w = torch.as_tensor(weight.words).to(dtype)
    b = torch.as_tensor(preload).to(dtype)
    x = x.to(dtype)
    if fmt.overflow == "wrap" or (fmt.min_int <= -bound and bound <= fmt.max_int):
        # Partial sums never leave the range (or wrap, which is order-free): one product.
        # (An unsigned accumulator can dip below 0 mid-sum with a negative weight.)
        acc = b + x @ w
        acc, count = exact.fit(acc, fmt)
        return acc, count + preload_saturated * len(x)
    # A saturating accumulator that can overflow: clamp after each input, as the MACs do.
    acc = b.expand(len(x), -1).clone()
    hit = torch.zeros_like(acc, dtype=torch.bool)
    for i in range(w.shape[0]):
        acc = acc + x[:, i:i + 1] * w[i]
        hit |= (acc < fmt.min_int) | (acc > fmt.max_int)
        acc = acc.clamp(fmt.min_int, fmt.max_int)
    return acc, int(hit.sum()) + preload_saturated * len(x)


def reference(graph, op, args):
    acc_fmt = graph.tensors[op.output].format
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    w = weight.words.tolist()
    n_out = len(bias.words)
    out, events = [], 0
    for inputs in args[0]:
        accs, true_sums, hit = [], [], [False] * n_out
        for j in range(n_out):                           # the MACs of a layer work in parallel
            preload, over = literal.requantize(int(bias.words[j]), bias.format.exp, acc_fmt)
            events += over
            accs.append(preload)
            true_sums.append(preload)
        for i, value in enumerate(inputs):               # ... on one input per clock
            for j in range(n_out):
                accs[j], over = literal.fit(accs[j] + value * w[i][j], acc_fmt)
                true_sums[j] += value * w[i][j]
                hit[j] = hit[j] or bool(over)
        if acc_fmt.overflow == "wrap":
            hit = [bool(literal.fit(s, acc_fmt)[1]) for s in true_sums]
        events += sum(hit)
        out.append(accs)
    return out, events


def describe(graph, op) -> dict:
    x, acc = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    n_in, n_out = weight.words.shape
    preload = acc.requantize(bias.words, bias.format.exp)[0]
    bound = exact.partial_sum_bound(exact.largest_word(x), weight.words, preload)
    return {
        "weight": op.params["weight"], "bias": op.params["bias"], "inputs": n_in, "outputs": n_out,
        "weight_index": f"{op.params['weight']}[i][j] multiplies input i into output j",
        "product": {"bits": x.bits + weight.format.bits, "exp": x.exp + weight.format.exp,
                    "rule": "input word x signed integer product with the weight word, exact"},
        "bias_alignment": accumulator.bias_alignment(bias.format, acc),
        "mac_order": (f"each of the {n_out} MACs is pre-loaded with its aligned bias, then adds input 0's product, "
                      f"input 1's, ... input {n_in - 1}'s, one input per clock"),
        "accumulator": {"exp_rule": f"exp = {op.inputs[0]}.exp + {op.params['weight']}.exp = {acc.exp}",
                        "overflow": acc.overflow,
                        "when": ("after every step (saturate: the running sum is clamped each clock)"
                                 if acc.overflow == "saturate" else "modulo 2^bits at every step"),
                        "partial_sum_bound": bound, "can_overflow": accumulator.can_overflow(bound, acc)},
    }


def constants(prefix, described) -> list[tuple]:
    alignment = described["bias_alignment"]
    return [(f"{prefix}_INPUTS", described["inputs"], ""), (f"{prefix}_OUTPUTS", described["outputs"], ""),
            (f"{prefix}_BIAS_SHIFT", alignment["shift"] * (-1 if alignment["direction"] == "left" else 1),
             alignment["rule"]),
            (f"{prefix}_CAN_OVERFLOW", int(described["accumulator"]["can_overflow"]),
             f"no partial sum exceeds {described['accumulator']['partial_sum_bound']} in size")]


def example(rng):
    x, w, b = random_format(rng, 2, 8), random_format(rng, 2, 8, signed=True), random_format(rng, 2, 10)
    acc = random_format(rng, 4, 16).with_(exp=x.exp + w.exp)
    n_in, n_out = int(rng.integers(1, 9)), int(rng.integers(1, 6))
    description, words = one_op_graph("dense", {"x": (x, (n_in,))}, (acc, (n_out,)),
                                      {"weight": (w, random_words(rng, w, (n_in, n_out))),
                                       "bias": (b, random_words(rng, b, (n_out,)))})
    return description, words, {"x": random_words(rng, x, (7, n_in))}


def surrogate(graph, op, args, params):
    """x @ w + the bias at the accumulator's step."""
    acc, bias = graph.tensors[op.output].format, graph.param(op, "bias").format
    return args[0] @ params["weight"] + params["bias"] * 2.0 ** (acc.exp - bias.exp)


SPEC = OpSpec("dense", check, kernel, reference, describe, constants, example, surrogate=surrogate,
              trained=("weight", "bias"))
