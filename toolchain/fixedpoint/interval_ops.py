"""The threshold classifier's integer op: interval tests and their vote (seed 002).

interval_votes  inputs [x], a vector of F feature words; params `low` and `high`, (C, F)
                words of x's format (the trained intervals, the threshold ROM); attrs `wrap`,
                the feature indices that are angles (hue): for those an interval with
                low > high runs through the top of the range and back from 0.
                    inside[c, f] = low[c, f] <= x[f] <= high[c, f]
                                   (wrap and low > high: x[f] >= low[c, f] or x[f] <= high[c, f])
                    y[c]         = the number of f inside           (C words)
                The output is unsigned, exponent 0, wide enough for F. Followed by `argmax`
                (ties: first), it is `train.threshold_classifier.predict`: the most votes, of
                equal votes the lowest class index, as a priority encoder does.
"""

from __future__ import annotations

import numpy as np
import torch

KIND = "interval_votes"


def check_op(op, tensors: dict, params: dict) -> str | None:
    """`IntegerGraph.check` for the op: params, shapes, wrap indices and formats."""
    if len(op.inputs) != 1 or set(op.params) != {"low", "high"}:
        return f"op {op.name} ({KIND}): takes one input and params low, high"
    x, out = tensors[op.inputs[0]], tensors[op.output]
    low, high = params[op.params["low"]], params[op.params["high"]]
    if len(x.shape) != 1:
        return f"op {op.name} ({KIND}): input shape {list(x.shape)} is not (features,)"
    features = x.shape[0]
    if low.words.ndim != 2 or low.words.shape[1] != features or high.words.shape != low.words.shape:
        return (f"op {op.name} ({KIND}): low {list(low.words.shape)} and high {list(high.words.shape)} must both be "
                f"(classes, {features})")
    if tuple(out.shape) != (low.words.shape[0],):
        return f"op {op.name} ({KIND}) writes {op.output} of shape {list(out.shape)}, not ({low.words.shape[0]},)"
    wrap = op.attrs.get("wrap", [])
    if not isinstance(wrap, list) or any(isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < features
                                         for i in wrap):
        return f"op {op.name} ({KIND}): wrap {wrap!r} must list feature indices 0..{features - 1}"
    for name, p in (("low", low), ("high", high)):
        if (p.format.bits, p.format.exp, p.format.signed) != (x.format.bits, x.format.exp, x.format.signed):
            return f"op {op.name} ({KIND}): {name} is {p.format}, the input {x.format}: they are compared word to word"
    f = out.format
    if f.signed or f.exp != 0 or f.max_int < features:
        return f"op {op.name} ({KIND}): the output {f} must be unsigned, exponent 0, and hold {features}"
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    low = torch.as_tensor(graph.param(op, "low").words).to(x.dtype)
    high = torch.as_tensor(graph.param(op, "high").words).to(x.dtype)
    v = x[:, None, :]                                      # (N, 1, F) against (C, F)
    inside = (v >= low) & (v <= high)
    wrap = np.zeros(low.shape[1], bool)
    wrap[op.attrs.get("wrap", [])] = True
    through = torch.as_tensor(wrap)[None, :] & (low > high)
    inside = torch.where(through, (v >= low) | (v <= high), inside)
    return inside.sum(dim=-1).to(torch.float32), 0
