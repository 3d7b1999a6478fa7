"""Test vectors for the MLP core's HDL test bench, chosen so that they catch real mistakes.

The first N test-split samples make a weak test bench: they are a few shapes, nothing
saturates, no two outputs tie, so a core built from a plausible misreading of the hardware
contract (a ROM read upside down, the wrong rounding, wrap instead of saturate, the tie
rule reversed) answers them all correctly. This module says which misreadings those are and
chooses vectors that tell each of them from the true core.

`mutants(graph)` lists the mistakes. Each `Mutant` is a named, one-line-described, pure edit
of the integer graph: `mutant.apply(graph)` returns a mutated copy and an input permutation
(or None) that the bit-true engine runs like any graph; the input graph is never changed. A
mutant that no input can tell from the true core (for example wrap instead of saturate on
an accumulator whose largest partial sum fits it) carries the proof as `equivalent`; the
proofs are exact integer bounds (partial sums, the reachable address range, the pre-loads
under each rounding), and a core with at most EXHAUSTIVE inputs is simply run on all of them.
Two mutants change the max circuit in ways the engine's argmax does not model (attrs
`ties: last` and `compare: unsigned`): `classes()` runs the engine up to the output sums and
applies the mutant's own rule to them.

`choose(graph, samples, rng_seed, budget)` returns the vectors to export (the given samples
first, then at most `budget` added vectors) and the coverage report for the export's
metrics.json (`report` computes the same for any vectors). The added vectors come from a
search for what random inputs rarely give:
  - a random population (every input, for a core with few);
  - for each hidden neuron, the two vectors that drive its sum highest and lowest (each code
    at an end, chosen by the sign of its weight), so every neuron's address saturates at both
    ends where it can;
  - local search on single codes (a tabu walk along the decision boundary, then a polish over
    two-code neighbours) that drives the top-two margin of the output sums to 0 (exact ties,
    which the tie rule needs) and 1..NEAR_TIE LSB (which +-1 LSB mistakes such as a bias
    rounding need);
  - the same search aimed at each mutant still uncaught, on its own objective: the margin by
    which the mutant still answers the true class, driven to <= 0;
  - one vector per class the samples lack.
A greedy set cover over all candidates picks the vectors that catch what the samples miss;
then come the ties, near-ties, class vectors and saturating vectors, up to the budget.
Everything is deterministic for a seed. On the paper's 16-32-4 core it takes well under a
second; it runs the engine on one torch thread (restored afterwards), since on batches of a
few thousand vectors a second thread costs more than it saves.

A vector catches a mutant when the mutant's class differs from the true core's class on it.
"""

from __future__ import annotations

import contextlib
import copy
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from toolchain.fixedpoint import engine
from toolchain.fixedpoint.format import ROUNDINGS, Fixed, shift_round
from toolchain.fixedpoint.graph import IntegerGraph, Op

CORE_OPS = ("offset", "dense", "requantize", "lut", "dense", "argmax")
NEAR_TIE = 2            # a near-tie: the two largest output sums differ by 1..NEAR_TIE LSB
EXHAUSTIVE = 4096       # a core with at most this many input vectors is checked on all of them
TIES_WANTED = 4         # exact ties and near-ties added (each), when the search finds them
POPULATION = 2048       # random code vectors of the search
SEARCH_STARTS = 8       # parallel local searches per goal
SEARCH_STEPS = 40       # coordinate steps per local search
TABU = 3                # a local search leaves an input it just changed alone for this many steps
SEARCH_ROUNDS = 4       # rounds of local searches (fresh starts) before a goal is given up
POLISH = 40000          # two-code neighbours tried around the best vectors of a local search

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
class _Core:
    offset: Op
    hidden: Op
    shift: Op
    lut: Op
    output: Op
    argmax: Op


def _core(graph: IntegerGraph) -> _Core:
    kinds = tuple(op.kind for op in graph.ops)
    if kinds != CORE_OPS or len(graph.inputs) != 1:
        raise ValueError(f"not an MLP core graph: ops {', '.join(kinds)}; expected {', '.join(CORE_OPS)} "
                         "on one input")
    return _Core(*graph.ops)


def _op(graph: IntegerGraph, name: str) -> Op:
    return next(op for op in graph.ops if op.name == name)


# -- edits (each on a deep copy) -----------------------------------------------------------

def _words(param: str, change: Callable[[np.ndarray], np.ndarray]) -> Edit:
    def edit(graph):
        g = copy.deepcopy(graph)
        g.params[param].words = np.ascontiguousarray(change(g.params[param].words)).astype(np.int64)
        return g, None
    return edit


def _tensor_format(tensor: str, **changes) -> Edit:
    def edit(graph):
        g = copy.deepcopy(graph)
        g.tensors[tensor].format = g.tensors[tensor].format.with_(**changes)
        return g, None
    return edit


def _param_format(param: str, **changes) -> Edit:
    def edit(graph):
        g = copy.deepcopy(graph)
        g.params[param].format = g.params[param].format.with_(**changes)
        return g, None
    return edit


def _unsigned_param(param: str, tensor: str | None = None) -> Edit:
    """The words of `param` read as unsigned bit patterns (and `tensor`, which carries them)."""
    def edit(graph):
        g = copy.deepcopy(graph)
        p = g.params[param]
        p.words, p.format = p.format.to_unsigned(p.words), p.format.with_(signed=False)
        if tensor is not None:
            g.tensors[tensor].format = g.tensors[tensor].format.with_(signed=False)
        return g, None
    return edit


def _no_offset(x: str, op: str, **x_changes) -> Edit:
    def edit(graph):
        g = copy.deepcopy(graph)
        _op(g, op).attrs["offset"] = 0
        g.tensors[x].format = g.tensors[x].format.with_(**x_changes)
        return g, None
    return edit


def _attrs(op: str, **attrs) -> Edit:
    def edit(graph):
        g = copy.deepcopy(graph)
        _op(g, op).attrs.update(attrs)
        return g, None
    return edit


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


def _layer_input_bound(graph: IntegerGraph, core: _Core, dense: Op) -> int:
    """The largest |input word| of a dense layer: the table's words after the LUT, else its format's."""
    if dense is core.output:
        return int(np.max(np.abs(graph.param(core.lut, "table").words), initial=0))
    return engine.largest_word(graph.tensors[dense.inputs[0]].format)


def _sum_bound(graph: IntegerGraph, core: _Core, dense: Op) -> int:
    """`engine.partial_sum_bound` with the layer's real input bound (after the LUT: its table's words)."""
    acc = graph.tensors[dense.output].format
    bias, weight = graph.param(dense, "bias"), graph.param(dense, "weight")
    return engine.partial_sum_bound(_layer_input_bound(graph, core, dense), weight.words,
                                    _preload(bias.words, bias.format, acc))


def _fits(fmt: Fixed, low: int, high: int) -> bool:
    return fmt.min_int <= low and high <= fmt.max_int


def _preload(bias_words, bias: Fixed, acc: Fixed) -> np.ndarray:
    return acc.requantize(bias_words, bias.exp)[0]


# -- the mutant list -----------------------------------------------------------------------

def mutants(graph: IntegerGraph) -> list[Mutant]:
    """Every plausible hardware mistake this module knows, with equivalence proofs for `graph`."""
    core = _core(graph)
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
        f"the max circuit gives a tie to the first of the equal outputs", _attrs(core.argmax.name, ties=reversed_ties))
    add("max_unsigned", f"the max circuit compares the {acc2_name} words as unsigned bit patterns",
        _attrs(core.argmax.name, compare="unsigned"), _max_unsigned_equivalence(graph, core))
    return _exhausted(graph, found)


def _every_input(graph: IntegerGraph) -> np.ndarray | None:
    """Every code vector, where there are at most EXHAUSTIVE of them; else None."""
    fmt = graph.tensors[graph.inputs[0]].format
    levels, n = fmt.max_int + 1, graph.tensors[graph.inputs[0]].shape[0]
    if levels ** n > EXHAUSTIVE:
        return None
    return np.indices((levels,) * n).reshape(n, -1).T.astype(np.int64)


def _exhausted(graph: IntegerGraph, found: list[Mutant]) -> list[Mutant]:
    """Where the inputs are few, a mutant no input tells apart is equivalent: all were tried."""
    every = _every_input(graph)
    if every is None:
        return found
    with _one_thread():
        truth = _Runner(graph).run(every)[1]
        return [m if m.equivalent is not None or (_Runner(*m.apply(graph)).run(every)[1] != truth).any()
                else Mutant(m.name, m.description, m.edit,
                            f"all {len(every)} input vectors tried: none tells it from the true core")
                for m in found]


def _other(overflow: str) -> str:
    return "wrap" if overflow == "saturate" else "saturate"


def _shift_text(align: int) -> str:
    return f">> {align}" if align > 0 else f"<< {-align}" if align < 0 else "no shift"


def _mac_range(graph: IntegerGraph, core: _Core, dense: Op, x_low: int, x_high: int) -> tuple[np.ndarray, np.ndarray]:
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


def _hidden_range(graph: IntegerGraph, core: _Core) -> tuple[np.ndarray, np.ndarray]:
    """Per hidden MAC, the smallest and largest final sum over every input."""
    x = graph.tensors[core.offset.output].format
    codes = graph.tensors[core.offset.inputs[0]].format
    offset = core.offset.attrs["offset"]
    ends = x.fit(np.array([codes.min_int - offset, codes.max_int - offset]))[0]
    return _mac_range(graph, core, core.hidden, int(ends.min()), int(ends.max()))


def _address_reach(graph: IntegerGraph, core: _Core) -> tuple[int, int]:
    """The lowest and highest address word any input can give (saturation included)."""
    acc1 = graph.tensors[core.hidden.output].format
    address = graph.tensors[core.shift.output].format
    low, high = _hidden_range(graph, core)
    ends = shift_round(np.array([low.min(), high.max()]), acc1.exp - address.exp, address.rounding)
    if address.overflow == "wrap" and not _fits(address, int(ends[0]), int(ends[1])):
        return address.min_int, address.max_int
    return int(max(ends[0], address.min_int)), int(min(ends[1], address.max_int))


def _address_equivalence(graph: IntegerGraph, core: _Core) -> str | None:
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


def _max_unsigned_equivalence(graph: IntegerGraph, core: _Core) -> str | None:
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

class _Runner:
    """A graph (true or mutated) run on code vectors: output sums, comparison keys, classes."""

    def __init__(self, graph: IntegerGraph, permutation: np.ndarray | None = None):
        core = _core(graph)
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
        if self.ties == "first" and self.compare == "signed":
            classes = result.words(self.classes)                 # the engine's own max circuit
        else:
            classes = _argmax(keys, self.ties)
        return (keys, classes) + ((result.words(self.address),) if address else ())


def _argmax(keys: np.ndarray, ties: str) -> np.ndarray:
    if ties == "first":
        return np.argmax(keys, axis=1)
    return keys.shape[1] - 1 - np.argmax(keys[:, ::-1], axis=1)


def _margin_for(keys: np.ndarray, target: np.ndarray, ties: str) -> np.ndarray:
    """Per vector, min over the other classes j of keys[target] - keys[j], plus 1 where a tie
    with j would go to target: >= 1 where the max circuit answers `target`, <= 0 where not."""
    n, outputs = keys.shape
    rows = np.arange(n)
    index = np.arange(outputs)[None, :]
    target_wins_tie = (index > target[:, None]) if ties == "first" else (index < target[:, None])
    lead = keys[rows, target][:, None] - keys + target_wins_tie.astype(np.int64)
    lead[rows, target] = np.iinfo(np.int64).max
    return lead.min(axis=1)


def _top_two_margin(keys: np.ndarray) -> np.ndarray:
    """The largest output sum minus the second largest: 0 is an exact tie."""
    ordered = np.sort(keys, axis=1)
    return ordered[:, -1] - ordered[:, -2]


def classes(graph: IntegerGraph, codes: np.ndarray, permutation: np.ndarray | None = None) -> np.ndarray:
    """The class of each code vector as `graph` (a true or mutated core) answers it."""
    return _Runner(graph, permutation).run(codes)[1]


def caught(graph: IntegerGraph, mutant: Mutant, codes: np.ndarray) -> np.ndarray:
    """Per code vector: does the mutant answer a different class than the true core?"""
    mutated, permutation = mutant.apply(graph)
    return classes(mutated, codes, permutation) != classes(graph, codes)


# -- the search ----------------------------------------------------------------------------

def _neighbours(current: np.ndarray, levels: int) -> np.ndarray:
    """(B, n) -> (B, n * (levels - 1), n): every vector that differs from one in a single code."""
    count, n = current.shape
    which = np.repeat(np.arange(n), levels - 1)
    change = np.tile(np.arange(1, levels), n)
    out = np.repeat(current[:, None, :], len(which), axis=1)
    rows = np.arange(len(which))
    out[:, rows, which] = (current[:, which] + change[None, :]) % levels
    return out


def _pair_neighbours(vector: np.ndarray, levels: int, rng: np.random.Generator, count: int) -> np.ndarray:
    """`count` distinct vectors (at most all of them) that differ from `vector` in exactly two codes."""
    n = len(vector)
    first, second = np.triu_indices(n, 1)
    per_pair = (levels - 1) ** 2
    total = len(first) * per_pair
    pick = np.sort(rng.choice(total, size=min(count, total), replace=False))
    pair, change = np.divmod(pick, per_pair)
    out = np.repeat(vector[None, :], len(pick), axis=0)
    rows = np.arange(len(pick))
    out[rows, first[pair]] = (vector[first[pair]] + 1 + change // (levels - 1)) % levels
    out[rows, second[pair]] = (vector[second[pair]] + 1 + change % (levels - 1)) % levels
    return out


def _search(objective, starts: np.ndarray, rng: np.random.Generator, levels: int, goal: int, collect: int,
            wanted: int, steps: int = SEARCH_STEPS, polish: int = POLISH) -> tuple[np.ndarray, np.ndarray]:
    """Local search on single codes for vectors with objective <= `goal` (an integer objective).

    Each start walks: every step evaluates all its single-code neighbours and moves to the best
    one (random tie-break) whose input was not changed in the last TABU steps, uphill too, so
    it walks along a decision boundary instead of sticking in the first dip. Where the output
    sums move by hundreds of LSB per code step, no single step lands on the exact value, so the
    walk ends with a polish: `polish` random two-code neighbours of the best vectors seen, a
    neighbourhood large enough to hold exact hits. Returns every vector seen with objective <=
    `collect` and its value; stops early once `wanted` of them reach `goal`."""
    current = starts.copy()
    count, n = current.shape
    value = objective(current)
    best, best_value = current.copy(), value.copy()
    seen, values = [current[value <= collect]], [value[value <= collect]]
    hits = int((value <= goal).sum())
    changed = np.full((count, n), -TABU - 1)
    rows = np.arange(count)
    which = np.repeat(np.arange(n), levels - 1)            # the input each neighbour changes
    for step in range(steps):
        if hits >= wanted:
            break
        near = _neighbours(current, levels)
        f = objective(near.reshape(-1, n)).reshape(count, -1)
        keep = f <= collect
        if keep.any():
            seen.append(near[keep][:256])
            values.append(f[keep][:256])
            hits += int((f[keep][:256] <= goal).sum())
        allowed = (step - changed[:, which]) > TABU
        choice = np.argmin(np.where(allowed, f + rng.random(f.shape) * 0.5, np.inf), axis=1)
        changed[rows, which[choice]] = step
        current = near[rows, choice]
        value = f[rows, choice]
        better = value < best_value
        best[better], best_value[better] = current[better], value[better]
    for row in np.argsort(best_value, kind="stable")[:2]:
        if hits >= wanted or polish <= 0:
            break
        near = _pair_neighbours(best[row], levels, rng, polish)
        f = objective(near)
        keep = f <= collect
        seen.append(near[keep][:256])
        values.append(f[keep][:256])
        hits += int((f[keep][:256] <= goal).sum())
    return np.concatenate(seen), np.concatenate(values)


def _hunt(objective, pool: np.ndarray, rng: np.random.Generator, levels: int, goal: int, collect: int,
          wanted: int) -> tuple[np.ndarray, np.ndarray]:
    """Local searches from the pool's best vectors, then from the next best, ... (SEARCH_ROUNDS
    rounds) until `wanted` distinct vectors reach `goal`; what `_search` returns, all rounds."""
    order = np.argsort(objective(pool), kind="stable")
    seen, values = [], []
    for round_ in range(SEARCH_ROUNDS):
        starts = pool[order[round_ * SEARCH_STARTS:(round_ + 1) * SEARCH_STARTS]]
        if not len(starts):
            break
        found, value = _search(objective, starts, rng, levels, goal, collect, wanted)
        seen.append(found)
        values.append(value)
        rows, first = np.unique(np.concatenate(seen), axis=0, return_index=True)
        if int((np.concatenate(values)[first] <= goal).sum()) >= wanted:
            break
    if not seen:
        return np.zeros((0, pool.shape[1]), np.int64), np.zeros(0, np.int64)
    return np.concatenate(seen), np.concatenate(values)


def _unique_rows(rows: np.ndarray) -> np.ndarray:
    """Rows in first-seen order, duplicates dropped."""
    if not len(rows):
        return rows
    _, first = np.unique(rows, axis=0, return_index=True)
    return rows[np.sort(first)]


def _extremes(graph: IntegerGraph, core: _Core, levels: int) -> np.ndarray:
    """For each hidden neuron, the codes that drive its sum highest and lowest (by the weights' signs)."""
    weights = graph.param(core.hidden, "weight").words             # (inputs, hidden)
    high = np.where(weights.T >= 0, levels - 1, 0)                 # x grows with the code
    low = levels - 1 - high
    return np.stack([high, low], axis=1).reshape(-1, weights.shape[0]).astype(np.int64)


def _greedy_cover(matrix: np.ndarray) -> list[int]:
    """Columns (vectors) of a greedy set cover of the rows (mutants) any column covers."""
    open_rows = matrix.any(axis=1)
    picks = []
    while open_rows.any():
        gains = matrix[open_rows].sum(axis=0)
        best = int(np.argmax(gains))                # the lowest index of the best: deterministic
        picks.append(best)
        open_rows &= ~matrix[:, best]
    return picks


def _first_catch(matrix: np.ndarray) -> list[int | None]:
    return [int(np.argmax(row)) if row.any() else None for row in matrix]


@contextlib.contextmanager
def _one_thread():
    """The search runs the engine on batches of a few thousand vectors, where handing work to a
    second thread costs more than it saves (many times more on a busy machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def choose(graph: IntegerGraph, samples: np.ndarray, rng_seed: int, budget: int) -> tuple[np.ndarray, dict]:
    """The code vectors to export (the samples first, then at most `budget` added ones) and the
    coverage report (see the module text)."""
    with _one_thread():
        return _choose(graph, samples, rng_seed, budget)


def _choose(graph: IntegerGraph, samples: np.ndarray, rng_seed: int, budget: int) -> tuple[np.ndarray, dict]:
    core = _core(graph)
    codes_fmt = graph.tensors[graph.inputs[0]].format
    n_inputs = graph.tensors[graph.inputs[0]].shape[0]
    levels = codes_fmt.max_int + 1
    samples = np.asarray(samples, np.int64).reshape(-1, n_inputs)
    if samples.size and (samples.min() < 0 or samples.max() >= levels):
        raise ValueError(f"sample codes must lie in 0..{levels - 1}")
    if budget < 0:
        raise ValueError("budget must be >= 0")
    rng = np.random.default_rng(rng_seed)
    truth = _Runner(graph)
    every = mutants(graph)
    live = [m for m in every if m.equivalent is None]
    runners = [_Runner(*m.apply(graph)) for m in live]

    def catches(codes: np.ndarray) -> np.ndarray:
        """(mutants, vectors) bool."""
        true_classes = truth.run(codes)[1]
        return np.array([r.run(codes)[1] != true_classes for r in runners]).reshape(len(runners), len(codes))

    sample_catch = catches(samples)
    missed = ~sample_catch.any(axis=1)

    # candidates: a random population and the address extremes
    every_input = _every_input(graph)
    random = every_input if every_input is not None and len(every_input) <= POPULATION else \
        rng.integers(0, levels, (POPULATION, n_inputs))
    pool = np.concatenate([random, _extremes(graph, core, levels)])
    _, pool_classes, pool_address = truth.run(pool, address=True)
    candidates = [pool]
    pool_catch = catches(pool)

    def true_margin(codes):
        return _top_two_margin(truth.run(codes)[0])

    # ties and near-ties of the true core
    found, found_margin = _hunt(true_margin, pool, rng, levels, goal=0, collect=NEAR_TIE, wanted=TIES_WANTED)
    ties = _unique_rows(found[found_margin == 0])[:TIES_WANTED]
    near = _unique_rows(found[(found_margin > 0) & (found_margin <= NEAR_TIE)])
    near = near[np.argsort(true_margin(near), kind="stable")][:TIES_WANTED]
    extra = _unique_rows(np.concatenate([ties, near]))

    # a search aimed at each mutant that neither the samples nor the candidates catch yet
    caught_so_far = sample_catch.any(axis=1) | pool_catch.any(axis=1)
    for index in np.flatnonzero(~caught_so_far):
        runner = runners[index]
        if (runner.run(extra)[1] != truth.run(extra)[1]).any():
            continue

        def lead(codes, runner=runner):
            return _margin_for(runner.run(codes)[0], truth.run(codes)[1], runner.ties)   # <= 0: caught

        hit, _ = _hunt(lead, pool, rng, levels, goal=0, collect=0, wanted=1)
        extra = _unique_rows(np.concatenate([extra, hit[:2]]))

    # one vector per class the samples lack
    present = set(truth.run(samples)[1].tolist())
    representatives = []
    for k in range(truth.outputs):
        if k in present:
            continue
        if (pool_classes == k).any():
            representatives.append(pool[np.flatnonzero(pool_classes == k)[:1]])
            continue

        def behind(codes, k=k):
            return 1 - _margin_for(truth.run(codes)[0], np.full(len(codes), k), truth.ties)   # <= 0: class k wins

        hit, _ = _hunt(behind, pool, rng, levels, goal=0, collect=0, wanted=1)
        representatives.append(hit[:1])
    candidates += [extra, *representatives]

    # the greedy cover of what the samples miss, then the ties, classes and address extremes
    every_candidate = _unique_rows(np.concatenate(candidates))
    candidate_catch = catches(every_candidate)
    picks = _greedy_cover(candidate_catch & missed[:, None])
    address_fmt = graph.tensors[core.shift.output].format
    extremes = pool[len(random):]
    extreme_address = pool_address[len(random):]
    saturating = extremes[((extreme_address == address_fmt.min_int) | (extreme_address == address_fmt.max_int)).any(1)]
    ordered = [every_candidate[picks], ties, near, *representatives, saturating]
    added, seen = [], {tuple(row) for row in samples.tolist()}
    for block in ordered:
        for row in np.asarray(block, np.int64).reshape(-1, n_inputs).tolist():
            if len(added) < budget and tuple(row) not in seen:
                seen.add(tuple(row))
                added.append(row)
    vectors = np.concatenate([samples, np.asarray(added, np.int64).reshape(-1, n_inputs)])
    return vectors, _report(graph, vectors, len(samples), every)


def report(graph: IntegerGraph, vectors: np.ndarray, samples: int = 0, every: list[Mutant] | None = None) -> dict:
    """The coverage report of a set of code vectors (JSON-ready); `samples`: how many of them
    come first from the test split."""
    with _one_thread():
        return _report(graph, vectors, samples, every)


def _report(graph: IntegerGraph, vectors: np.ndarray, samples: int, every: list[Mutant] | None) -> dict:
    core = _core(graph)
    every = mutants(graph) if every is None else every
    truth = _Runner(graph)
    keys, true_classes, address = truth.run(vectors, address=True)
    address_fmt = graph.tensors[core.shift.output].format
    margin = _top_two_margin(keys) if len(vectors) else np.zeros(0, np.int64)
    names = list(graph.meta.get("classes", [])) or [str(k) for k in range(truth.outputs)]
    live = [m for m in every if m.equivalent is None]
    matrix = np.array([_Runner(*m.apply(graph)).run(vectors)[1] != true_classes for m in live],
                      bool).reshape(len(live), len(vectors))
    first = dict(zip((m.name for m in live), _first_catch(matrix)))
    cover = _greedy_cover(matrix)
    return {
        "vectors": int(len(vectors)), "samples": int(samples), "added": int(len(vectors) - samples),
        "classes": {names[k]: int((true_classes == k).sum()) for k in range(truth.outputs)},
        "address_min": int((address == address_fmt.min_int).any(axis=1).sum()),
        "address_max": int((address == address_fmt.max_int).any(axis=1).sum()),
        "address_reachable": [int(v) for v in _address_reach(graph, core)],
        "smallest_margin": int(margin.min()) if len(margin) else None,
        "exact_ties": int((margin == 0).sum()),
        "near_ties": int(((margin > 0) & (margin <= NEAR_TIE)).sum()), "near_tie_lsb": NEAR_TIE,
        "descriptions": {m.name: m.description for m in every},
        "mutants": {m.name: (f"equivalent: {m.equivalent}" if m.equivalent is not None else first[m.name])
                    for m in every},
        "uncaught": [name for name, index in first.items() if index is None],
        "vectors_needed": len(cover),
        "cover": sorted(cover),
    }
