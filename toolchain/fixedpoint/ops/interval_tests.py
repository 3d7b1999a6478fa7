"""What interval_votes and interval_distance share: the trained intervals and the inside test.

Both read x, a vector of F feature words, against params `low` and `high`, (C, F) words of
x's format (the threshold ROM); attr `wrap` lists the features that are angles (hue): for
those an interval with low > high runs through the top of the range and back from 0.
    inside[c, f] = low[c, f] <= x[f] <= high[c, f]
                   (wrap and low > high: x[f] >= low[c, f] or x[f] <= high[c, f])
"""

from __future__ import annotations

import numpy as np
import torch

VOTES = "interval_votes"


def check_common(graph, op, wanted: set) -> str | None:
    """Params, shapes, wrap indices and the intervals' formats (messages name interval_votes,
    as they always have)."""
    if len(op.inputs) != 1 or set(op.params) != wanted:
        return f"op {op.name} ({op.kind}): takes one input and params {', '.join(sorted(wanted))}"
    x, out = graph.tensors[op.inputs[0]], graph.tensors[op.output]
    low, high = graph.param(op, "low"), graph.param(op, "high")
    if len(x.shape) != 1:
        return f"op {op.name} ({VOTES}): input shape {list(x.shape)} is not (features,)"
    features = x.shape[0]
    if low.words.ndim != 2 or low.words.shape[1] != features or high.words.shape != low.words.shape:
        return (f"op {op.name} ({VOTES}): low {list(low.words.shape)} and high {list(high.words.shape)} must both be "
                f"(classes, {features})")
    if tuple(out.shape) != (low.words.shape[0],):
        return f"op {op.name} ({VOTES}) writes {op.output} of shape {list(out.shape)}, not ({low.words.shape[0]},)"
    wrap = op.attrs.get("wrap", [])
    if not isinstance(wrap, list) or any(isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < features
                                         for i in wrap):
        return f"op {op.name} ({VOTES}): wrap {wrap!r} must list feature indices 0..{features - 1}"
    for name, p in (("low", low), ("high", high)):
        if (p.format.bits, p.format.exp, p.format.signed) != (x.format.bits, x.format.exp, x.format.signed):
            return f"op {op.name} ({VOTES}): {name} is {p.format}, the input {x.format}: they are compared word to word"
    return None


def inside(op, v, low, high):
    """(N, C, F) bool: each word within each class's interval; a wrapping feature's interval
    with low > high holds v >= low or v <= high. Also: the (F,) wrap mask."""
    wrap = np.zeros(low.shape[1], bool)
    wrap[op.attrs.get("wrap", [])] = True
    through = torch.as_tensor(wrap)[None, :] & (low > high)
    return torch.where(through, (v >= low) | (v <= high), (v >= low) & (v <= high)), wrap


def literal_inside(v: int, low: int, high: int, wraps: bool) -> bool:
    return (v >= low or v <= high) if wraps and low > high else low <= v <= high


def text(op, low) -> dict:
    classes, features = low.words.shape
    return {"low": op.params["low"], "high": op.params["high"], "classes": int(classes), "features": int(features),
            "wrap": list(op.attrs.get("wrap", []))}
