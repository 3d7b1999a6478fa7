"""The usual mistakes of an MLP core built from the exported files, as pure edits of its integer graph.

`mutants(graph)` lists them: ROM words or lanes in reversed order, biases reversed or
missing, ROM3 read offset-binary or upside down, the bus words of a sample reversed, the
offset missing, the address shift or a bias alignment shift off by one, each other rounding
of the shift and of each bias alignment, wrap for saturate (and back), the tie rule
reversed, ROM words or the max circuit's compare read as unsigned. Each `Mutant` is named,
described in one line, and `mutant.apply(graph)` returns a mutated copy and an input
permutation (or None) that the bit-true engine runs like any graph; the input graph is never
changed. A mutant that no input can tell from the true core (for example wrap instead of
saturate on an accumulator whose partial sums all fit it) carries the proof as `equivalent`;
the proofs are exact integer bounds (`exact.partial_sum_bound`, the reachable address
range, the pre-loads under each rounding), and a core with at most EXHAUSTIVE inputs is
simply run on all of them. The engine's argmax runs the tie-rule mutant (`ties: last`); the
one it does not model, a max circuit that compares unsigned (`compare: unsigned`), has
`classes()` run the engine up to the output sums and apply the mutant's own rule to them.

`coverage_vectors` searches for the vectors that catch them.
"""

from __future__ import annotations

import contextlib
import copy
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from toolchain.fixedpoint import engine, exact
from toolchain.fixedpoint.format import ROUNDINGS, Fixed, shift_round
from toolchain.fixedpoint.graph import IntegerGraph, Op
from toolchain.hw.mlp_core_tensors import OPS as CORE_OPS

EXHAUSTIVE = 4096       # a core with at most this many input vectors is checked on all of them

Edit = Callable[[IntegerGraph], "tuple[IntegerGraph, np.ndarray | None]"]


@dataclass(frozen=True)
class Mutant:
    """A plausible hardware mistake: `edit(graph)` -> (mutated copy, input permutation or None)."""
    name: str
    description: str
    edit: Edit
    equivalent: str | None = None           # why no input can tell it from the true core

    def apply(self, graph: IntegerGraph) -> tuple[IntegerGraph, np.ndarray | None]:
        return self.edit(graph)


# -- the core's structure ----------------------------------------------------------------

@dataclass(frozen=True)
class CoreOps:
    offset: Op
    hidden: Op
    shift: Op
    lut: Op
    output: Op
    argmax: Op


def core_ops(graph: IntegerGraph) -> CoreOps:
    kinds = tuple(op.kind for op in graph.ops)
    if kinds != CORE_OPS or len(graph.inputs) != 1:
        raise ValueError(f"not an MLP core graph: ops {', '.join(kinds)}; expected {', '.join(CORE_OPS)} "
                         "on one input")
    return CoreOps(*graph.ops)


def _op(graph: IntegerGraph, name: str) -> Op:
    return next(op for op in graph.ops if op.name == name)


# -- edits (each on a deep copy) -----------------------------------------------------------

def _on_copy(change: Callable[[IntegerGraph], None]) -> Edit:
    """An edit that applies `change` to a deep copy of the graph (inputs in their order)."""
    def edit(graph):
        g = copy.deepcopy(graph)
        change(g)
        return g, None
    return edit


def _words(param: str, change: Callable[[np.ndarray], np.ndarray]) -> Edit:
    def apply(g):
        g.params[param].words = np.ascontiguousarray(change(g.params[param].words)).astype(np.int64)
    return _on_copy(apply)


def _tensor_format(tensor: str, **changes) -> Edit:
    def apply(g):
        g.tensors[tensor].format = g.tensors[tensor].format.with_(**changes)
    return _on_copy(apply)


def _param_format(param: str, **changes) -> Edit:
    def apply(g):
        g.params[param].format = g.params[param].format.with_(**changes)
    return _on_copy(apply)


def _unsigned_param(param: str, tensor: str | None = None) -> Edit:
    """The words of `param` read as unsigned bit patterns (and `tensor`, which carries them)."""
    def apply(g):
        p = g.params[param]
        p.words, p.format = p.format.to_unsigned(p.words), p.format.with_(signed=False)
        if tensor is not None:
            g.tensors[tensor].format = g.tensors[tensor].format.with_(signed=False)
    return _on_copy(apply)


def _no_offset(x: str, op: str, **x_changes) -> Edit:
    def apply(g):
        _op(g, op).attrs["offset"] = 0
        g.tensors[x].format = g.tensors[x].format.with_(**x_changes)
    return _on_copy(apply)


def _attrs(op: str, **attrs) -> Edit:
    return _on_copy(lambda g: _op(g, op).attrs.update(attrs))


def _permuted(permutation: np.ndarray) -> Edit:
    def edit(graph):
        return copy.deepcopy(graph), permutation.copy()
    return edit


# -- equivalence proofs ------------------------------------------------------------------

def _unchanged(graph: IntegerGraph, mutated: IntegerGraph, permutation) -> bool:
    if permutation is not None and not np.array_equal(permutation, np.arange(len(permutation))):
        return False
    if mutated.describe() != graph.describe():
        return False
    return all(np.array_equal(p.words, mutated.params[n].words) for n, p in graph.params.items())


def _layer_input_bound(graph: IntegerGraph, core: CoreOps, dense: Op) -> int:
    """The largest |input word| of a dense layer: the table's words after the LUT, else its format's."""
    if dense is core.output:
        return int(np.max(np.abs(graph.param(core.lut, "table").words), initial=0))
    return exact.largest_word(graph.tensors[dense.inputs[0]].format)


def _sum_bound(graph: IntegerGraph, core: CoreOps, dense: Op) -> int:
    """`exact.partial_sum_bound` with the layer's real input bound (after the LUT: its table's words)."""
    acc = graph.tensors[dense.output].format
    bias, weight = graph.param(dense, "bias"), graph.param(dense, "weight")
    return exact.partial_sum_bound(_layer_input_bound(graph, core, dense), weight.words,
                                    _preload(bias.words, bias.format, acc))


def _fits(fmt: Fixed, low: int, high: int) -> bool:
    return fmt.min_int <= low and high <= fmt.max_int


def _preload(bias_words, bias: Fixed, acc: Fixed) -> np.ndarray:
    return acc.requantize(bias_words, bias.exp)[0]


# -- the mutant list -----------------------------------------------------------------------

def mutants(graph: IntegerGraph) -> list[Mutant]:
    """Every plausible hardware mistake this module knows, with equivalence proofs for `graph`."""
    core = core_ops(graph)
    t = graph.tensors
    codes_name = graph.inputs[0]
    x_name, acc1_name, address_name = core.offset.output, core.hidden.output, core.shift.output
    h_name, acc2_name = core.lut.output, core.output.output
    w1, b1 = core.hidden.params["weight"], core.hidden.params["bias"]
    w2, b2 = core.output.params["weight"], core.output.params["bias"]
    table = core.lut.params["table"]
    n_inputs = t[codes_name].shape[0]
    address = t[address_name].format
    half = 1 << (address.bits - 1)
    found: list[Mutant] = []

    def add(name, description, edit, reason=None):
        if reason is None:
            mutated, permutation = edit(graph)
            if _unchanged(graph, mutated, permutation):
                reason = "the edit changes no word, format or order of this graph"
        found.append(Mutant(name, description, edit, reason))

    # ROM word order and the order of the fields within a wide word
    for w, rows, cols in ((w1, "inputs", "hidden neurons"), (w2, "hidden neurons", "outputs")):
        add(f"{w}_words_reversed", f"{w.upper()} words in reverse order: word i read where word n-1-i belongs "
            f"(the {rows} reversed)", _words(w, lambda a: a[::-1, :]))
        add(f"{w}_fields_reversed", f"the {cols} within each {w.upper()} word in reverse order: MAC j gets "
            f"the field of MAC n-1-j", _words(w, lambda a: a[:, ::-1]))
    for b in (b1, b2):
        add(f"{b}_reversed", f"{b} words in reverse order: MAC j pre-loaded with the bias of MAC n-1-j",
            _words(b, lambda a: a[::-1]))
        add(f"{b}_missing", f"the MACs start from 0: {b} never pre-loaded", _words(b, np.zeros_like))
    add(f"{table}_offset_binary", f"{table.upper()} read by offset-binary address (word a at entry a + {half}) "
        "instead of the two's complement pattern: the table rolled by half", _words(table, lambda a: np.roll(a, half)))
    add(f"{table}_reversed", f"{table.upper()} words in reverse order", _words(table, lambda a: a[::-1]))
    add("bus_words_reversed", f"the {n_inputs} bus words of a sample taken in reverse order (input n-1 first)",
        _permuted(np.arange(n_inputs)[::-1].copy()))

    # the offset
    offset = core.offset.attrs["offset"]
    add("offset_missing_unsigned", f"no offset: the code read as an unsigned number (x = code, not code - {offset})",
        _no_offset(x_name, core.offset.name, signed=False))
    add("offset_missing_signed", f"no offset: the code's bit pattern read as two's complement without subtracting "
        f"{offset} (x = code, wrapped)", _no_offset(x_name, core.offset.name, signed=True, overflow="wrap"))

    # signed words read as unsigned
    for name, carrier in ((w1, None), (w2, None), (table, h_name)):
        param = graph.params[name]
        reason = (f"every {name} word is >= 0: its pattern reads the same unsigned"
                  if not param.format.signed or param.words.min(initial=0) >= 0 else None)
        add(f"{name}_unsigned", f"{name.upper()} words{f' ({carrier})' if carrier else ''} read as unsigned bit "
            "patterns", _unsigned_param(name, carrier), reason)

    # the requantize into the address
    shift = t[acc1_name].format.exp - address.exp
    add(f"{address_name}_shift_plus1", f"the {acc1_name} -> {address_name} shift one bit too far ({shift + 1} "
        f"instead of {shift})", _tensor_format(address_name, exp=address.exp - 1))
    add(f"{address_name}_shift_minus1", f"the {acc1_name} -> {address_name} shift one bit short ({shift - 1} "
        f"instead of {shift})", _tensor_format(address_name, exp=address.exp + 1))
    for rounding in ROUNDINGS:
        if rounding != address.rounding:
            add(f"{address_name}_rounding_{rounding}", f"the {acc1_name} -> {address_name} shift rounds {rounding} "
                f"instead of {address.rounding}", _tensor_format(address_name, rounding=rounding),
                (f"the {acc1_name} -> {address_name} shift is {shift} <= 0: exact, nothing is rounded"
                 if shift <= 0 else None))
    add(f"{address_name}_{_other(address.overflow)}", f"{address_name} {_other(address.overflow)}s instead of "
        f"{address.overflow}s", _tensor_format(address_name, overflow=_other(address.overflow)),
        _address_equivalence(graph, core))

    # the bias alignment and the accumulators
    for dense in (core.hidden, core.output):
        acc_name = dense.output
        acc = t[acc_name].format
        bias_name = dense.params["bias"]
        bias = graph.params[bias_name]
        align = bias.format.exp - acc.exp
        truth = _preload(bias.words, bias.format, acc)
        for rounding in ROUNDINGS:
            if rounding == acc.rounding:
                continue
            if align <= 0:
                reason = (f"{bias_name} is aligned to {acc_name} by a "
                          f"{'left shift of ' + str(-align) if align else 'shift of 0'}: exact, nothing is rounded")
            elif np.array_equal(_preload(bias.words, bias.format, acc.with_(rounding=rounding)), truth):
                reason = (f"every {bias_name} word aligns ({_shift_text(align)}) to the same pre-load under "
                          f"{rounding} as under {acc.rounding}")
            else:
                reason = None
            add(f"{bias_name}_rounding_{rounding}", f"the {bias_name} alignment ({_shift_text(align)}) rounds "
                f"{rounding} instead of {acc.rounding}", _tensor_format(acc_name, rounding=rounding), reason)
        for step, word in ((1, "far"), (-1, "short")):
            moved = bias.format.with_(exp=bias.format.exp + step)
            reason = (f"every {bias_name} word aligns to the same pre-load with the shift off by {step}"
                      if np.array_equal(_preload(bias.words, moved, acc), truth) else None)
            add(f"{bias_name}_shift_{'plus' if step > 0 else 'minus'}1",
                f"the {bias_name} alignment shifted one bit too {word} ({_shift_text(align + step)} instead of "
                f"{_shift_text(align)})", _param_format(bias_name, exp=bias.format.exp + step), reason)
        bound = _sum_bound(graph, core, dense)
        reason = (f"every partial sum has |value| <= {bound} (max|bias| + max|x| * sum|w|), inside {acc_name}'s "
                  f"{acc.min_int}..{acc.max_int}: nothing ever overflows" if _fits(acc, -bound, bound) else None)
        add(f"{acc_name}_{_other(acc.overflow)}", f"{acc_name} {_other(acc.overflow)}s instead of {acc.overflow}s",
            _tensor_format(acc_name, overflow=_other(acc.overflow)), reason)

    # the max circuit
    ties = core.argmax.attrs.get("ties", "first")
    reversed_ties = "last" if ties == "first" else "first"
    add(f"ties_{reversed_ties}", f"the max circuit gives a tie to the {reversed_ties} of the equal outputs "
        f"(replaces the maximum on >= instead of >)" if reversed_ties == "last" else
        "the max circuit gives a tie to the first of the equal outputs", _attrs(core.argmax.name, ties=reversed_ties))
    add("max_unsigned", f"the max circuit compares the {acc2_name} words as unsigned bit patterns",
        _attrs(core.argmax.name, compare="unsigned"), _max_unsigned_equivalence(graph, core))
    return _exhausted(graph, found)


@contextlib.contextmanager
def one_thread():
    """The search runs the engine on batches of a few thousand vectors, where handing work to a
    second thread costs more than it saves (many times more on a busy machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def every_input(graph: IntegerGraph) -> np.ndarray | None:
    """Every code vector, where there are at most EXHAUSTIVE of them; else None."""
    fmt = graph.tensors[graph.inputs[0]].format
    levels, n = fmt.max_int + 1, graph.tensors[graph.inputs[0]].shape[0]
    if levels ** n > EXHAUSTIVE:
        return None
    return np.indices((levels,) * n).reshape(n, -1).T.astype(np.int64)


def _exhausted(graph: IntegerGraph, found: list[Mutant]) -> list[Mutant]:
    """Where the inputs are few, a mutant no input tells apart is equivalent: all were tried."""
    every = every_input(graph)
    if every is None:
        return found
    with one_thread():
        truth = Runner(graph).run(every)[1]
        return [m if m.equivalent is not None or (Runner(*m.apply(graph)).run(every)[1] != truth).any()
                else Mutant(m.name, m.description, m.edit,
                            f"all {len(every)} input vectors tried: none tells it from the true core")
                for m in found]


def _other(overflow: str) -> str:
    return "wrap" if overflow == "saturate" else "saturate"


def _shift_text(align: int) -> str:
    return f">> {align}" if align > 0 else f"<< {-align}" if align < 0 else "no shift"


def _mac_range(graph: IntegerGraph, core: CoreOps, dense: Op, x_low: int, x_high: int) -> tuple[np.ndarray, np.ndarray]:
    """Per MAC of `dense`, the smallest and largest final sum over every input with words in
    x_low..x_high. A saturating step clamp(s + a) grows with s and with a, so the largest final
    sum is the MAC run (clamps and all) on each product at its largest: exact bounds. A wrapping
    one ends on the true sum modulo 2^bits: exact where the true sums fit, else anywhere."""
    acc = graph.tensors[dense.output].format
    bias, weight = graph.param(dense, "bias"), graph.param(dense, "weight").words
    preload = _preload(bias.words, bias.format, acc)
    low_terms, high_terms = np.minimum(weight * x_low, weight * x_high), np.maximum(weight * x_low, weight * x_high)
    if acc.overflow == "wrap":
        low, high = preload + low_terms.sum(axis=0), preload + high_terms.sum(axis=0)
        if not _fits(acc, int(low.min()), int(high.max())):     # the final sum is exact modulo 2^bits
            return np.full_like(low, acc.min_int), np.full_like(high, acc.max_int)
        return low, high
    low, high = preload.copy(), preload.copy()
    for i in range(weight.shape[0]):                     # the MAC steps, clamped as the hardware does
        low = np.clip(low + low_terms[i], acc.min_int, acc.max_int)
        high = np.clip(high + high_terms[i], acc.min_int, acc.max_int)
    return low, high


def _hidden_range(graph: IntegerGraph, core: CoreOps) -> tuple[np.ndarray, np.ndarray]:
    """Per hidden MAC, the smallest and largest final sum over every input."""
    x = graph.tensors[core.offset.output].format
    codes = graph.tensors[core.offset.inputs[0]].format
    offset = core.offset.attrs["offset"]
    ends = x.fit(np.array([codes.min_int - offset, codes.max_int - offset]))[0]
    return _mac_range(graph, core, core.hidden, int(ends.min()), int(ends.max()))


def address_reach(graph: IntegerGraph, core: CoreOps) -> tuple[int, int]:
    """The lowest and highest address word any input can give (saturation included)."""
    acc1 = graph.tensors[core.hidden.output].format
    address = graph.tensors[core.shift.output].format
    low, high = _hidden_range(graph, core)
    ends = shift_round(np.array([low.min(), high.max()]), acc1.exp - address.exp, address.rounding)
    if address.overflow == "wrap" and not _fits(address, int(ends[0]), int(ends[1])):
        return address.min_int, address.max_int
    return int(max(ends[0], address.min_int)), int(min(ends[1], address.max_int))


def _address_equivalence(graph: IntegerGraph, core: CoreOps) -> str | None:
    acc1 = graph.tensors[core.hidden.output].format
    address = graph.tensors[core.shift.output].format
    low, high = _hidden_range(graph, core)
    shift = acc1.exp - address.exp
    ends = shift_round(np.array([low.min(), high.max()]), shift, address.rounding)
    if _fits(address, int(ends[0]), int(ends[1])):
        return (f"every hidden sum stays in {low.min()}..{high.max()} (its bias plus each product at its "
                f"extreme), which the shift brings to {ends[0]}..{ends[1]}, inside {core.shift.output}'s "
                f"{address.min_int}..{address.max_int}: nothing ever overflows")
    return None


def _max_unsigned_equivalence(graph: IntegerGraph, core: CoreOps) -> str | None:
    """Unsigned patterns compare like the signed words while every output sum has the same sign."""
    acc = graph.tensors[core.output.output].format
    if not acc.signed:
        return f"{core.output.output} is unsigned: its words are their patterns"
    table = graph.param(core.lut, "table").words
    low, high = _mac_range(graph, core, core.output, int(table.min()), int(table.max()))
    if low.min() >= 0:
        return f"every output sum is >= 0 (the smallest possible is {low.min()}): the patterns compare alike"
    if high.max() < 0:
        return f"every output sum is < 0 (the largest possible is {high.max()}): the patterns compare alike"
    return None


# -- running a graph -----------------------------------------------------------------------

class Runner:
    """A graph (true or mutated) run on code vectors: output sums, comparison keys, classes."""

    def __init__(self, graph: IntegerGraph, permutation: np.ndarray | None = None):
        core = core_ops(graph)
        self.graph, self.permutation = graph, permutation
        self.input = graph.inputs[0]
        self.scores, self.classes, self.address = core.argmax.inputs[0], core.argmax.output, core.shift.output
        self.ties = core.argmax.attrs.get("ties", "first")
        self.compare = core.argmax.attrs.get("compare", "signed")
        self.fmt = graph.tensors[self.scores].format
        self.outputs = graph.tensors[self.scores].shape[-1]

    def run(self, codes: np.ndarray, address: bool = False):
        """(keys the max circuit compares, classes[, address words]) for each code vector."""
        codes = np.asarray(codes, np.int64)
        if self.permutation is not None:
            codes = codes[:, self.permutation]
        if not len(codes):
            empty = (np.zeros((0, self.outputs), np.int64), np.zeros(0, np.int64))
            return empty + ((np.zeros((0, 1), np.int64),) if address else ())
        keep = [self.scores, self.classes] + ([self.address] if address else [])
        result = engine.run(self.graph, {self.input: codes}, keep=keep)
        scores = result.words(self.scores)
        keys = self.fmt.to_unsigned(scores) if self.compare == "unsigned" else scores
        if self.compare == "signed":
            classes = result.words(self.classes)                 # the engine's own max circuit, either tie rule
        else:
            classes = argmax_keys(keys, self.ties)
        return (keys, classes) + ((result.words(self.address),) if address else ())


def argmax_keys(keys: np.ndarray, ties: str) -> np.ndarray:
    if ties == "first":
        return np.argmax(keys, axis=1)
    return keys.shape[1] - 1 - np.argmax(keys[:, ::-1], axis=1)


def classes(graph: IntegerGraph, codes: np.ndarray, permutation: np.ndarray | None = None) -> np.ndarray:
    """The class of each code vector as `graph` (a true or mutated core) answers it."""
    return Runner(graph, permutation).run(codes)[1]


def caught(graph: IntegerGraph, mutant: Mutant, codes: np.ndarray) -> np.ndarray:
    """Per code vector: does the mutant answer a different class than the true core?"""
    mutated, permutation = mutant.apply(graph)
    return classes(mutated, codes, permutation) != classes(graph, codes)
