"""What every integer op provides: the `OpSpec` each op module ends with, and its example form.

An op kind is one module of `fixedpoint/ops/` ending in `SPEC = OpSpec(...)`:

    kind       the name graphs use ("conv2d")
    check      (graph, op) -> the first problem or None: its attributes, params, the output
               tensor's shape and the format rules (`IntegerGraph.check` calls it once the
               generic checks, tensors exist and are written before read, have passed)
    kernel     (graph, op, args, fmt) -> (words, saturation events): the engine's fast exact
               kernel on torch tensors of words (`fixedpoint/engine.py`)
    reference  (graph, op, args) -> (words, events): the slow literal reference, written from
               the module's docstring alone in Python ints on nested lists (samples first);
               tests compare the kernel with it word for word and event for event
    describe   (graph, op) -> the op's entry of the manifest's `arithmetic` section, every rule
               resolved to integers (`export/contract.py` adds name, op, input, output)
    constants  (prefix, described) -> (name, value, comment) rows of the C header and the
               VHDL package, read from `describe`'s entry
    cost       (graph, op, tiles) -> the op's compute in seed 001's accelerator (`Cost`), or
               None for an op the accelerator folds into the layer before it
               (`hw/accelerator_cost.py` adds the memory traffic)
    output_shape  (op, input shapes, params by role) -> the output's per-sample shape (the CNN's
               ops: a graph builder sizes a tensor by it; `check` compares with it)
    surrogate  (graph, op, args, params) -> the op on float64 words, no rounding or saturation,
               differentiable: the straight-through gradient of its trainable form
               (`straight_through.forward`, whose words are the kernel's)
    hls        the file beside the module holding the op's C++ form in the detector's HLS
               accelerator (`conv2d.cpp`), put together by `export/hls_source.py`
    layer      the accelerator layer the op starts (conv, pool, upsample, route), or None for
               an activation the layer before it (or a route after it) runs
    example    (rng) -> a random one-op graph in its disk form (`one_op_graph`) with input
               words: the registry's test runs kernel and reference on it

The modules never import the graph (the graph looks them up): they read the graph, op and
tensor records they are given and build new ones with `dataclasses.replace`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from toolchain.fixedpoint.format import OVERFLOWS, ROUNDINGS, Fixed


@dataclass(frozen=True)
class Cost:
    """An accelerator layer's compute: multiplications (and as a direct conv would have them),
    weight words and the bits of each, clocks on a Tcout x Tcin array; `form` names the circuit."""
    form: str = ""
    multiplications: int = 0
    direct_multiplications: int = 0
    weight_words: int = 0
    word_bits: int = 0
    compute_cycles: int = 0
    computes: bool = False                  # False: a pool, upsample or route (memory traffic only)


@dataclass(frozen=True)
class OpSpec:
    kind: str
    check: Callable
    kernel: Callable
    reference: Callable
    describe: Callable
    constants: Callable
    example: Callable
    cost: Callable = field(default=lambda graph, op, tiles: None)
    # (op, input shapes, params by role) -> the per-sample output shape, for ops with a shape rule
    output_shape: Callable | None = None
    # (graph, op, args, params by role) -> the op on float64 words without rounding or saturation,
    # differentiable: the gradient of its trainable form (`straight_through`); None: not trainable
    surrogate: Callable | None = None
    # the param roles training moves (weights, biases; a LUT's ROM is a function, not trained) and
    # (graph, op) -> the graph with the params derived from them made again (a Winograd U')
    trained: tuple = ()
    refresh: Callable = field(default=lambda graph, op: graph)
    # an elementwise op that writes a layer's map in its stored format (the accelerator's output stage)
    activation: bool = False
    # its C++ form in the detector's HLS accelerator: a file beside the module (`export/hls_source.py`)
    hls: str | None = None
    # the accelerator layer the op starts (conv, pool, upsample, route); None: an activation folded
    # into the layer before it, or a route's alignment
    layer: str | None = None


def identifier(text: str) -> str:
    """An upper-case C and VHDL identifier for a tensor, parameter or op name."""
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_").upper()


def traffic_only(graph, op, tiles) -> Cost:
    """The cost of a pool, upsample or route: it moves feature maps, it computes nothing."""
    return Cost()


def roles(graph, op) -> dict:
    """role (weight, bias, ...) -> Param of an op."""
    return {role: graph.params[name] for role, name in op.params.items()}


def one_op_graph(kind: str, inputs: dict, output: tuple, params: dict | None = None,
                 attrs: dict | None = None, param_roles: dict | None = None) -> tuple[dict, dict]:
    """A graph of one op in `IntegerGraph.describe()` form and its parameter words: inputs
    {name: (Fixed, shape)}, output (Fixed, shape) written to "y", params {role: (Fixed, words)}
    stored under the role's name."""
    params = params or {}
    tensors = {name: {"format": str(fmt), "shape": list(shape)} for name, (fmt, shape) in inputs.items()}
    tensors["y"] = {"format": str(output[0]), "shape": list(output[1])}
    description = {
        "version": 1, "inputs": list(inputs), "outputs": ["y"], "tensors": tensors,
        "params": {role: {"format": str(fmt), "shape": list(np.shape(words))} for role, (fmt, words) in params.items()},
        "ops": [{"name": kind, "op": kind, "inputs": list(inputs), "output": "y",
                 "params": param_roles or {role: role for role in params}, "attrs": attrs or {}}],
        "meta": {}}
    return description, {role: np.asarray(words, np.int64) for role, (fmt, words) in params.items()}


def random_format(rng, low_bits: int = 3, high_bits: int = 12, signed: bool | None = None,
                  exp: tuple = (-2, 10)) -> Fixed:
    """A format of random word length, exponent, signedness, rounding and overflow."""
    return Fixed(int(rng.integers(low_bits, high_bits + 1)), int(rng.integers(exp[0], exp[1] + 1)),
                 bool(rng.integers(2)) if signed is None else signed,
                 ROUNDINGS[int(rng.integers(len(ROUNDINGS)))], OVERFLOWS[int(rng.integers(len(OVERFLOWS)))])


def random_words(rng, fmt: Fixed, shape: tuple) -> np.ndarray:
    return rng.integers(fmt.min_int, fmt.max_int + 1, size=shape, dtype=np.int64)
