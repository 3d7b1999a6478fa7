"""Every integer op of the registry: its kernel equals its literal reference, and it is complete.

One loop over `toolchain.fixedpoint.ops.REGISTRY`: for each op kind, random one-op graphs from
its own `example` (random shapes and formats, every rounding and overflow, narrow words that
saturate or wrap) are read back through `IntegerGraph.from_description` (so its `check` accepts
them), run by the engine (its kernel, in two chunks, and forced into int64) and by the op's
slow literal reference, and must agree word for word and saturation event for event. An op
added to the registry is tested here without a line of test code.
"""

import numpy as np
import pytest

from toolchain.export import contract
from toolchain.fixedpoint import engine, exact
from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops import REGISTRY, spec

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
            if not (isinstance(node, ast.Compare) and isinstance(node.left, ast.Attribute) and node.left.attr == "kind"):
                continue
            names = [c.value for comp in node.comparators for c in ast.walk(comp)
                     if isinstance(c, ast.Constant) and isinstance(c.value, str)]
            if any(name in REGISTRY for name in names):
                found.append(f"{path.relative_to(package.parent)}:{node.lineno}")
    assert not found, found
