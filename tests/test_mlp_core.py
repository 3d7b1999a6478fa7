"""The MLP core's integer graph and the bit-true engine, against hand-computed words and a
slow reference written literally from seed 000's description of the hardware."""

import numpy as np
import pytest
import torch
from conftest import core_graph, paper_core, random_core

from toolchain.errors import UserError
from toolchain.fixedpoint import engine, exact
from toolchain.fixedpoint.ops.literal import fit as ref_fit, shift as ref_shift
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Param
from toolchain.hw import mlp_core
from toolchain.models.mlp import build


def hand_network(rom2, bias2):
    """The 2-input, 2-hidden network of the hand-computed tests, with the output layer given."""
    p = lambda fmt, words: Param(fmt, np.asarray(words, np.int64))
    return core_graph(
        codes_bits=2, x=Fixed(2, 1),
        rom1=p(Fixed(4, 2), [[3, -2], [1, 5]]), bias1=p(Fixed(6, 3), [4, -3]), acc1=Fixed(8, 3),
        address=Fixed(3, 1), rom3=p(Fixed(4, 3), [0, 3, 5, 7, -8, -7, -5, -3]),
        rom2=p(Fixed(4, 2), rom2), bias2=p(Fixed(6, 5), bias2), acc2=Fixed(10, 5), outputs=len(bias2))


def test_hand_computed_two_two_two_network():
    graph = hand_network([[2, -1], [-3, 4]], [5, -6])
    result = engine.run(graph, {"codes": np.array([[3, 0], [1, 2], [0, 3]])})
    # codes (3, 0) -> x (1, -2); acc1 = (4 + 3 - 2, -3 - 2 - 10) = (5, -15)
    # address = half-up shift by 3 - 1 = 2: ((5 + 2) >> 2, (-15 + 2) >> 2) = (1, -4)
    # h = rom3[1], rom3[-4 & 7 = 4] = (3, -8); acc2 = (5 + 6 + 24, -6 - 3 - 32) = (35, -41) -> class 0
    # codes (1, 2) -> x (-1, 0); acc1 = (1, -1); address (0, 0); h (0, 0); acc2 = (5, -6) -> class 0
    # codes (0, 3) -> x (-2, 1); acc1 = (4 - 6 + 1, -3 + 4 + 5) = (-1, 6); address (0, 2); h (0, 5)
    #   acc2 = (5 - 15, -6 + 20) = (-10, 14) -> class 1
    assert result.words("x").tolist() == [[1, -2], [-1, 0], [-2, 1]]
    assert result.words("acc1").tolist() == [[5, -15], [1, -1], [-1, 6]]
    assert result.words("address").tolist() == [[1, -4], [0, 0], [0, 2]]
    assert result.words("h").tolist() == [[3, -8], [0, 0], [0, 5]]
    assert result.words("acc2").tolist() == [[35, -41], [5, -6], [-10, 14]]
    assert result.words("class").tolist() == [0, 0, 1]
    assert sum(result.saturated.values()) == 0


# -- the literal reference -------------------------------------------------------------------

def reference_core(graph: IntegerGraph, codes: list[int]) -> tuple[dict, dict]:
    """The hardware, step by step: serial MACs pre-loaded with the bias, ROM look-ups, the max
    circuit. Returns every tensor's words and its saturation events."""
    t, prm = graph.tensors, graph.params
    events = dict.fromkeys(("x", "acc1", "address", "h", "acc2", "class"), 0)
    x = []
    for c in codes:
        word, over = ref_fit(c - (1 << (t["codes"].format.bits - 1)), t["x"].format)
        events["x"] += over
        x.append(word)

    def layer(name, inputs, rom, bias, acc_fmt):
        """A saturating MAC counts a clamp at any step; a wrapping one counts a final sum
        that differs from the true sum (a wrap that comes back is harmless)."""
        n_in, n_out = rom.words.shape
        accs, hit, exact = [], [False] * n_out, []
        for j in range(n_out):                           # the MACs of a layer work in parallel
            preload, over = ref_fit(ref_shift(int(bias.words[j]), bias.format.exp - acc_fmt.exp, acc_fmt.rounding), acc_fmt)
            events[name] += over
            accs.append(preload)
            exact.append(preload)
        for i, value in enumerate(inputs):               # ... on one input per clock
            for j in range(n_out):
                accs[j], over = ref_fit(accs[j] + value * int(rom.words[i, j]), acc_fmt)
                exact[j] += value * int(rom.words[i, j])
                hit[j] |= over
        if acc_fmt.overflow == "wrap":
            hit = [ref_fit(e, acc_fmt)[1] for e in exact]
        events[name] += sum(hit)
        return accs

    acc1 = layer("acc1", x, prm["rom1"], prm["bias1"], t["acc1"].format)
    address = []
    for value in acc1:
        word, over = ref_fit(ref_shift(value, t["acc1"].format.exp - t["address"].format.exp,
                                       t["address"].format.rounding), t["address"].format)
        events["address"] += over
        address.append(word)
    h = [int(prm["rom3"].words[a % (1 << t["address"].format.bits)]) for a in address]
    acc2 = layer("acc2", h, prm["rom2"], prm["bias2"], t["acc2"].format)
    best = 0
    for k in range(1, len(acc2)):                        # the max circuit keeps the first maximum
        if acc2[k] > acc2[best]:
            best = k
    return {"x": x, "acc1": acc1, "address": address, "h": h, "acc2": acc2, "class": best}, events


@pytest.mark.parametrize("seed", range(40))
def test_engine_equals_the_literal_reference_on_random_formats(seed):
    check_against_reference(seed)


@pytest.mark.parametrize("seed", range(0, 40, 4))
def test_engine_in_int64_equals_the_literal_reference(seed, monkeypatch):
    # The path for sums beyond 2^53, forced here on every op.
    monkeypatch.setattr(exact, "exact_dtype", lambda bound: torch.int64)
    check_against_reference(seed)


def check_against_reference(seed):
    rng = np.random.default_rng(seed)
    graph = random_core(rng)
    inputs = graph.tensors["codes"].shape[0]
    codes = rng.integers(0, 1 << graph.tensors["codes"].format.bits, (60, inputs))
    result = engine.run(graph, {"codes": codes}, chunk=17)          # several chunks
    total_events = dict.fromkeys(result.saturated, 0)
    for n, row in enumerate(codes.tolist()):
        expected, events = reference_core(graph, row)
        for name, count in events.items():
            total_events[name] += count
        for name, words in expected.items():
            assert result.words(name)[n].tolist() == words, (seed, n, name)
    assert result.saturated == total_events


def test_ties_go_to_the_lowest_class_index():
    graph = random_core(np.random.default_rng(3))
    graph.params["rom2"].words[:] = 0
    graph.params["bias2"].words[:] = 0                  # every output sum is 0: a tie
    result = engine.run(graph, {"codes": np.zeros((4, graph.tensors["codes"].shape[0]), np.int64)})
    assert result.words("class").tolist() == [0, 0, 0, 0]


def test_a_tie_between_later_classes_goes_to_the_first_of_them():
    """acc2 = (-6, 5, 5): the max circuit keeps class 1, not class 0 nor the last of the tie."""
    graph = hand_network(np.zeros((2, 3)), [-6, 5, 5])
    result = engine.run(graph, {"codes": np.array([[3, 0], [1, 2]])})
    # rom2 is all zero, and bias2 has acc2's exponent: acc2 is bias2 itself for every input
    assert result.words("acc2").tolist() == [[-6, 5, 5], [-6, 5, 5]]
    assert result.words("class").tolist() == [1, 1]


def test_schedule_of_the_paper():
    assert mlp_core.cycles(16, 32) == {"layer1": 17, "rom3": 1, "layer2": 33, "max": 1, "total": 52}


def test_build_graph_has_the_papers_roms_and_follows_the_float_network():
    torch.manual_seed(0)
    model = build({"kind": "mlp", "inputs": 16, "hidden": 32, "outputs": 4, "levels": 32, "activation": "tansig"},
                  "nguyen_widrow", 0)
    codes = np.random.default_rng(0).integers(0, 32, (3000, 16))
    hw, q = paper_core()
    graph = mlp_core.build_graph(model, codes, hw, q, ["a", "b", "c", "d"])
    shapes = {name: (p.words.shape, p.format.bits) for name, p in graph.params.items()}
    assert shapes == {"rom1": ((16, 32), 12), "bias1": ((32,), 16), "rom3": ((256,), 8),
                      "rom2": ((32, 4), 8), "bias2": ((4,), 16)}
    assert graph.meta["cycles"]["total"] == 52
    # ROM3 holds tanh at each address value, quantized to the activation format. The address
    # calibrates to fixed<8,5> (step 1/32) and h to fixed<8,7> (tanh * 128, half up, saturated):
    #   pattern 0 -> 0: 0;  1 -> 1/32: tanh 0.031240 * 128 = 3.999 -> 4
    #   100 -> 3.125: 0.996147 * 128 = 127.51 -> 128 -> 127 (saturated);  127 -> 3.96875: 127.91 -> 127
    #   128 -> -128/32 = -4: -0.999329 * 128 = -127.91 -> -128;  200 -> -56/32 = -1.75: -0.941376 * 128
    #   = -120.496 -> floor(-119.996) = -120;  255 -> -1/32: -3.999 -> -4
    assert (str(graph.tensors["address"].format), str(graph.tensors["h"].format)) == ("fixed<8,5>", "fixed<8,7>")
    patterns = [0, 1, 100, 127, 128, 200, 255]
    assert graph.params["rom3"].words[patterns].tolist() == [0, 4, 127, 127, -128, -120, -4]
    result = engine.run(graph, {"codes": codes})
    with torch.no_grad():
        floating = model(torch.from_numpy(codes)).argmax(1).numpy()
    assert (result.words("class") == floating).mean() > 0.97
    # the graph build_graph wires is the hardware: the literal reference agrees word for word
    for n, row in enumerate(codes[:20].tolist()):
        expected, events = reference_core(graph, row)
        for name, words in expected.items():
            assert result.words(name)[n].tolist() == words, (n, name)
    # per-tensor overrides reach the formats
    hw, q = paper_core(acc1={"overflow": "wrap", "rounding": None, "exp": None},
                              rom1={"exp": 11, "rounding": "floor", "overflow": None})
    graph = mlp_core.build_graph(model, codes, hw, q, ["a", "b", "c", "d"])
    assert graph.tensors["acc1"].format.overflow == "wrap"
    assert graph.params["rom1"].format == Fixed(12, 11, rounding="floor")


@pytest.mark.parametrize("tensors, message", [
    ({"rom3": {"exp": 3}}, "'rom3' has no format of its own"),
    ({"codes": {"rounding": "floor"}}, "'codes' has no format of its own"),
    ({"acc2": {"exp": 9, "rounding": None, "overflow": None}}, "quantize.tensors.acc2.exp: an accumulator's exponent"),
])
def test_overrides_the_core_cannot_apply_are_user_errors(tensors, message):
    model = build({"kind": "mlp", "inputs": 4, "hidden": 3, "outputs": 2, "levels": 32, "activation": "tansig"},
                  "nguyen_widrow", 0)
    hw, q = paper_core(**tensors)
    with pytest.raises(UserError, match=message):
        mlp_core.build_graph(model, np.zeros((4, 4), np.int64), hw, q, ["a", "b"])
