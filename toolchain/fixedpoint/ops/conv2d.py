"""conv2d: y = fit(preload(bias) + sum over ci, ky, kx of x * w), one wide accumulator.

Tensors are per sample (C, H, W) in the graph and (N, C, H, W) in the engine; a tensor's value
at (c, y, x) is word * 2^-exp of its format.

inputs [x]; params weight (Cout, Cin, K, K) and bias (Cout); attrs `stride` (int >= 1),
`pad` ([top, left, bottom, right], zeros), `groups` (1 if given). The output tensor is the
accumulator: its exp must be x.exp + weight.exp.
    preload[co] = acc.requantize(bias[co], bias.exp)   (the accumulator's rounding, then its
                  overflow, exactly as `dense` pre-loads its bias)
    s[co,oy,ox] = preload[co] + sum over ci, ky, kx of
                  x[ci, oy*stride - top + ky, ox*stride - left + kx] * w[co, ci, ky, kx]
                  (positions outside the image are 0)
    y[co,oy,ox] = fit(s, acc)                          (saturate or wrap, ONCE)
Hout = (H + top + bottom - K) // stride + 1 (likewise W). Unlike the MLP core's serial MACs,
the conv accumulator is a wide register: the exact sum is formed and saturates or wraps only
when it is written out. Saturation events: one per output word whose exact sum does not fit,
plus one per output word whose channel's preload did not fit (as `dense` counts them).

`algorithm` (default direct) winograd computes a 3x3 stride-1 conv as seed 001's accelerator
does, in F(2x2, 3x3)'s transformed domain from the param `transformed` (U' = G' g G'^T,
checked against the weights) with word lengths `u_bits`, `v_bits`, `m_bits`
(`fixedpoint/winograd.py`, whose text the literal reference follows tile by tile): the same
words as direct when none of U', V, M overflows; their saturation events add to the conv's.

The kernel carries words as the engine does (`exact.exact_dtype`): `torch.nn.functional.conv2d`
in float32 when max over co of |preload[co]| + max|x| * sum|w[co]| is below 2^24, in float64
below 2^53 (every partial sum, in any order, is then an integer the type holds exactly), and
beyond that in int64 (one shifted slice of the padded input per kernel tap, contracted over
the input channels in int64; refused past 2^63). NNPACK (whose Winograd transforms are not
exact) is switched off around the call.

Cost (seed 001's accelerator): a direct conv K x K multiplications per output word and input
channel, a Winograd one 16 per 2x2 output tile and input channel (tiles past the edge count,
the circuit computes them); on a Tcout x Tcin array a layer takes its channel tiles (a partial
tile costs a whole one) times the products per channel pair, in clocks.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch
import torch.nn.functional as F

from toolchain.fixedpoint import exact, winograd
from toolchain.fixedpoint.format import OVERFLOWS, ROUNDINGS, Fixed
from toolchain.fixedpoint.ops import accumulator, attributes, literal
from toolchain.fixedpoint.ops.spec import (Cost, OpSpec, one_op_graph, random_format, random_words,
                                           roles as roles_of)

KIND = "conv2d"


# -- attributes, shape, formats ------------------------------------------------------------

def output_shape(op, input_shapes: list[tuple], params: dict) -> tuple:
    """The per-sample output shape from the input's shape and the params (role -> Param); a
    ValueError naming the op where attributes or shapes do not fit."""
    c, h, w = attributes.one_input(op, input_shapes)
    if attributes.integer(op, "groups", 1, default=1) != 1:
        raise ValueError(f"op {op.name} (conv2d): groups must be 1")
    stride, pad = attributes.integer(op, "stride", 1), attributes.pad(op)
    if "weight" not in params or "bias" not in params:
        raise ValueError(f"op {op.name} (conv2d): needs params weight and bias")
    weight, bias = params["weight"].words, params["bias"].words
    if weight.ndim != 4 or weight.shape[2] != weight.shape[3]:
        raise ValueError(f"op {op.name} (conv2d): weight shape {list(weight.shape)} is not (Cout, Cin, K, K)")
    if weight.shape[1] != c:
        raise ValueError(f"op {op.name} (conv2d): weight has {weight.shape[1]} input channels, the input {c}")
    if bias.shape != (weight.shape[0],):
        raise ValueError(f"op {op.name} (conv2d): bias shape {list(bias.shape)} is not ({weight.shape[0]},)")
    algorithm = op.attrs.get("algorithm", "direct")
    if algorithm not in ("direct", "winograd"):
        raise ValueError(f"op {op.name} (conv2d): algorithm {algorithm!r} is not direct or winograd")
    if algorithm == "winograd":
        if not winograd.applies(weight.shape, stride):
            raise ValueError(f"op {op.name} (conv2d): winograd F(2x2, 3x3) needs a 3x3 kernel and stride 1")
        for key in ("u_bits", "v_bits", "m_bits"):
            if attributes.integer(op, key, 2) > 62:
                raise ValueError(f"op {op.name} (conv2d): {key} {op.attrs[key]} is above 62")
        transformed = params.get("transformed")
        if transformed is None or transformed.words.shape != weight.shape[:2] + (4, 4):
            raise ValueError(f"op {op.name} (conv2d): winograd needs param transformed, U' of shape "
                             f"{list(weight.shape[:2]) + [4, 4]}")
        if not np.array_equal(transformed.words, winograd.transform_weights(weight)):
            raise ValueError(f"op {op.name} (conv2d): its transformed weights are not G' g G'^T of its weights")
    return (int(weight.shape[0]),) + attributes.window(op, h, w, int(weight.shape[2]), stride, pad)


def format_problem(op, x_fmt: Fixed, out: Fixed, params: dict) -> str | None:
    acc_exp = x_fmt.exp + params["weight"].format.exp
    if out.exp != acc_exp:
        return f"op {op.name}: accumulator exponent {out.exp} is not input + weight = {acc_exp}"
    return None


def check(graph, op) -> str | None:
    params = roles_of(graph, op)
    try:
        shape = output_shape(op, [graph.tensors[n].shape for n in op.inputs], params)
    except ValueError as exc:
        return str(exc)
    return (attributes.shape_problem(graph, op, shape)
            or format_problem(op, graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format, params))


def sum_bound(graph, op) -> int | None:
    """The largest |word| a conv2d op can write (its sum bound within its accumulator's range),
    None for another op: a leaky after a conv picks a narrower exact type by it."""
    if op.kind != KIND:
        return None
    acc = graph.tensors[op.output].format
    bound = accumulator.conv_bound(graph.tensors[op.inputs[0]].format, graph.param(op, "weight"),
                                   graph.param(op, "bias"), acc)[2]
    return min(bound, exact.largest_word(acc))


# -- the kernel ------------------------------------------------------------------------------

def kernel(graph, op, args, fmt):
    (x,) = args
    params = roles_of(graph, op)
    x_fmt = graph.tensors[op.inputs[0]].format
    problem = format_problem(op, x_fmt, fmt, params)
    if problem:
        raise ValueError(problem)
    if op.attrs.get("groups", 1) != 1:
        raise ValueError(f"op {op.name} (conv2d): groups must be 1")
    weight, bias = params["weight"], params["bias"]
    stride, (top, left, bottom, right) = int(op.attrs["stride"]), attributes.pad(op)
    preload, preload_saturated, bound = accumulator.conv_bound(x_fmt, weight, bias, fmt)
    bound, cout = float(bound), weight.words.shape[0]
    dtype = exact.exact_dtype(bound + 1)
    n, k = x.shape[0], weight.words.shape[2]
    if op.attrs.get("algorithm", "direct") == "winograd":
        acc, events = winograd.conv2d(x, params["transformed"].words, preload, [top, left, bottom, right], op.attrs,
                                      fmt)
        acc, count = exact.fit(acc, fmt)
        return acc, events + count + preload_saturated * n * acc.shape[2] * acc.shape[3]
    if dtype.is_floating_point:
        w, b = torch.as_tensor(weight.words).to(dtype), torch.as_tensor(preload).to(dtype)
        with torch.backends.nnpack.flags(enabled=False):
            if (top, left) == (bottom, right):      # conv2d pads with zeros itself: no padded copy
                acc = F.conv2d(x.to(dtype), w, b, stride, (top, left))
            else:
                acc = F.conv2d(F.pad(x.to(dtype), (left, right, top, bottom)), w, b, stride)
    else:
        if bound >= 2.0 ** 63:
            raise ValueError(f"op {op.name} (conv2d): partial sums up to {bound:.3g} pass int64")
        xp = F.pad(x.to(torch.int64), (left, right, top, bottom))
        w = torch.as_tensor(weight.words, dtype=torch.int64)
        hout = (xp.shape[2] - k) // stride + 1
        wout = (xp.shape[3] - k) // stride + 1
        acc = torch.as_tensor(preload, dtype=torch.int64).view(1, cout, 1, 1).expand(n, cout, hout, wout).clone()
        for ky in range(k):
            for kx in range(k):
                tap = xp[:, :, ky:ky + stride * (hout - 1) + 1:stride, kx:kx + stride * (wout - 1) + 1:stride]
                acc += torch.einsum("nchw,oc->nohw", tap, w[:, :, ky, kx])
    if fmt.overflow == "wrap" or not (fmt.min_int <= -bound and bound <= fmt.max_int):
        acc, count = exact.fit(acc, fmt)     # else no sum can leave the range: nothing to look at
    else:
        count = 0
    return acc, count + preload_saturated * n * acc.shape[2] * acc.shape[3]


# -- the literal reference -------------------------------------------------------------------

def reference(graph, op, args):
    acc = graph.tensors[op.output].format
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    stride, pad = int(op.attrs["stride"]), list(op.attrs.get("pad", [0, 0, 0, 0]))
    preload, events = [], 0
    for co in range(len(bias.words)):
        preload.append(literal.requantize(int(bias.words[co]), bias.format.exp, acc))
    if op.attrs.get("algorithm", "direct") == "winograd":
        sums, events = _winograd_sums(args[0], graph.param(op, "transformed").words.tolist(), [p for p, _ in preload],
                                      pad, op.attrs, acc.overflow)
    else:
        sums = _direct_sums(args[0], weight.words.tolist(), [p for p, _ in preload], stride, pad)
    out = []
    for sample in sums:
        planes = []
        for co, plane in enumerate(sample):
            rows = []
            for row in plane:
                words = []
                for total in row:
                    word, over = literal.fit(total, acc)
                    events += over + preload[co][1]
                    words.append(word)
                rows.append(words)
            planes.append(rows)
        out.append(planes)
    return out, events


def _direct_sums(x, w, preload, stride, pad):
    top, left, bottom, right = pad
    cout, cin, k = len(w), len(w[0]), len(w[0][0])
    out = []
    for sample in x:
        h, wd = len(sample[0]), len(sample[0][0])
        hout, wout = (h + top + bottom - k) // stride + 1, (wd + left + right - k) // stride + 1
        planes = []
        for co in range(cout):
            rows = []
            for oy in range(hout):
                row = []
                for ox in range(wout):
                    total = preload[co]
                    for ci in range(cin):
                        for ky in range(k):
                            iy = oy * stride - top + ky
                            if not 0 <= iy < h:
                                continue
                            for kx in range(k):
                                ix = ox * stride - left + kx
                                if 0 <= ix < wd:
                                    total += sample[ci][iy][ix] * w[co][ci][ky][kx]
                    row.append(total)
                rows.append(row)
            planes.append(rows)
        out.append(planes)
    return out


def _winograd_sums(x, u, preload, pad, attrs, overflow):
    """F(2x2, 3x3) tile by tile: V = B^T d B and M = sum over ci of U' . V fitted into their
    word lengths (U' too), Y' = A^T M A, s = preload + floor(Y' / 4)."""
    top, left, bottom, right = pad
    bt, at = winograd.BT.tolist(), winograd.AT.tolist()
    u_fmt, v_fmt, m_fmt = (Fixed(int(attrs[k]), 0, overflow=overflow) for k in ("u_bits", "v_bits", "m_bits"))
    events = 0
    fitted = []
    for kernels in u:
        row = []
        for tile in kernels:
            words = []
            for line in tile:
                kept = []
                for word in line:
                    word, over = literal.fit(word, u_fmt)
                    events += over
                    kept.append(word)
                words.append(kept)
            row.append(words)
        fitted.append(row)
    out = []
    for sample in x:
        cin, h, wd = len(sample), len(sample[0]), len(sample[0][0])
        hout, wout = h + top + bottom - 2, wd + left + right - 2
        planes = [[[0] * wout for _ in range(hout)] for _ in fitted]
        for ty in range(-(-hout // 2)):
            for tx in range(-(-wout // 2)):
                v = []
                for ci in range(cin):
                    d = [[sample[ci][2 * ty - top + j][2 * tx - left + k]
                          if 0 <= 2 * ty - top + j < h and 0 <= 2 * tx - left + k < wd else 0
                          for k in range(4)] for j in range(4)]
                    tile = []
                    for i in range(4):
                        line = []
                        for m in range(4):
                            word, over = literal.fit(sum(bt[i][j] * d[j][k] * bt[m][k] for j in range(4)
                                                         for k in range(4)), v_fmt)
                            events += over
                            line.append(word)
                        tile.append(line)
                    v.append(tile)
                for co, kernels in enumerate(fitted):
                    m_tile = []
                    for i in range(4):
                        line = []
                        for j in range(4):
                            word, over = literal.fit(sum(kernels[ci][i][j] * v[ci][i][j] for ci in range(cin)), m_fmt)
                            events += over
                            line.append(word)
                        m_tile.append(line)
                    for a in range(2):
                        for b in range(2):
                            y4 = sum(at[a][i] * m_tile[i][j] * at[b][j] for i in range(4) for j in range(4))
                            oy, ox = 2 * ty + a, 2 * tx + b
                            if oy < hout and ox < wout:
                                planes[co][oy][ox] = preload[co] + y4 // 4
        out.append(planes)
    return out, events


# -- the contract and the cost ---------------------------------------------------------------

def describe(graph, op) -> dict:
    x, acc = graph.tensors[op.inputs[0]].format, graph.tensors[op.output].format
    weight, bias = graph.param(op, "weight"), graph.param(op, "bias")
    cout, cin, k, _ = weight.words.shape
    bound = accumulator.conv_bound(x, weight, bias, acc)[2]
    w = op.params["weight"]
    return {
        "inputs": list(op.inputs), "weight": w, "bias": op.params["bias"],
        "weight_shape": [int(cout), int(cin), int(k), int(k)], "in_channels": int(cin), "out_channels": int(cout),
        "kernel": int(k), "weight_index": f"{w}[co][ci][ky][kx] multiplies input channel ci into output channel co",
        **attributes.window_text(op, int(k)), "padding": "positions outside the image are 0",
        "product": {"bits": x.bits + weight.format.bits, "exp": x.exp + weight.format.exp,
                    "rule": "input word x signed integer product with the weight word, exact"},
        "bias_alignment": accumulator.bias_alignment(bias.format, acc),
        "preload": {"bits": acc.bits, "rounding": acc.rounding, "overflow": acc.overflow,
                    "rule": (f"a register of the accumulator's {acc.bits} bits, loaded with each output channel's "
                             "bias word brought to the accumulator's exponent (bias_alignment) before the first "
                             "product is added")},
        "sum": (f"s[co, oy, ox] = preload[co] + the sum over ci < {cin}, ky < {k}, kx < {k} of "
                f"x[ci, row, column] * {w}[co][ci][ky][kx], exact (in any order)"),
        "accumulator": {"exp_rule": f"exp = {op.inputs[0]}.exp + {w}.exp = {acc.exp}", "overflow": acc.overflow,
                        "when": ("once, when the exact sum is written out: the accumulator is a wide register, "
                                 "no step saturates or wraps (unlike dense's serial MACs)"),
                        "partial_sum_bound": bound, "can_overflow": accumulator.can_overflow(bound, acc)},
        "algorithm": op.attrs.get("algorithm", "direct"),
        **({"winograd": _winograd_text(op, acc)} if op.attrs.get("algorithm") == "winograd" else {}),
    }


def _winograd_text(op, acc: Fixed) -> dict:
    """How the F(2x2, 3x3) form computes the same sums (fixedpoint/winograd.py)."""
    return {"transformed": op.params["transformed"], "G'": winograd.G2.tolist(), "B^T": winograd.BT.tolist(), "A^T": winograd.AT.tolist(),
            "u_bits": op.attrs["u_bits"], "v_bits": op.attrs["v_bits"], "m_bits": op.attrs["m_bits"],
            "overflow": acc.overflow,
            "rule": ("per 2x2 output tile at (2ty, 2tx) and input channel ci: d = the 4x4 input tile from row "
                     "2ty - top, column 2tx - left (0 outside the image); V = B^T d B (v_bits); U' = G' g G'^T "
                     "(u_bits, 4 x the textbook U); M = the sum over ci of U'[co, ci] * V elementwise (m_bits); "
                     "Y' = A^T M A = 4 x the direct sum; s = preload + (Y' >> 2), exact; V and M saturate or wrap "
                     "into their word lengths as the accumulator does")}


def constants(prefix, described) -> list[tuple]:
    alignment = described["bias_alignment"]
    rows = [(f"{prefix}_IN_CHANNELS", described["in_channels"], ""),
            (f"{prefix}_OUT_CHANNELS", described["out_channels"], ""),
            (f"{prefix}_KERNEL", described["kernel"], "K of the (Cout, Cin, K, K) weight")]
    rows += attributes.window_constants(prefix, described)
    rows += [(f"{prefix}_BIAS_SHIFT", attributes.signed_shift(alignment["shift"], alignment["direction"]),
              alignment["rule"]),
             (f"{prefix}_PRELOAD_BITS", described["preload"]["bits"], "the accumulator register the bias is "
                                                                       "pre-loaded into"),
             (f"{prefix}_PRELOAD_ROUNDING", ROUNDINGS.index(described["preload"]["rounding"]),
              f"{described['preload']['rounding']}: the bias alignment's rounding (when BIAS_SHIFT > 0)"),
             (f"{prefix}_ACC_OVERFLOW", OVERFLOWS.index(described["accumulator"]["overflow"]),
              f"{described['accumulator']['overflow']}: the preload's and the written sum's overflow (Winograd: "
              "U', V and M's too)"),
             (f"{prefix}_CAN_OVERFLOW", int(described["accumulator"]["can_overflow"]),
              f"no sum exceeds {described['accumulator']['partial_sum_bound']} in size"),
             (f"{prefix}_WINOGRAD", int(described["algorithm"] == "winograd"),
              f"1: F(2x2, 3x3) from U' = parameter {described['winograd']['transformed']} (4 x G g G^T, 16 words per "
              f"kernel), not {described['weight']}" if described["algorithm"] == "winograd"
              else "1: F(2x2, 3x3), see the manifest")]
    if described["algorithm"] == "winograd":
        rows += [(f"{prefix}_{key.upper()}", described["winograd"][key], f"word length of {what}")
                 for key, what in (("u_bits", "U' = G' g G'^T"), ("v_bits", "V = B^T d B"),
                                   ("m_bits", "M, the channel sum"))]
    return rows


def cost(graph, op, tiles, full_size: tuple | None = None) -> Cost:
    """Its compute on a Tcout x Tcin array; `full_size` is the map it computes when a fused op
    stores a smaller one."""
    tcout, tcin = tiles
    weight = graph.param(op, "weight")
    cout, cin, k, _ = weight.words.shape
    _, h, w = full_size or graph.tensors[op.output].shape
    form = op.attrs.get("algorithm", "direct")
    if form == "winograd":
        per_pair = 16 * math.ceil(h / 2) * math.ceil(w / 2)
        weight_words, word_bits = cout * cin * 16, op.attrs["u_bits"]
    else:
        per_pair = k * k * h * w
        weight_words, word_bits = cout * cin * k * k, weight.format.bits
    return Cost(form=form, multiplications=cout * cin * per_pair, direct_multiplications=cout * cin * k * k * h * w,
                weight_words=weight_words, word_bits=word_bits,
                compute_cycles=math.ceil(cout / tcout) * math.ceil(cin / tcin) * per_pair, computes=True)


def example(rng, winograd_form: bool | None = None):
    """A random layer: kernel 1 or 3, stride 1 or 2, asymmetric padding, narrow accumulators
    that saturate or wrap; a third of them in the Winograd form, some with narrow registers."""
    use_winograd = bool(rng.random() < 0.34) if winograd_form is None else winograd_form
    k, stride = (3, 1) if use_winograd else (int(rng.choice([1, 3])), int(rng.choice([1, 2])))
    cin, cout = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    h, w = int(rng.integers(3, 8)), int(rng.integers(3, 8))
    pad = [int(p) for p in rng.integers(0, 3, 4)]
    x = random_format(rng, 2, 9)
    wf = random_format(rng, 2, 8, signed=True)
    acc = random_format(rng, 4, 22).with_(exp=x.exp + wf.exp)
    weight = random_words(rng, wf, (cout, cin, k, k))
    params = {"weight": (wf, weight), "bias": (random_format(rng, 2, 12), None)}
    params["bias"] = (params["bias"][0], random_words(rng, params["bias"][0], (cout,)))
    attrs = {"stride": stride, "pad": pad}
    if use_winograd:
        attrs |= {"algorithm": "winograd",
                  **winograd.bounds(weight, max(-x.min_int, x.max_int), max(-wf.min_int, wf.max_int))}
        if rng.random() < 0.5:          # registers narrower than the bounds: V and M do overflow
            attrs |= {"v_bits": max(2, attrs["v_bits"] - 3), "m_bits": max(2, attrs["m_bits"] - 5)}
        u = winograd.transform_weights(weight)
        params["transformed"] = (Fixed(attrs["u_bits"], wf.exp), u)
    out = (cout, (h + pad[0] + pad[2] - k) // stride + 1, (w + pad[1] + pad[3] - k) // stride + 1)
    description, words = one_op_graph(KIND, {"x": (x, (cin, h, w))}, (acc, out), params, attrs)
    return description, words, {"x": random_words(rng, x, (2, cin, h, w))}


def surrogate(graph, op, args, params):
    """The exact sum on real words, the bias at the accumulator's step (Winograd's the same)."""
    (x,) = args
    acc, bias = graph.tensors[op.output].format, graph.param(op, "bias").format
    top, left, bottom, right = attributes.pad(op)
    b = params["bias"] * 2.0 ** (acc.exp - bias.exp)
    with torch.backends.nnpack.flags(enabled=False):
        return F.conv2d(F.pad(x, (left, right, top, bottom)), params["weight"], b, int(op.attrs["stride"]))


def refresh(graph, op):
    """A Winograd layer's U' made again from its (trained) weights."""
    if op.attrs.get("algorithm", "direct") != "winograd":
        return graph
    name = op.params["transformed"]
    params = dict(graph.params)
    params[name] = replace(params[name], words=winograd.transform_weights(graph.param(op, "weight").words))
    return replace(graph, params=params)


SPEC = OpSpec(KIND, check, kernel, reference, describe, constants, example, cost=cost,
              output_shape=output_shape, surrogate=surrogate, trained=("weight", "bias"), refresh=refresh,
              hls="conv2d.cpp", layer="conv")
