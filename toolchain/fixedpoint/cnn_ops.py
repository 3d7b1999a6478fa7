"""The CNN's integer ops: attributes, shape rules, format rules and bit-true engine kernels.

Tensors are per sample (C, H, W) in the graph (`Tensor.shape` has no batch axis) and
(N, C, H, W) in the engine. Words are integers; a tensor's value at (c, y, x) is
word * 2^-exp of its format. Every op below is defined on integers only, exactly:

conv2d      inputs [x]; params weight (Cout, Cin, K, K) and bias (Cout); attrs
            `stride` (int >= 1), `pad` ([top, left, bottom, right], zeros), `groups` (1 if
            given). The output tensor is the accumulator: its exp must be x.exp + weight.exp.
                preload[co] = acc.requantize(bias[co], bias.exp)   (the accumulator's rounding,
                              then its overflow, exactly as `dense` pre-loads its bias)
                s[co,oy,ox] = preload[co] + sum over ci, ky, kx of
                              x[ci, oy*stride - top + ky, ox*stride - left + kx] * w[co, ci, ky, kx]
                              (positions outside the image are 0)
                y[co,oy,ox] = fit(s, acc)                          (saturate or wrap, ONCE)
            `algorithm` (default direct) winograd computes a 3x3 stride-1 conv as seed 001's
            accelerator does, in F(2x2, 3x3)'s transformed domain from the param `transformed`
            (U' = G' g G'^T, checked against the weights) with word lengths `u_bits`, `v_bits`,
            `m_bits` (`fixedpoint/winograd.py`): the same words when none overflows.
            Hout = (H + top + bottom - K) // stride + 1 (likewise W). Unlike the MLP core's
            serial MACs, the conv accumulator is a wide register: the exact sum is formed and
            saturates or wraps only when it is written out. Saturation events: one per output
            word whose exact sum does not fit, plus one per output word whose channel's
            preload did not fit (as `dense` counts them).
leaky       inputs [x]; attrs `multiplier` (int m), `shift` (int s >= 0); slope = m / 2^s
            (Darknet's 0.1 as 13/128 or 205/2048, see `leaky_slope`). With x at exponent e:
                t = x * 2^s   where x >= 0
                t = x * m     where x < 0                          (an integer at exponent e + s)
                y = fit(shift_round(t, e + s - y.exp, y.rounding), y)   (= `requantize`)
maxpool     inputs [x]; attrs `size` (K), `stride`, `pad` ([top, left, bottom, right], each
            in 0..K-1). y[c,oy,ox] = max of x[c, oy*stride - top + ky, ox*stride - left + kx]
            over the ky, kx < K whose position lies inside the image: padded positions are
            ignored (Darknet fills them with -inf). Hout = (H + top + bottom - K) // stride + 1.
            Darknet pads by size - 1 at the bottom/right (its offset -padding/2 is 0 for size
            2): its size-2 stride-1 pool is pad [0, 0, 1, 1] (H x W in, H x W out); its 2x2
            stride-2 pool is pad [0, 0, 1, 1] too (H/2 on even sizes, as pad 0; (H+1)/2 on odd).
            The output format equals the input format (bits, exp, signedness): no word changes.
upsample    inputs [x]; attr `stride` (S). y[c, oy, ox] = x[c, oy // S, ox // S] (nearest
            neighbour: each word repeated S x S); shape (C, H*S, W*S); format unchanged.
concat      inputs [a, b, ...] (Darknet's route): y = the inputs stacked on the channel axis
            in order; their H, W must agree. Every input must have the output's format (bits,
            exp, signedness): a route of different exponents needs requantize ops before it,
            inserted by whoever builds the graph.

The existing elementwise ops (`requantize` above all) work unchanged on (C, H, W) tensors.

Kernels carry words as the engine does (`exact.exact_dtype`): conv2d runs
`torch.nn.functional.conv2d` in float32 when max over co of |preload[co]| + max|x| *
sum|w[co]| is below 2^24, in float64 below 2^53 (every partial sum, in any order, is then an
integer the type holds exactly), and beyond that in int64 (one shifted slice of the padded
input per kernel tap, contracted over the input channels in int64; refused past 2^63).
NNPACK (whose Winograd transforms are not exact) is switched off around the call.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from toolchain.fixedpoint import exact, winograd
from toolchain.fixedpoint.format import Fixed

KINDS = ("conv2d", "leaky", "maxpool", "upsample", "concat")


# -- attributes ------------------------------------------------------------------------------

def _int(op, key, low=None, default=None):
    value = op.attrs.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"op {op.name} ({op.kind}): attribute {key} must be an integer, not {value!r}")
    if low is not None and value < low:
        raise ValueError(f"op {op.name} ({op.kind}): attribute {key} = {value} must be at least {low}")
    return int(value)


def _pad(op, below=None):
    pad = op.attrs.get("pad", [0, 0, 0, 0])
    if (not isinstance(pad, (list, tuple)) or len(pad) != 4
            or any(isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 0 for p in pad)):
        raise ValueError(f"op {op.name} ({op.kind}): attribute pad must be [top, left, bottom, right] "
                         f"of integers >= 0, not {pad!r}")
    if below is not None and any(p >= below for p in pad):
        raise ValueError(f"op {op.name} ({op.kind}): pad {list(pad)} must be below the size {below} "
                         f"(a window must hold an image position)")
    return [int(p) for p in pad]


def _window(op, h, w, k, stride, pad):
    top, left, bottom, right = pad
    hout, wout = (h + top + bottom - k) // stride + 1, (w + left + right - k) // stride + 1
    if h + top + bottom < k or w + left + right < k:
        raise ValueError(f"op {op.name} ({op.kind}): window {k} does not fit the padded input "
                         f"{h + top + bottom} x {w + left + right}")
    return hout, wout


def leaky_slope(slope: float, bits: int) -> tuple[int, int]:
    """The nearest m / 2^s to `slope` (>= 0) with 0 <= m < 2^bits; of equally near ones the
    smallest shift (so the fraction is in lowest terms): leaky_slope(0.1, 4) = (13, 7),
    leaky_slope(0.1, 8) = (205, 11)."""
    if not slope >= 0 or not np.isfinite(slope):
        raise ValueError(f"leaky slope {slope!r} must be a finite number >= 0")
    if not 1 <= bits <= 62:
        raise ValueError(f"multiplier width {bits} is outside 1..62")
    best = None
    for shift in range(0, 63):
        m = int(np.floor(slope * 2.0 ** shift + 0.5))
        if m >= 1 << bits:
            break
        error = abs(m / 2.0 ** shift - slope)
        if best is None or error < best[0]:
            best = (error, m, shift)
    if best is None:
        raise ValueError(f"leaky slope {slope} needs more than {bits} bits even unshifted")
    return best[1], best[2]


# -- shapes ----------------------------------------------------------------------------------

def output_shape(op, input_shapes: list[tuple], params: dict) -> tuple:
    """The per-sample output shape of a CNN op from its inputs' shapes and its params
    (role -> Param); a ValueError naming the op where attributes or shapes do not fit."""
    def chw(shape):
        if len(shape) != 3:
            raise ValueError(f"op {op.name} ({op.kind}): input shape {list(shape)} is not (C, H, W)")
        return tuple(int(s) for s in shape)

    if op.kind == "concat":
        if not input_shapes:
            raise ValueError(f"op {op.name} (concat): no inputs")
        shapes = [chw(s) for s in input_shapes]
        if len({s[1:] for s in shapes}) != 1:
            raise ValueError(f"op {op.name} (concat): inputs of different H x W {[list(s) for s in shapes]}")
        return (sum(s[0] for s in shapes),) + shapes[0][1:]
    if len(input_shapes) != 1:
        raise ValueError(f"op {op.name} ({op.kind}): takes one input, has {len(input_shapes)}")
    c, h, w = chw(input_shapes[0])
    if op.kind == "conv2d":
        if _int(op, "groups", 1, default=1) != 1:
            raise ValueError(f"op {op.name} (conv2d): groups must be 1")
        stride, pad = _int(op, "stride", 1), _pad(op)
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
                if _int(op, key, 2) > 62:
                    raise ValueError(f"op {op.name} (conv2d): {key} {op.attrs[key]} is above 62")
            transformed = params.get("transformed")
            if transformed is None or transformed.words.shape != weight.shape[:2] + (4, 4):
                raise ValueError(f"op {op.name} (conv2d): winograd needs param transformed, U' of shape "
                                 f"{list(weight.shape[:2]) + [4, 4]}")
            if not np.array_equal(transformed.words, winograd.transform_weights(weight)):
                raise ValueError(f"op {op.name} (conv2d): its transformed weights are not G' g G'^T of its weights")
        return (int(weight.shape[0]),) + _window(op, h, w, int(weight.shape[2]), stride, pad)
    if op.kind == "leaky":
        _int(op, "multiplier")
        if _int(op, "shift", 0) > 62:
            raise ValueError(f"op {op.name} (leaky): shift {op.attrs['shift']} is above 62")
        return (c, h, w)
    if op.kind == "maxpool":
        size = _int(op, "size", 1)
        return (c,) + _window(op, h, w, size, _int(op, "stride", 1), _pad(op, below=size))
    if op.kind == "upsample":
        stride = _int(op, "stride", 1)
        return (c, h * stride, w * stride)
    raise ValueError(f"op {op.name}: {op.kind!r} is not a CNN op")


# -- formats ---------------------------------------------------------------------------------

def _same_words(a: Fixed, b: Fixed) -> bool:
    return (a.bits, a.exp, a.signed) == (b.bits, b.exp, b.signed)


def format_problem(op, input_formats: list[Fixed], out: Fixed, params: dict) -> str | None:
    """What is wrong with the op's formats, or None."""
    if op.kind == "conv2d":
        acc_exp = input_formats[0].exp + params["weight"].format.exp
        if out.exp != acc_exp:
            return f"op {op.name}: accumulator exponent {out.exp} is not input + weight = {acc_exp}"
    elif op.kind in ("maxpool", "upsample", "concat"):
        for name, fmt in zip(op.inputs, input_formats):
            if not _same_words(fmt, out):
                return (f"op {op.name} ({op.kind}): input {name} is {fmt}, the output {out}; "
                        f"it must have the output's word length, exponent and signedness"
                        + (" (insert a requantize op before the route)" if op.kind == "concat" else ""))
    return None


def check_op(op, tensors: dict, params: dict) -> str | None:
    """`IntegerGraph.check` for a CNN op: attributes, the output tensor's shape, the formats."""
    roles = {role: params[name] for role, name in op.params.items()}
    try:
        shape = output_shape(op, [tensors[n].shape for n in op.inputs], roles)
    except ValueError as exc:
        return str(exc)
    out = tensors[op.output]
    if tuple(out.shape) != shape:
        return f"op {op.name} ({op.kind}) writes {op.output} of shape {list(out.shape)}, its inputs give {list(shape)}"
    return format_problem(op, [tensors[n].format for n in op.inputs], out.format, roles)


def _formats(graph, op, fmt):
    roles = {role: graph.params[name] for role, name in op.params.items()}
    problem = format_problem(op, [graph.tensors[n].format for n in op.inputs], fmt, roles)
    if problem:
        raise ValueError(problem)
    return roles


# -- kernels ---------------------------------------------------------------------------------

def conv_bound(x_fmt: Fixed, weight, bias, acc: Fixed) -> tuple[np.ndarray, int, int]:
    """A conv's pre-loaded biases (the accumulator's words), how many of them saturated, and
    the bound no sum passes: max over co of |preload[co]| + max|x| * sum |w[co]| (the kernel
    picks its exact type by it, the contract states it)."""
    preload, saturated = acc.requantize(bias.words, bias.format.exp)
    cout = weight.words.shape[0]
    bound = exact.partial_sum_bound(exact.largest_word(x_fmt), weight.words.reshape(cout, -1).T, preload)
    return preload, saturated, int(bound)


def _conv2d(graph, op, args, fmt):
    (x,) = args
    roles = _formats(graph, op, fmt)
    if op.attrs.get("groups", 1) != 1:
        raise ValueError(f"op {op.name} (conv2d): groups must be 1")
    x_fmt = graph.tensors[op.inputs[0]].format
    weight, bias = roles["weight"], roles["bias"]
    stride, (top, left, bottom, right) = int(op.attrs["stride"]), _pad(op)
    preload, preload_saturated, bound = conv_bound(x_fmt, weight, bias, fmt)
    bound, cout = float(bound), weight.words.shape[0]
    dtype = exact.exact_dtype(bound + 1)
    n, k = x.shape[0], weight.words.shape[2]
    if op.attrs.get("algorithm", "direct") == "winograd":
        acc, events = winograd.conv2d(x, roles["transformed"].words, preload, [top, left, bottom, right], op.attrs,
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


def _input_bound(graph, op, x) -> float:
    """The largest |word| op's input can hold: from its producer's bound when a conv2d wrote
    it (a 32-bit accumulator holds far smaller sums than its format allows, and a narrower
    exact type is faster), else from the words themselves."""
    producer = next((o for o in graph.ops if o.output == op.inputs[0]), None)
    if producer is not None and producer.kind == "conv2d":
        acc = graph.tensors[producer.output].format
        _, _, bound = conv_bound(graph.tensors[producer.inputs[0]].format, graph.param(producer, "weight"),
                                 graph.param(producer, "bias"), acc)
        return float(min(bound, exact.largest_word(acc)))
    return float(exact.largest_word_of(x))


def _leaky(graph, op, args, fmt):
    (x,) = args
    x_fmt = graph.tensors[op.inputs[0]].format
    m, s = int(op.attrs["multiplier"]), int(op.attrs["shift"])
    shift = x_fmt.exp + s - fmt.exp          # t (at exp x.exp + s) is shifted right by this into y
    dtype = exact.exact_dtype(_input_bound(graph, op, x) * max(1 << s, abs(m)) + 2.0 ** max(shift, 0) + 1)
    if not dtype.is_floating_point:
        x = x.to(torch.int64)
        return exact.requantize(torch.where(x >= 0, x * (1 << s), x * m), x_fmt.exp + s, fmt)
    # v = x * 2^(s - shift) (a power of two: exact), then where x < 0 times m / 2^s, which is
    # x * m / 2^shift, exact while x * m is an integer below the bound: v = t / 2^shift, rounded
    # in place as `exact.shift_round` rounds. One new buffer, every other pass in place (a
    # fresh feature map costs more to allocate than to compute).
    # Elementwise, so computed on the words in their memory order: a channels-last map as
    # its contiguous (N, H, W, C) view, where every pass and the range check run at full speed.
    last = x.dim() == 4 and not x.is_contiguous() and x.is_contiguous(memory_format=torch.channels_last)
    dense = x.permute(0, 2, 3, 1) if last else x
    v = dense.to(dtype, copy=True).mul_(2.0 ** (s - shift))
    F.leaky_relu(v, m / 2 ** s, inplace=True)
    if shift > 0:
        exact.round_in_place(v, fmt.rounding)
    v, count = exact.fit(v, fmt, in_place=True)
    v = v.to(exact.exact_dtype(exact.largest_word(fmt) + 1))
    return (v.permute(0, 3, 1, 2) if last else v), count


def _maxpool(graph, op, args, fmt):
    (x,) = args
    _formats(graph, op, fmt)
    size, stride = int(op.attrs["size"]), int(op.attrs["stride"])
    top, left, bottom, right = _pad(op, below=size)
    if x.is_floating_point():
        h, w = x.shape[2], x.shape[3]
        unreached = (top == left == 0 and (h + bottom - size) // stride == (h - size) // stride
                     and (w + right - size) // stride == (w - size) // stride)
        if unreached:                           # no window reaches the padding: pool the words as they are
            return F.max_pool2d(x, size, stride), 0
        xp = F.pad(x, (left, right, top, bottom), value=-float("inf"))
        return F.max_pool2d(xp, size, stride), 0
    xp = F.pad(x, (left, right, top, bottom), value=torch.iinfo(x.dtype).min)
    hout, wout = (xp.shape[2] - size) // stride + 1, (xp.shape[3] - size) // stride + 1
    out = None
    for ky in range(size):
        for kx in range(size):
            tap = xp[:, :, ky:ky + stride * (hout - 1) + 1:stride, kx:kx + stride * (wout - 1) + 1:stride]
            out = tap.clone() if out is None else torch.maximum(out, tap)
    return out, 0


def _upsample(graph, op, args, fmt):
    (x,) = args
    _formats(graph, op, fmt)
    s = int(op.attrs["stride"])
    n, c, h, w = x.shape
    return x[:, :, :, None, :, None].expand(n, c, h, s, w, s).reshape(n, c, h * s, w * s), 0


def _concat(graph, op, args, fmt):
    _formats(graph, op, fmt)
    dtype = exact.exact_dtype(exact.largest_word(fmt) + 1)
    return torch.cat([a.to(dtype) for a in args], dim=1), 0


KERNELS = {"conv2d": _conv2d, "leaky": _leaky, "maxpool": _maxpool, "upsample": _upsample, "concat": _concat}
