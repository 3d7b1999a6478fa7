"""interval_distance: per class, how far the features lie outside its intervals, with a rank.

inputs [x] as `interval_tests` states; params `low`, `high` (as there), `weight`, (C, F)
unsigned words (the weight ROM: about 2^WEIGHT_SHIFT / the interval's width), and `rank`,
C unsigned words 0..C-1, each once (the rank ROM: each class's place by name); attrs `wrap`
and `period` (of the wrapping features: 360 for hue).
    out[c, f] = 0 when x[f] is inside; else low[c, f] - x[f] or x[f] - high[c, f],
                whichever is positive (wrapping features: the fewer steps around the
                period to low or from high)
    y[c]      = (sum_f out[c, f] * weight[c, f]) * C + rank[c]      (C words)
The output is unsigned, exponent 0, wide enough for the largest y the inputs' range allows
(checked: it never overflows). The keys all differ, so `argmin` picks one class whatever
order the classes are listed in; it is `models.threshold_classifier.predict` with rule
"nearest".
"""

from __future__ import annotations

import numpy as np
import torch

from toolchain.fixedpoint import exact
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.ops import interval_tests
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_words

KIND = "interval_distance"


def largest_key(op, x, low: np.ndarray, weight: np.ndarray) -> int:
    """The largest output word any input word can give: every feature as far outside as it can be."""
    features = low.shape[1]
    far = np.full(features, x.format.max_int - x.format.min_int, np.int64)
    for i in op.attrs.get("wrap", []):
        far[i] = op.attrs["period"] // 2
    classes = low.shape[0]
    return int((weight.astype(object) * far.astype(object)).sum(axis=1).max()) * classes + classes - 1


def check(graph, op) -> str | None:
    problem = interval_tests.check_common(graph, op, {"low", "high", "weight", "rank"})
    if problem:
        return problem
    x, out = graph.tensors[op.inputs[0]], graph.tensors[op.output]
    low, weight, rank = graph.param(op, "low"), graph.param(op, "weight"), graph.param(op, "rank")
    classes = low.words.shape[0]
    if weight.words.shape != low.words.shape or weight.format.signed or weight.format.exp != 0:
        return f"op {op.name} ({KIND}): weight must be unsigned (classes, features) words like low"
    period = op.attrs.get("period")
    if rank.words.shape != (classes,) or sorted(rank.words.tolist()) != list(range(classes)):
        return f"op {op.name} ({KIND}): rank must hold 0..{classes - 1}, each once"
    if op.attrs.get("wrap") and (isinstance(period, bool) or not isinstance(period, int) or not
                                 0 < period <= x.format.max_int + 1):
        return f"op {op.name} ({KIND}): period {period!r} must be a whole number 1..{x.format.max_int + 1}"
    f, largest = out.format, largest_key(op, x, low.words, weight.words)
    if f.signed or f.exp != 0 or f.max_int < largest:
        return f"op {op.name} ({KIND}): the output {f} must be unsigned, exponent 0, and hold {largest}"
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    low = torch.as_tensor(graph.param(op, "low").words)
    high = torch.as_tensor(graph.param(op, "high").words)
    weight = torch.as_tensor(graph.param(op, "weight").words)
    v = x.to(torch.int64)[:, None, :]
    plain = torch.clamp(torch.maximum(low - v, v - high), min=0)
    inside, wrap = interval_tests.inside(op, v, low, high)
    if wrap.any():
        period = op.attrs["period"]
        around = torch.where(inside, 0, torch.minimum((low - v) % period, (v - high) % period))
        plain = torch.where(torch.as_tensor(wrap)[None, None, :], around, plain)
    classes = low.shape[0]
    keys = (plain * weight).sum(dim=-1) * classes + torch.as_tensor(graph.param(op, "rank").words)[None, :]
    return keys.to(exact.exact_dtype(exact.largest_word(graph.tensors[op.output].format) + 1)), 0


def reference(graph, op, args):
    low, high = graph.param(op, "low").words.tolist(), graph.param(op, "high").words.tolist()
    weight, ranks = graph.param(op, "weight").words.tolist(), graph.param(op, "rank").words.tolist()
    wrap, period = set(op.attrs.get("wrap", [])), op.attrs.get("period")
    keys = []
    for sample in args[0]:
        row = []
        for c in range(len(low)):
            total = 0
            for f, v in enumerate(sample):
                lo, hi = low[c][f], high[c][f]
                if f in wrap:
                    inside = interval_tests.literal_inside(v, lo, hi, True)
                    steps = 0 if inside else min((lo - v) % period, (v - hi) % period)
                else:
                    steps = max(lo - v, v - hi, 0)
                total += steps * weight[c][f]
            row.append(total * len(low) + ranks[c])
        keys.append(row)
    return keys, 0


def describe(graph, op) -> dict:
    low = graph.param(op, "low")
    classes = low.words.shape[0]
    wrap, period, x = list(op.attrs.get("wrap", [])), op.attrs.get("period"), op.inputs[0]
    common = interval_tests.text(op, low)
    return {"low": common["low"], "high": common["high"], "weight": op.params["weight"],
            "rank": op.params["rank"], "classes": common["classes"], "features": common["features"], "wrap": wrap,
            "period": period,
            "table_index": (f"{op.params['low']}[c][f], {op.params['high']}[c][f], {op.params['weight']}[c][f]: "
                            f"class c, feature f; {op.params['rank']}[c]: class c"),
            "rule": (f"out[c][f] = 0 when low[c][f] <= {x}[f] <= high[c][f], else max(low[c][f] - {x}[f], {x}[f] - "
                     f"high[c][f]); for the wrapping features {wrap} (period {period}): 0 when inside (an interval "
                     f"with low > high holds x >= low or x <= high), else min((low - x) mod {period}, (x - high) mod "
                     f"{period}); {op.output}[c] = (sum_f out[c][f] * weight[c][f]) * {classes} + rank[c], exact "
                     f"(the output's width holds the largest sum); then argmin")}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_CLASSES", described["classes"], ""), (f"{prefix}_FEATURES", described["features"], ""),
            (f"{prefix}_WRAP_MASK", sum(1 << i for i in described["wrap"]),
             "bit f set: feature f is an angle (distance around the period)"),
            (f"{prefix}_PERIOD", described["period"] or 0, "the angle features' period")]


def example(rng):
    x = Fixed(int(rng.integers(4, 10)), 0, signed=False)
    classes, features = int(rng.integers(1, 5)), int(rng.integers(1, 6))
    wrap = sorted({int(i) for i in rng.integers(0, features, int(rng.integers(0, 2)))})
    period = int(rng.integers(2, x.max_int + 2))
    weight_fmt = Fixed(int(rng.integers(1, 8)), 0, signed=False)
    low, weight = random_words(rng, x, (classes, features)), random_words(rng, weight_fmt, (classes, features))
    attrs = {"wrap": wrap, "period": period}
    far = [period // 2 if f in wrap else x.max_int for f in range(features)]
    largest = max(sum(int(w) * d for w, d in zip(row, far)) for row in weight.tolist()) * classes + classes - 1
    rank_fmt = Fixed(max(1, classes.bit_length()), 0, signed=False)
    description, words = one_op_graph(KIND, {"x": (x, (features,))},
                                      (Fixed(max(1, largest.bit_length()), 0, signed=False), (classes,)),
                                      {"low": (x, low), "high": (x, random_words(rng, x, (classes, features))),
                                       "weight": (weight_fmt, weight),
                                       "rank": (rank_fmt, rng.permutation(classes))}, attrs)
    x_words = random_words(rng, x, (11, features))
    for f in wrap:                               # angles lie within the period
        x_words[:, f] %= period
    return description, words, {"x": x_words}


SPEC = OpSpec(KIND, check, kernel, reference, describe, constants, example)
