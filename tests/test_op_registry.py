"""Every integer op of the registry: its kernel equals its literal reference, and it is complete.

One loop over `toolchain.fixedpoint.ops.REGISTRY`: for each op kind, random one-op graphs from
its own `example` (random shapes and formats, every rounding and overflow, narrow words that
saturate or wrap) are read back through `IntegerGraph.from_description` (so its `check` accepts
them), run by the engine (its kernel, in two chunks, and forced into int64) and by the op's
slow literal reference, and must agree word for word and saturation event for event. An op
added to the registry is tested here without a line of test code.
"""

from dataclasses import replace

import numpy as np
import pytest
import torch

from toolchain.export import contract
from toolchain.fixedpoint import engine, exact
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops import REGISTRY, spec, straight_through

KINDS = sorted(REGISTRY)
SEEDS = range(12)


def example_graph(kind: str, seed: int):
    description, words, inputs = REGISTRY[kind].example(np.random.default_rng(1000 * KINDS.index(kind) + seed))
    return IntegerGraph.from_description(description, words, f"{kind} example {seed}"), inputs


def agree(graph: IntegerGraph, inputs: dict, chunk=None):
    fast = engine.run(graph, inputs, chunk=chunk)
    slow, events = engine.run_reference(graph, inputs)
    for name in slow:
        assert fast.words(name).tolist() == slow[name], name
    assert {name: fast.saturated[name] for name in events} == events


def test_the_registry_holds_every_op_once_under_its_own_name():
    assert len(KINDS) == 14
    assert all(REGISTRY[kind].kind == kind for kind in KINDS)
    with pytest.raises(KeyError, match="unknown op 'conv3d'; the integer ops are offset, dense"):
        spec("conv3d")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("seed", SEEDS)
def test_the_kernel_equals_the_literal_reference(kind, seed):
    graph, inputs = example_graph(kind, seed)
    agree(graph, inputs, chunk=max(1, len(next(iter(inputs.values()))) // 2))      # two chunks or more


@pytest.mark.parametrize("kind", KINDS)
def test_the_kernel_in_int64_equals_the_literal_reference(kind, monkeypatch):
    monkeypatch.setattr(exact, "EXACT_FLOAT32", 2 ** 2)
    monkeypatch.setattr(exact, "EXACT_FLOAT64", 2 ** 3)
    for seed in range(4):
        graph, inputs = example_graph(kind, seed)
        agree(graph, inputs)


@pytest.mark.parametrize("kind", KINDS)
def test_the_examples_reach_saturation_where_the_op_can_saturate(kind):
    """The examples are not all benign: over the seeds, an op that can overflow does."""
    total = 0
    for seed in SEEDS:
        graph, inputs = example_graph(kind, seed)
        total += sum(engine.run(graph, inputs).saturated.values())
    can_overflow = kind in ("offset", "dense", "requantize", "conv2d", "leaky", "conv_pool")
    assert (total > 0) == can_overflow, total


@pytest.mark.parametrize("kind", KINDS)
def test_every_op_describes_itself_for_the_contract_and_the_headers(kind):
    graph, _ = example_graph(kind, 0)
    (entry,) = contract.arithmetic(graph)["ops"]
    assert entry["op"] == kind and entry["output"] == "y"
    rows = contract.constants(graph)
    assert all(isinstance(value, int) for _, value, _ in rows)
    assert len({name for name, _, _ in rows}) == len(rows)      # no header constant twice


def test_a_tensor_shift_is_a_saturated_reference_shift():
    """The reference's arithmetic itself, by hand: -5 >> 1 by each rounding, and a fit."""
    from toolchain.fixedpoint.format import Fixed
    from toolchain.fixedpoint.ops import literal
    assert [literal.shift(-5, 1, r) for r in ("floor", "half_up", "half_even", "toward_zero")] == [-3, -2, -2, -2]
    assert literal.fit(9, Fixed(4, 0)) == (7, 1) and literal.fit(9, Fixed(4, 0, overflow="wrap")) == (-7, 1)


def test_no_module_outside_the_ops_branches_on_an_op_kind_by_name():
    """What an op does is looked up, never tested for: no `op.kind == "conv2d"` (or `in (...)`
    of op names) anywhere in the package but the ops' own modules."""
    import ast
    from pathlib import Path
    package = Path(__file__).resolve().parents[1] / "toolchain"
    found = []
    for path in package.rglob("*.py"):
        if path.parent.name == "ops" and path.parent.parent.name == "fixedpoint":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not (isinstance(node, ast.Compare) and isinstance(node.left, ast.Attribute)
                    and node.left.attr == "kind"):
                continue
            names = [c.value for comp in node.comparators for c in ast.walk(comp)
                     if isinstance(c, ast.Constant) and isinstance(c.value, str)]
            if any(name in REGISTRY for name in names):
                found.append(f"{path.relative_to(package.parent)}:{node.lineno}")
    assert not found, found


# -- the trainable form (quantization-aware fine-tuning's base) --------------------------------

TRAINABLE = [kind for kind in KINDS if REGISTRY[kind].surrogate is not None]


def nudged_params(graph, op, rng):
    """Each trained param as real values off its words by up to 0.7 of a step (so words move)."""
    values = {}
    for role in spec(op.kind).trained:
        p = graph.param(op, role)
        values[role] = torch.as_tensor((p.words + rng.uniform(-0.7, 0.7, p.words.shape)) * 2.0 ** -p.format.exp,
                                       dtype=torch.float64).requires_grad_()
    return values


def test_the_trainable_ops_are_those_that_carry_a_gradient():
    assert sorted(TRAINABLE) == sorted(set(KINDS) - {"argmax", "argmin", "interval_votes", "interval_distance"})
    graph, inputs = example_graph("argmax", 0)
    with pytest.raises(ValueError, match="it has no gradient"):
        straight_through.forward(spec("argmax"), graph, graph.ops[0], [torch.as_tensor(inputs["x"])])


@pytest.mark.parametrize("kind", TRAINABLE)
def test_the_trainable_form_gives_the_kernels_words_and_the_surrogates_gradient(kind):
    moved = 0
    for seed in range(6):
        graph, inputs = example_graph(kind, seed)
        op, rng = graph.ops[0], np.random.default_rng(seed)
        args = [torch.as_tensor(inputs[n], dtype=torch.float64).requires_grad_() for n in op.inputs]
        params = nudged_params(graph, op, rng)
        out = straight_through.forward(spec(kind), graph, op, args, params)
        # the words: the kernel's on the params as quantize brings them into their formats
        quantized = {name: replace(graph.params[name], words=graph.params[name].format.quantize(
            params[role].detach().numpy())[0]) for role, name in op.params.items() if role in params}
        deployed = spec(kind).refresh(replace(graph, params={**graph.params, **quantized}), op)
        words = engine.run(deployed, inputs).words("y")
        assert np.array_equal(out.detach().numpy(), words)
        moved += sum(not np.array_equal(q.words, graph.params[n].words) for n, q in quantized.items())
        # the gradient: the surrogate's, where no output word saturated
        out.sum().backward()
        fresh = [a.detach().clone().requires_grad_() for a in args]
        fmt = graph.tensors["y"].format
        word_params = {role: torch.as_tensor(deployed.param(op, role).words, dtype=torch.float64).requires_grad_()
                       for role in params}
        if "transformed" in op.params:
            word_params["transformed"] = torch.as_tensor(deployed.param(op, "transformed").words, dtype=torch.float64)
        surrogate = spec(kind).surrogate(deployed, op, fresh, word_params)
        inside = (surrogate >= fmt.min_int - 1) & (surrogate <= fmt.max_int + 1)
        (surrogate * inside).sum().backward()
        for a, f in zip(args, fresh):
            assert torch.allclose(a.grad, f.grad), (kind, seed)
        for role, value in params.items():
            step = 2.0 ** graph.params[op.params[role]].format.exp
            inside_param = ((value.detach() * step >= graph.params[op.params[role]].format.min_int - 1)
                            & (value.detach() * step <= graph.params[op.params[role]].format.max_int + 1))
            assert torch.allclose(value.grad, word_params[role].grad * step * inside_param), (kind, seed, role)
    assert moved or not spec(kind).trained, "no parameter word moved"


@pytest.mark.parametrize("kind", ["conv2d", "leaky", "requantize", "dense", "offset"])
def test_the_surrogate_is_the_op_within_its_rounding_where_nothing_saturates(kind):
    """The gradient is that of the op itself: unrounded, the surrogate lies within a step of
    every output word once the output is wide enough that nothing saturates (the kernel rounds
    once: a requantize, a leaky's output, a bias aligned to the accumulator)."""
    for seed in SEEDS:
        graph, inputs = example_graph(kind, seed)
        op = graph.ops[0]
        if op.attrs.get("algorithm") == "winograd":      # its narrow V, M registers saturate inside
            continue
        y = graph.tensors["y"]
        wide = replace(graph, tensors={**graph.tensors, "y": replace(y, format=y.format.with_(bits=48, signed=True))})
        result = engine.run(wide, inputs)
        assert sum(result.saturated.values()) == 0
        params = {role: torch.as_tensor(graph.params[name].words, dtype=torch.float64)
                  for role, name in op.params.items()}
        surrogate = spec(kind).surrogate(wide, op, [torch.as_tensor(inputs[n], dtype=torch.float64) for n in op.inputs],
                                         params)
        assert (surrogate - torch.as_tensor(result.words("y"), dtype=torch.float64)).abs().max() <= 1, (kind, seed)
