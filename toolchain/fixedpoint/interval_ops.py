"""The threshold classifier's integer ops: interval tests and their vote, or their distance (seed 002).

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

interval_distance  inputs [x] as above; params `low`, `high` (as above), `weight`, (C, F)
                unsigned words (the weight ROM: about 2^WEIGHT_SHIFT / the interval's width),
                and `rank`, C unsigned words 0..C-1, each once (the rank ROM: each class's
                place by name); attrs `wrap` (as above) and `period` (of the wrapping
                features: 360 for hue).
                    out[c, f] = 0 when x[f] is inside; else low[c, f] - x[f] or x[f] - high[c, f],
                                whichever is positive (wrapping features: the fewer steps
                                around the period to low or from high)
                    y[c]      = (sum_f out[c, f] * weight[c, f]) * C + rank[c]      (C words)
                The output is unsigned, exponent 0, wide enough for the largest y the
                inputs' range allows (checked: it never overflows). The keys all differ, so
                `argmin` picks one class whatever order the classes are listed in; it is
                `train.threshold_classifier.predict` with rule "nearest".
"""

from __future__ import annotations

import numpy as np
import torch

from toolchain.fixedpoint.exact import exact_dtype, largest_word

KIND = "interval_votes"
DISTANCE = "interval_distance"
KINDS = (KIND, DISTANCE)


def check_op(op, tensors: dict, params: dict) -> str | None:
    """`IntegerGraph.check` for either op: params, shapes, wrap indices and formats."""
    wanted = {"low", "high"} | ({"weight", "rank"} if op.kind == DISTANCE else set())
    if len(op.inputs) != 1 or set(op.params) != wanted:
        return f"op {op.name} ({op.kind}): takes one input and params {', '.join(sorted(wanted))}"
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
    if op.kind == DISTANCE:
        return _check_distance(op, x, out, low, params[op.params["weight"]], params[op.params["rank"]])
    f = out.format
    if f.signed or f.exp != 0 or f.max_int < features:
        return f"op {op.name} ({KIND}): the output {f} must be unsigned, exponent 0, and hold {features}"
    return None


def _check_distance(op, x, out, low, weight, rank) -> str | None:
    classes = low.words.shape[0]
    if weight.words.shape != low.words.shape or weight.format.signed or weight.format.exp != 0:
        return f"op {op.name} ({DISTANCE}): weight must be unsigned (classes, features) words like low"
    period = op.attrs.get("period")
    if rank.words.shape != (classes,) or sorted(rank.words.tolist()) != list(range(classes)):
        return f"op {op.name} ({DISTANCE}): rank must hold 0..{classes - 1}, each once"
    if op.attrs.get("wrap") and (isinstance(period, bool) or not isinstance(period, int) or not
                                 0 < period <= x.format.max_int + 1):
        return f"op {op.name} ({DISTANCE}): period {period!r} must be a whole number 1..{x.format.max_int + 1}"
    f, largest = out.format, largest_key(op, x, low.words, weight.words)
    if f.signed or f.exp != 0 or f.max_int < largest:
        return f"op {op.name} ({DISTANCE}): the output {f} must be unsigned, exponent 0, and hold {largest}"
    return None


def largest_key(op, x, low: np.ndarray, weight: np.ndarray) -> int:
    """The largest output word any input word can give: every feature as far outside as it can be."""
    features = low.shape[1]
    far = np.full(features, x.format.max_int - x.format.min_int, np.int64)
    for i in op.attrs.get("wrap", []):
        far[i] = op.attrs["period"] // 2
    classes = low.shape[0]
    return int((weight.astype(object) * far.astype(object)).sum(axis=1).max()) * classes + classes - 1


def _inside(op, v, low, high):
    """(N, C, F) bool: each word within each class's interval; a wrapping feature's interval
    with low > high holds v >= low or v <= high. Also: the (F,) wrap mask."""
    wrap = np.zeros(low.shape[1], bool)
    wrap[op.attrs.get("wrap", [])] = True
    through = torch.as_tensor(wrap)[None, :] & (low > high)
    return torch.where(through, (v >= low) | (v <= high), (v >= low) & (v <= high)), wrap


def kernel(graph, op, args, fmt):
    if op.kind == DISTANCE:
        return _distance(graph, op, args)
    (x,) = args
    low = torch.as_tensor(graph.param(op, "low").words).to(x.dtype)
    high = torch.as_tensor(graph.param(op, "high").words).to(x.dtype)
    inside, _ = _inside(op, x[:, None, :], low, high)        # (N, 1, F) against (C, F)
    return inside.sum(dim=-1).to(torch.float32), 0


def _distance(graph, op, args):
    (x,) = args
    low = torch.as_tensor(graph.param(op, "low").words)
    high = torch.as_tensor(graph.param(op, "high").words)
    weight = torch.as_tensor(graph.param(op, "weight").words)
    v = x.to(torch.int64)[:, None, :]
    plain = torch.clamp(torch.maximum(low - v, v - high), min=0)
    inside, wrap = _inside(op, v, low, high)
    if wrap.any():
        period = op.attrs["period"]
        around = torch.where(inside, 0, torch.minimum((low - v) % period, (v - high) % period))
        plain = torch.where(torch.as_tensor(wrap)[None, None, :], around, plain)
    classes = low.shape[0]
    keys = (plain * weight).sum(dim=-1) * classes + torch.as_tensor(graph.param(op, "rank").words)[None, :]
    return keys.to(exact_dtype(largest_word(graph.tensors[op.output].format) + 1)), 0
