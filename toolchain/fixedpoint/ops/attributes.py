"""Reading an op's attributes with their checks, and the window rule conv2d and maxpool share.

Each reader raises a ValueError naming the op, its kind and the attribute: `IntegerGraph.check`
turns it into its problem text, so a graph file with a bad attribute is refused in one line.
"""

from __future__ import annotations

import numpy as np


def integer(op, key, low=None, default=None) -> int:
    value = op.attrs.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"op {op.name} ({op.kind}): attribute {key} must be an integer, not {value!r}")
    if low is not None and value < low:
        raise ValueError(f"op {op.name} ({op.kind}): attribute {key} = {value} must be at least {low}")
    return int(value)


def pad(op, below=None) -> list[int]:
    """[top, left, bottom, right], each >= 0 (and below the window size when given)."""
    value = op.attrs.get("pad", [0, 0, 0, 0])
    if (not isinstance(value, (list, tuple)) or len(value) != 4
            or any(isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 0 for p in value)):
        raise ValueError(f"op {op.name} ({op.kind}): attribute pad must be [top, left, bottom, right] "
                         f"of integers >= 0, not {value!r}")
    if below is not None and any(p >= below for p in value):
        raise ValueError(f"op {op.name} ({op.kind}): pad {list(value)} must be below the size {below} "
                         f"(a window must hold an image position)")
    return [int(p) for p in value]


def window(op, h, w, k, stride, padding) -> tuple[int, int]:
    """Hout, Wout of a K x K window moved by `stride` over the padded input."""
    top, left, bottom, right = padding
    hout, wout = (h + top + bottom - k) // stride + 1, (w + left + right - k) // stride + 1
    if h + top + bottom < k or w + left + right < k:
        raise ValueError(f"op {op.name} ({op.kind}): window {k} does not fit the padded input "
                         f"{h + top + bottom} x {w + left + right}")
    return hout, wout


def chw(op, shape) -> tuple[int, int, int]:
    if len(shape) != 3:
        raise ValueError(f"op {op.name} ({op.kind}): input shape {list(shape)} is not (C, H, W)")
    return tuple(int(s) for s in shape)


def one_input(op, input_shapes) -> tuple[int, int, int]:
    if len(input_shapes) != 1:
        raise ValueError(f"op {op.name} ({op.kind}): takes one input, has {len(input_shapes)}")
    return chw(op, input_shapes[0])


def same_words(a, b) -> bool:
    """Two formats whose words mean the same (bits, exponent, signedness)."""
    return (a.bits, a.exp, a.signed) == (b.bits, b.exp, b.signed)


def words_kept(op, input_formats, out, route: bool = False) -> str | None:
    """The rule of an op that moves words without changing them (a pool, an upsample, a route):
    every input has the output's word length, exponent and signedness."""
    for name, fmt in zip(op.inputs, input_formats):
        if not same_words(fmt, out):
            return (f"op {op.name} ({op.kind}): input {name} is {fmt}, the output {out}; "
                    f"it must have the output's word length, exponent and signedness"
                    + (" (insert a requantize op before the route)" if route else ""))
    return None


def kept_input(graph, op, args, out):
    """The one input of an op that moves words unchanged (a pool, an upsample), its format
    checked against the output's (`words_kept`; a ValueError where it differs)."""
    problem = words_kept(op, [graph.tensors[op.inputs[0]].format], out)
    if problem:
        raise ValueError(problem)
    (x,) = args
    return x


def checked(graph, op, output_shape, format_problem=None) -> str | None:
    """An op's check from its shape rule and its format rule (on input formats, output format)."""
    try:
        shape = output_shape(op, [graph.tensors[n].shape for n in op.inputs])
    except ValueError as exc:
        return str(exc)
    return shape_problem(graph, op, shape) or (format_problem and format_problem(
        op, [graph.tensors[n].format for n in op.inputs], graph.tensors[op.output].format))


def shape_problem(graph, op, shape) -> str | None:
    out = graph.tensors[op.output]
    if tuple(out.shape) != tuple(shape):
        return f"op {op.name} ({op.kind}) writes {op.output} of shape {list(out.shape)}, its inputs give {list(shape)}"
    return None


def window_text(op, k: int) -> dict:
    """The contract's stride, pad and output-size rule of a K x K window (conv2d, maxpool)."""
    stride, padding = int(op.attrs["stride"]), [int(p) for p in op.attrs.get("pad", [0, 0, 0, 0])]
    return {"stride": stride, "pad": padding,
            "pad_order": "[top, left, bottom, right]",
            "output_size": f"Hout = (H + {padding[0]} + {padding[2]} - {k}) // {stride} + 1, "
                           f"Wout = (W + {padding[1]} + {padding[3]} - {k}) // {stride} + 1",
            "position": (f"output (oy, ox) reads input row oy*{stride} - {padding[0]} + ky, "
                         f"column ox*{stride} - {padding[1]} + kx")}


def window_constants(prefix: str, described: dict) -> list[tuple]:
    return [(f"{prefix}_STRIDE", described["stride"], "")] + [
        (f"{prefix}_PAD_{side}", p, described["padding"])
        for side, p in zip(("TOP", "LEFT", "BOTTOM", "RIGHT"), described["pad"])]


def signed_shift(amount: int, direction: str) -> int:
    """A header's shift: right shifts positive, a left shift negative."""
    return -amount if direction == "left" else amount
