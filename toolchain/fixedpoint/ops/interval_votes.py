"""interval_votes: per class, how many features lie in its trained intervals (seed 002).

inputs [x], a vector of F feature words; params `low` and `high` and attr `wrap` as
`interval_tests` states them.
    y[c] = the number of f inside[c, f]           (C words)
The output is unsigned, exponent 0, wide enough for F. Followed by `argmax` (ties: first),
it is `models.threshold_classifier.predict`: the most votes, of equal votes the lowest class
index, as a priority encoder does.
"""

from __future__ import annotations

import torch

from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.ops import interval_tests
from toolchain.fixedpoint.ops.spec import OpSpec, one_op_graph, random_words

KIND = interval_tests.VOTES


def check(graph, op) -> str | None:
    problem = interval_tests.check_common(graph, op, {"low", "high"})
    if problem:
        return problem
    f, features = graph.tensors[op.output].format, graph.tensors[op.inputs[0]].shape[0]
    if f.signed or f.exp != 0 or f.max_int < features:
        return f"op {op.name} ({KIND}): the output {f} must be unsigned, exponent 0, and hold {features}"
    return None


def kernel(graph, op, args, fmt):
    (x,) = args
    low = torch.as_tensor(graph.param(op, "low").words).to(x.dtype)
    high = torch.as_tensor(graph.param(op, "high").words).to(x.dtype)
    inside, _ = interval_tests.inside(op, x[:, None, :], low, high)        # (N, 1, F) against (C, F)
    return inside.sum(dim=-1).to(torch.float32), 0


def reference(graph, op, args):
    low, high = graph.param(op, "low").words.tolist(), graph.param(op, "high").words.tolist()
    wrap = set(op.attrs.get("wrap", []))
    return [[sum(interval_tests.literal_inside(v, low[c][f], high[c][f], f in wrap)
                 for f, v in enumerate(sample)) for c in range(len(low))] for sample in args[0]], 0


def describe(graph, op) -> dict:
    low = graph.param(op, "low")
    common = interval_tests.text(op, low)
    wrap = common["wrap"]
    return {**common, "table_index": f"{op.params['low']}[c][f], {op.params['high']}[c][f]: class c, feature f",
            "rule": (f"{op.output}[c] = the number of features f with low[c][f] <= {op.inputs[0]}[f] <= "
                     f"high[c][f]; for the wrapping features {wrap}, an interval with low > high holds x >= low or "
                     "x <= high")}


def constants(prefix, described) -> list[tuple]:
    return [(f"{prefix}_CLASSES", described["classes"], ""), (f"{prefix}_FEATURES", described["features"], ""),
            (f"{prefix}_WRAP_MASK", sum(1 << i for i in described["wrap"]),
             "bit f set: feature f's interval with low > high runs through 0")]


def example(rng):
    x = Fixed(int(rng.integers(3, 10)), 0, signed=False)
    classes, features = int(rng.integers(1, 5)), int(rng.integers(1, 6))
    wrap = sorted({int(i) for i in rng.integers(0, features, int(rng.integers(0, 2)))})
    description, words = one_op_graph(KIND, {"x": (x, (features,))},
                                      (Fixed(max(1, features.bit_length()), 0, signed=False), (classes,)),
                                      {"low": (x, random_words(rng, x, (classes, features))),
                                       "high": (x, random_words(rng, x, (classes, features)))}, {"wrap": wrap})
    return description, words, {"x": random_words(rng, x, (11, features))}


SPEC = OpSpec(KIND, check, kernel, reference, describe, constants, example)
