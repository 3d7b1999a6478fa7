"""Training an integer graph's parameters in its own arithmetic (quantization-aware fine-tuning's core).

The quantize stage gives every tensor and parameter its format; fine-tuning then moves the
trained parameters' real values while every op computes exactly as the deployed circuit:

    values = trainable_values(graph)          the weights and biases as real values
    words  = forward(graph, inputs, values)   every tensor's words, each op's trainable form
                                              (`ops/straight_through.py`): the kernel's words,
                                              a straight-through gradient
    graph' = with_values(graph, values)       the graph whose parameter words are the values
                                              brought into their formats as quantize does

so `engine.run(with_values(graph, values), inputs)` gives the very words `forward` gave: what
was trained is what is deployed, by construction (the tests hold it word for word). Formats
and exponents stay the cascade's; an op without a gradient (argmax, the interval tests) ends
the differentiable part, and a graph's loss reads the tensors before it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from toolchain.fixedpoint.graph import IntegerGraph
from toolchain.fixedpoint.ops import REGISTRY, straight_through


def trained_params(graph: IntegerGraph) -> dict[str, tuple]:
    """param name -> (op, role) for every parameter some op trains."""
    found = {}
    for op in graph.ops:
        for role in REGISTRY[op.kind].trained:
            found[op.params[role]] = (op, role)
    return found


def trainable_values(graph: IntegerGraph) -> dict[str, torch.Tensor]:
    """The trained parameters' real values (word * 2^-exp), float64 leaves that require grad."""
    return {name: torch.as_tensor(graph.params[name].words * 2.0 ** -graph.params[name].format.exp,
                                  dtype=torch.float64).requires_grad_()
            for name in trained_params(graph)}


def forward(graph: IntegerGraph, inputs: dict, values: dict[str, torch.Tensor],
            until: set[str] | None = None) -> dict[str, torch.Tensor]:
    """Every tensor's words (float64, with gradients to `values` and the inputs) op after op,
    up to the ops without a gradient, or only as far as the tensors named in `until` need."""
    words = {name: torch.as_tensor(np.asarray(w) if not torch.is_tensor(w) else w).to(torch.float64)
             for name, w in inputs.items()}
    needed = None if until is None else _needed(graph, until)
    for op in graph.ops:
        spec = REGISTRY[op.kind]
        if spec.surrogate is None or (needed is not None and op.output not in needed):
            continue
        params = {role: values[op.params[role]] for role in spec.trained if op.params[role] in values}
        words[op.output] = straight_through.forward(spec, graph, op, [words[n] for n in op.inputs], params)
    return words


def with_values(graph: IntegerGraph, values: dict[str, torch.Tensor]) -> IntegerGraph:
    """The graph with each trained parameter's words its value brought into its format (as
    `Fixed.quantize` brings it) and the params derived from them made again."""
    params = dict(graph.params)
    for name, value in values.items():
        held = params[name]
        params[name] = replace(held, words=held.format.quantize(value.detach().cpu().numpy())[0])
    trained = replace(graph, params=params)
    for op in graph.ops:
        if REGISTRY[op.kind].trained:
            trained = REGISTRY[op.kind].refresh(trained, op)
    return trained


def _needed(graph: IntegerGraph, until: set[str]) -> set[str]:
    """The tensors the named ones are computed from (and themselves)."""
    producer = {op.output: op for op in graph.ops}
    needed, todo = set(), list(until)
    while todo:
        name = todo.pop()
        if name in needed:
            continue
        needed.add(name)
        if name in producer:
            todo.extend(producer[name].inputs)
    return needed
