"""Coverage test vectors for the MLP core's test bench: every plausible hardware mistake
(`hardware_mutants.mutants`) that some input can expose is exposed by the chosen vectors.

On the paper-sized core (16-32-4, the export tests' graph) and on a briefly trained one,
the chosen vectors catch every non-equivalent mutant, hold an exact tie and saturate the
ROM3 address at both ends, while test-split-like samples alone (vectors near one class)
miss mutants. The equivalence proofs are checked on hand-made 2-2-2 graphs against all
16 inputs, and a hand-computed example says which vector separates floor from half-up.
"""

import itertools

import numpy as np
import pytest
import torch
from conftest import paper_core

from toolchain.export import coverage_vectors, hardware_mutants
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.hw import mlp_core
from toolchain.models.mlp import build

ARCH = {"kind": "mlp", "inputs": 16, "hidden": 32, "outputs": 4, "levels": 32, "activation": "tansig"}
REQUIRED = {
    "rom1_words_reversed", "rom1_fields_reversed", "rom2_words_reversed", "rom2_fields_reversed",
    "bias1_reversed", "bias2_reversed", "rom3_offset_binary", "rom3_reversed", "bus_words_reversed",
    "offset_missing_unsigned", "offset_missing_signed", "address_shift_plus1", "address_shift_minus1",
    "address_rounding_floor", "address_rounding_half_even", "address_rounding_toward_zero",
    "bias1_rounding_floor", "bias1_rounding_half_even", "bias1_rounding_toward_zero",
    "bias2_rounding_floor", "bias2_rounding_half_even", "bias2_rounding_toward_zero",
    "bias1_shift_plus1", "bias1_shift_minus1", "bias2_shift_plus1", "bias2_shift_minus1",
    "address_wrap", "acc1_wrap", "acc2_wrap", "ties_last",
}
ALL_HAND_INPUTS = np.array(list(itertools.product(range(4), repeat=2)))


@pytest.fixture(autouse=True)
def single_thread():
    """Small engine batches: a second thread only adds hand-off time (a lot on a busy machine)."""
    with hardware_mutants.one_thread():
        yield


@pytest.fixture(scope="module")
def paper_graph():
    """The export tests' graph: the paper's core on a Nguyen-Widrow initialised 16-32-4 MLP."""
    model = build(ARCH, "nguyen_widrow", 0)
    codes = np.random.default_rng(0).integers(0, 32, (500, 16))
    hw, q = paper_core()
    return mlp_core.build_graph(model, codes, hw, q, ["a", "b", "c", "d"])


@pytest.fixture(scope="module")
def trained_graph():
    """The core of an MLP trained 200 Adam steps on random codes labelled by which quarter of
    the inputs sums highest: larger weights than at initialisation, saturating hidden sums."""
    with hardware_mutants.one_thread():                   # a module fixture: set up before the per-test fixture
        torch.manual_seed(0)
        model = build(ARCH, "nguyen_widrow", 1)
        codes = np.random.default_rng(1).integers(0, 32, (1000, 16))
        labels = torch.from_numpy(codes.reshape(-1, 4, 4).sum(axis=2).argmax(axis=1))
        inputs = torch.from_numpy(codes)
        optimizer = torch.optim.Adam(model.parameters(), lr=0.02)
        for _ in range(200):
            optimizer.zero_grad()
            torch.nn.functional.cross_entropy(model(inputs), labels).backward()
            optimizer.step()
    hw, q = paper_core()
    return mlp_core.build_graph(model, codes, hw, q, ["a", "b", "c", "d"])


def near_one_class(seed=0, count=200):
    """Test-split-like samples: `count` vectors within +-2 codes of one vector."""
    rng = np.random.default_rng(seed)
    centre = rng.integers(0, 32, 16)
    return np.clip(centre + rng.integers(-2, 3, (count, 16)), 0, 31)


def independent_classes(mutated: IntegerGraph, permutation, codes) -> np.ndarray:
    """The mutant's answers, written apart from the module: the engine up to acc2, then the
    max circuit as the mutant's attributes say (last index on ties, unsigned patterns)."""
    if permutation is not None:
        codes = codes[:, permutation]
    acc2 = engine.run(mutated, {"codes": codes}).words("acc2")
    attrs = mutated.ops[-1].attrs
    if attrs.get("compare") == "unsigned":
        acc2 = acc2 & ((1 << mutated.tensors["acc2"].format.bits) - 1)
    if attrs.get("ties") == "last":
        best = acc2.max(axis=1, keepdims=True)
        return np.array([np.flatnonzero(row == top)[-1] for row, top in zip(acc2, best[:, 0])])
    return np.argmax(acc2, axis=1)


def snapshot(graph):
    return graph.describe(), {name: p.words.copy() for name, p in graph.params.items()}


def same_graph(graph, shot):
    description, words = shot
    return graph.describe() == description and all(np.array_equal(graph.params[n].words, w) for n, w in words.items())


# -- the mutants -----------------------------------------------------------------------------

def test_mutants_are_named_described_and_pure(paper_graph):
    before = snapshot(paper_graph)
    found = hardware_mutants.mutants(paper_graph)
    names = [m.name for m in found]
    assert len(names) == len(set(names))
    assert REQUIRED <= set(names)
    for m in found:
        assert m.description and "\n" not in m.description
        mutated, permutation = m.apply(paper_graph)
        assert mutated is not paper_graph and mutated.check() is None
        assert permutation is None or sorted(permutation.tolist()) == list(range(16))
        engine.run(mutated, {"codes": np.zeros((2, 16), np.int64)})        # runs like any graph
    assert same_graph(paper_graph, before)
    # a few edits, word for word
    by_name = {m.name: m for m in found}
    rom1 = paper_graph.params["rom1"].words
    assert np.array_equal(by_name["rom1_words_reversed"].apply(paper_graph)[0].params["rom1"].words, rom1[::-1])
    assert np.array_equal(by_name["rom1_fields_reversed"].apply(paper_graph)[0].params["rom1"].words, rom1[:, ::-1])
    rom3 = paper_graph.params["rom3"].words
    rolled = by_name["rom3_offset_binary"].apply(paper_graph)[0].params["rom3"].words
    assert rolled[0] == rom3[128] and rolled[128] == rom3[0]           # word 0 read at entry 128
    assert by_name["bus_words_reversed"].apply(paper_graph)[1].tolist() == list(range(15, -1, -1))
    shifted = by_name["address_shift_plus1"].apply(paper_graph)[0]
    assert paper_graph.tensors["acc1"].format.exp - shifted.tensors["address"].format.exp == 11   # 10 + 1
    assert by_name["ties_last"].apply(paper_graph)[0].ops[-1].attrs["ties"] == "last"


def test_equivalent_mutants_of_the_paper_core(paper_graph):
    """bias1 (fixed<16,15>) joins acc1 (fixed<24,16>) by a left shift: nothing to round; both
    accumulators' largest partial sums fit 24 bits. Every other mutant can be told apart."""
    found = {m.name: m.equivalent for m in hardware_mutants.mutants(paper_graph) if m.equivalent}
    assert set(found) == {"bias1_rounding_floor", "bias1_rounding_half_even", "bias1_rounding_toward_zero",
                          "acc1_wrap", "acc2_wrap"}
    assert "left shift of 1" in found["bias1_rounding_floor"]
    # the bound, computed here: |bias1 << 1| + 16 * sum |w| (|x| <= 16), largest over the MACs
    bound1 = int(np.max(np.abs(paper_graph.params["bias1"].words * 2)
                        + 16 * np.abs(paper_graph.params["rom1"].words).sum(axis=0)))
    assert f"<= {bound1} " in found["acc1_wrap"] and bound1 < 2 ** 23


# -- the chosen vectors -------------------------------------------------------------------------

@pytest.mark.parametrize("which", ["paper_graph", "trained_graph"])
def test_chosen_vectors_catch_every_mutant(request, which):
    graph = request.getfixturevalue(which)
    samples = near_one_class()
    before = snapshot(graph)
    vectors, report = coverage_vectors.choose(graph, samples, 0, 200)
    assert same_graph(graph, before)
    assert vectors.shape[1] == 16 and np.array_equal(vectors[:200], samples)
    assert vectors.min() >= 0 and vectors.max() <= 31 and len(vectors) <= 400
    assert report["vectors"] == len(vectors) and report["samples"] == 200
    run = engine.run(graph, {"codes": vectors})
    truth = run.words("class")
    wide = np.vstack([vectors, np.random.default_rng(9).integers(0, 32, (4000, 16))])
    wide_truth = engine.run(graph, {"codes": wide}).words("class")
    for m in hardware_mutants.mutants(graph):
        if m.equivalent is not None:
            assert report["mutants"][m.name] == f"equivalent: {m.equivalent}"
            # the proof checked apart from the module: no vector, chosen or random, tells it apart
            assert not (independent_classes(*m.apply(graph), wide) != wide_truth).any(), m.name
            continue
        differs = independent_classes(*m.apply(graph), vectors) != truth
        assert differs.any(), m.name
        assert report["mutants"][m.name] == int(np.argmax(differs)), m.name
    assert report["uncaught"] == []
    assert 1 <= report["vectors_needed"] <= 10
    # an exact tie, near-ties, and the ROM3 address at both ends, counted here from the engine
    acc2 = np.sort(run.words("acc2"), axis=1)
    margins = acc2[:, -1] - acc2[:, -2]
    assert (margins == 0).sum() == report["exact_ties"] >= 1 and report["smallest_margin"] == 0
    assert ((margins > 0) & (margins <= 2)).sum() == report["near_ties"] >= 1
    address = run.words("address")
    assert (address == -128).any(axis=1).sum() == report["address_min"] >= 1
    assert (address == 127).any(axis=1).sum() == report["address_max"] >= 1
    assert report["address_reachable"] == [-128, 127]
    assert report["classes"] == {name: int((truth == k).sum()) for k, name in enumerate("abcd")}
    assert all(count >= 1 for count in report["classes"].values())


@pytest.mark.parametrize("which", ["paper_graph", "trained_graph"])
def test_test_split_like_samples_alone_miss_mutants(request, which):
    graph = request.getfixturevalue(which)
    samples = near_one_class()
    alone = coverage_vectors.report(graph, samples, len(samples))
    assert len(alone["uncaught"]) >= 3, alone["uncaught"]
    assert "ties_last" in alone["uncaught"] and alone["exact_ties"] == 0
    _, report = coverage_vectors.choose(graph, samples, 0, 200)
    assert report["uncaught"] == []


def test_same_seed_same_vectors(paper_graph):
    samples = near_one_class(seed=3)
    first, report = coverage_vectors.choose(paper_graph, samples, 7, 200)
    again, report_again = coverage_vectors.choose(paper_graph, samples, 7, 200)
    assert np.array_equal(first, again) and report == report_again
    other, _ = coverage_vectors.choose(paper_graph, samples, 8, 200)
    assert not np.array_equal(first, other)


def test_budget_caps_the_added_vectors(paper_graph):
    samples = near_one_class()
    vectors, report = coverage_vectors.choose(paper_graph, samples, 0, 0)
    assert np.array_equal(vectors, samples) and report["added"] == 0
    vectors, report = coverage_vectors.choose(paper_graph, samples, 0, 5)
    assert len(vectors) <= 205 and report["added"] == len(vectors) - 200
    with pytest.raises(ValueError, match="0..31"):
        coverage_vectors.choose(paper_graph, samples + 32, 0, 5)


# -- hand-made 2-input, 2-hidden, 2-output graphs (exact integers, all 16 inputs) ---------------

def hand_graph(rom2, bias2, bias2_fmt=Fixed(6, 5), acc2=Fixed(10, 5)) -> IntegerGraph:
    """tests/test_mlp_core.py's hand network: 2-bit codes, x = code - 2 in fixed<2,1>;
    rom1 [[3, -2], [1, 5]] fixed<4,2>, bias1 [4, -3] fixed<6,3>, acc1 fixed<8,3>;
    address fixed<3,1> (a half-up shift by 2); rom3 [0, 3, 5, 7, -8, -7, -5, -3] fixed<4,3>;
    rom2 fixed<4,2>; acc2 exponent 3 + 2 = 5."""
    p = lambda fmt, words: Param(fmt, np.asarray(words, np.int64))
    rom1, bias1 = p(Fixed(4, 2), [[3, -2], [1, 5]]), p(Fixed(6, 3), [4, -3])
    rom3, rom2, bias2 = p(Fixed(4, 3), [0, 3, 5, 7, -8, -7, -5, -3]), p(Fixed(4, 2), rom2), p(bias2_fmt, bias2)
    tensors = {"codes": Tensor(Fixed(2, 0, signed=False), (2,)), "x": Tensor(Fixed(2, 1, rounding="floor"), (2,)),
               "acc1": Tensor(Fixed(8, 3), (2,)), "address": Tensor(Fixed(3, 1), (2,)),
               "h": Tensor(rom3.format, (2,)), "acc2": Tensor(acc2, (2,)),
               "class": Tensor(Fixed(1, 0, signed=False), ())}
    ops = [Op("centre", "offset", ["codes"], "x", attrs={"offset": 2}),
           Op("hidden", "dense", ["x"], "acc1", {"weight": "rom1", "bias": "bias1"}),
           Op("shift", "requantize", ["acc1"], "address"),
           Op("sigmoid", "lut", ["address"], "h", {"table": "rom3"}),
           Op("output", "dense", ["h"], "acc2", {"weight": "rom2", "bias": "bias2"}),
           Op("max", "argmax", ["acc2"], "class", attrs={"ties": "first"})]
    graph = IntegerGraph(["codes"], ["class"], tensors,
                         {"rom1": rom1, "bias1": bias1, "rom3": rom3, "rom2": rom2, "bias2": bias2}, ops)
    assert graph.check() is None
    return graph


def mutant(graph, name):
    return next(m for m in hardware_mutants.mutants(graph) if m.name == name)


def separating(graph, name):
    """The inputs (of all 16) on which the mutant answers another class."""
    m = mutant(graph, name)
    differs = independent_classes(*m.apply(graph), ALL_HAND_INPUTS) != engine.run(
        graph, {"codes": ALL_HAND_INPUTS}).words("class")
    return {tuple(v) for v in ALL_HAND_INPUTS[differs].tolist()}


def test_floor_against_half_up_by_hand():
    """rom2 [[-2, 0], [0, 1]], bias2 [4, 0] (acc2's step: pre-loaded as they are).
    codes (0, 3): x (-2, 1); acc1 = (4 - 6 + 1, -3 + 4 + 5) = (-1, 6)
      half up: ((-1 + 2) >> 2, (6 + 2) >> 2) = (0, 2), h = (0, 5), acc2 = (4, 5): class 1
      floor:   (-1 >> 2, 6 >> 2) = (-1, 1), h = (rom3[7], rom3[1]) = (-3, 3), acc2 = (4 + 6, 3) = (10, 3): class 0
    codes (3, 0): acc1 = (5, -15): both roundings give (1, -4) ((5 + 2) >> 2 = 1 = 5 >> 2; -13 >> 2 = -4 = -15 >> 2)
    codes (1, 3): acc1 (2, 4): half up (1, 1), acc2 (-2, 3): 1; floor (0, 1), acc2 (4, 3): 0
    codes (3, 1): acc1 (6, -10): half up (2, -2), acc2 (-6, -5): 1; floor (1, -3), acc2 (-2, -7): 0
    codes (3, 2): acc1 (7, -5): half up (2, -1), acc2 (-6, -3): 1; floor (1, -2), acc2 (-2, -5): 0
    and the other 11 inputs give the same class both ways."""
    graph = hand_graph([[-2, 0], [0, 1]], [4, 0])
    floor = mutant(graph, "address_rounding_floor")
    assert floor.equivalent is None
    mutated, _ = floor.apply(graph)
    codes = np.array([[0, 3], [3, 0]])
    # (3, 0): address (1, -4), h (3, rom3[4] = -8), acc2 = (4 - 6, -8) = (-2, -8) both ways
    assert engine.run(graph, {"codes": codes}).words("acc2").tolist() == [[4, 5], [-2, -8]]
    assert engine.run(mutated, {"codes": codes[:1]}).words("acc2").tolist() == [[10, 3]]
    assert hardware_mutants.caught(graph, floor, codes).tolist() == [True, False]
    assert separating(graph, "address_rounding_floor") == {(0, 3), (1, 3), (3, 1), (3, 2)}
    # choose() starts from the sample (3, 0), which misses it, and adds a separating vector
    vectors, report = coverage_vectors.choose(graph, np.array([[3, 0]]), 0, 16)
    index = report["mutants"]["address_rounding_floor"]
    assert index >= 1 and tuple(vectors[index]) in {(0, 3), (1, 3), (3, 1), (3, 2)}
    assert report["uncaught"] == []


def test_accumulator_wrap_proof_by_hand():
    """rom2 [[0, 0], [2, 0]], bias2 [12, 0]: acc2[0] = 12 + 2 h1 with h1 in -8..7, so
    |partial sums| <= 12 + 8 * 2 = 28. A 6-bit acc2 (-32..31) holds that: wrap is equivalent.
    A 5-bit one (-16..15) does not: codes (0, 3) give acc1 (-1, 6), address (0, 2), h (0, 5),
    acc2[0] = 12 + 10 = 22, saturated to 15 (class 0) but wrapped to 22 - 32 = -10 (class 1)."""
    wide = hand_graph([[0, 0], [2, 0]], [12, 0], acc2=Fixed(6, 5))
    proof = mutant(wide, "acc2_wrap").equivalent
    assert proof is not None and "<= 28 " in proof
    assert separating(wide, "acc2_wrap") == set()
    narrow = hand_graph([[0, 0], [2, 0]], [12, 0], acc2=Fixed(5, 5))
    assert mutant(narrow, "acc2_wrap").equivalent is None
    assert engine.run(narrow, {"codes": np.array([[0, 3]])}).words("acc2").tolist() == [[15, 0]]
    wrapped, _ = mutant(narrow, "acc2_wrap").apply(narrow)
    assert engine.run(wrapped, {"codes": np.array([[0, 3]])}).words("acc2").tolist() == [[-10, 0]]
    assert (0, 3) in separating(narrow, "acc2_wrap")


def test_bias_rounding_proof_by_hand():
    """bias2 in fixed<6,6> joins acc2 (exponent 5) by >> 1. Words [8, 8] align to (4, 4) under
    any rounding: equivalent. Words [7, 8]: half up (7 + 1) >> 1 = 4, floor 7 >> 1 = 3. With rom2
    [[0, 0], [0, 1]], acc2 = (pre0, pre1 + h1); codes (0, 2): acc1 = (4 - 6 + 0, -3 + 4 + 0) =
    (-2, 1), address (0, 0), h (0, 0): acc2 (4, 4), a tie, class 0; floor: (3, 4), class 1."""
    even = hand_graph([[0, 0], [0, 1]], [8, 8], bias2_fmt=Fixed(6, 6))
    for rounding in ("floor", "half_even", "toward_zero"):
        proof = mutant(even, f"bias2_rounding_{rounding}").equivalent
        assert proof is not None and proof.startswith("every bias2 word aligns")
        assert separating(even, f"bias2_rounding_{rounding}") == set()
    odd = hand_graph([[0, 0], [0, 1]], [7, 8], bias2_fmt=Fixed(6, 6))
    assert mutant(odd, "bias2_rounding_floor").equivalent is None
    assert engine.run(odd, {"codes": np.array([[0, 2]])}).words("acc2").tolist() == [[4, 4]]
    assert (0, 2) in separating(odd, "bias2_rounding_floor")
    # a shift of 0 (bias2 at acc2's exponent) rounds nothing
    assert "shift of 0" in mutant(hand_graph([[0, 0], [0, 1]], [7, 8]), "bias2_rounding_floor").equivalent


def test_address_wrap_proof_by_hand():
    """Hidden sums: acc1[0] = 4 + 3 x0 + x1 in 4 - 6 - 2 .. 4 + 3 + 1 = -4..8, acc1[1] = -3 - 2 x0
    + 5 x1 in -3 - 2 - 10 .. -3 + 4 + 5 = -15..6. The half-up shift by 2 maps -15..8 to -4..2,
    inside the 3-bit address (-4..3): wrap is equivalent. With bias1 [4, 20], acc1[1] is in
    20 - 2 - 10 .. 20 + 4 + 5 = 8..29, and 29 -> (29 + 2) >> 2 = 7, beyond 3: the address
    saturates at 3; its lowest word is acc1[0]'s (-4 + 2) >> 2 = -1."""
    proof = mutant(hand_graph([[0, 0], [0, 1]], [0, 0]), "address_wrap").equivalent
    assert proof is not None and "-15..8" in proof and "-4..2" in proof
    graph = hand_graph([[0, 0], [0, 1]], [0, 0])
    graph.params["bias1"].words = np.array([4, 20])
    assert mutant(graph, "address_wrap").equivalent is None
    assert coverage_vectors.report(graph, ALL_HAND_INPUTS)["address_reachable"] == [-1, 3]


def test_tie_rule_by_hand():
    """rom2 all 0: acc2 is bias2 on every input. bias2 [5, 5] ties everywhere: class 0 by the
    core's rule, class 1 by the reversed one, so the first vector catches it. bias2 [5, -6]
    never ties: no input tells the rules apart (all 16 tried)."""
    tied = hand_graph([[0, 0], [0, 0]], [5, 5])
    vectors, report = coverage_vectors.choose(tied, np.array([[3, 0]]), 0, 4)
    assert report["mutants"]["ties_last"] == 0 and report["exact_ties"] == len(vectors)
    m = mutant(tied, "ties_last")
    assert hardware_mutants.classes(*m.apply(tied)[:1], np.array([[3, 0]])).tolist() == [1]
    apart = mutant(hand_graph([[0, 0], [0, 0]], [5, -6]), "ties_last").equivalent
    assert apart == "all 16 input vectors tried: none tells it from the true core"
