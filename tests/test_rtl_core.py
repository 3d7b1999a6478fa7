"""The generated Verilog core, simulated with Icarus Verilog, answers exactly what the bit-true
engine answers, in exactly the schedule's number of clocks.

What this proves: `verilog_core.write` turns any integer graph built like
`mlp_core.build_graph` into RTL whose every class equals `engine.run`'s, for the paper's
16-32-4 core in both ROM layouts and for small cores whose formats exercise each rule someone
could get wrong (a saturating accumulator clamped after every step rather than at the end, an
unsigned one clamped at 0 mid-sum, wrapping ones, every rounding of the address shifter and of
the bias alignment, left and right shifts, ties in the max circuit); that the test bench
measures `mlp_core.cycles(inputs, hidden)["total"]` clocks from the edge that takes word 0 to
the edge where out_valid is 1 (52 for the paper), plus one per clock the bus stalls; that it
counts and names a wrong expected class; and that `rtl_simulation` reports missing tools and
a core that does not compile as one-line errors. Each case also checks, on the engine's own
words, that the rule it is there for changes some result, so a core that ignored it would fail.
And the vectors the export stage writes (samples plus coverage vectors) fail each of a dozen
plausible hand edits of the generated Verilog (ties, signedness, ROM lanes and addresses, biases,
the address shift, rounding and saturation, the offset).
"""

import shutil

import numpy as np
import pytest
from conftest import core_graph, paper_core, random_core

from toolchain.errors import RunFailure, UserError
from toolchain.export import coverage_vectors, hardware_files, memory_files, test_vectors, verilog_core
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.format import ROUNDINGS, Fixed, shift_round
from toolchain.fixedpoint.graph import IntegerGraph, Param, Tensor
from toolchain.hw import mlp_core, rtl_simulation
from toolchain.models.mlp import build

ARCH = {"kind": "mlp", "inputs": 16, "hidden": 32, "outputs": 4, "levels": 32, "activation": "tansig"}
icarus = pytest.mark.skipif(not rtl_simulation.available(),
                            reason="Icarus Verilog (iverilog and vvp) is not on PATH: apt-get install iverilog")


# -- graphs ------------------------------------------------------------------------------------

def designed_core(seed, inputs, hidden, outputs, codes_bits, rom1, bias1, acc1, address, rom3, rom2, bias2, acc2):
    """A core of the given formats (accumulators as (bits, signed, rounding, overflow), their
    exponent derived; the address as a full Fixed) with uniformly random words."""
    rng = np.random.default_rng(seed)
    words = lambda fmt, shape: Param(fmt, rng.integers(fmt.min_int, fmt.max_int + 1, shape).astype(np.int64))
    x = Fixed(codes_bits, codes_bits - 1, rounding="floor")
    acc1_fmt = Fixed(acc1[0], x.exp + rom1.exp, *acc1[1:])
    acc2_fmt = Fixed(acc2[0], rom3.exp + rom2.exp, *acc2[1:])
    return core_graph(codes_bits, x, words(rom1, (inputs, hidden)), words(bias1, (hidden,)), acc1_fmt, address,
                      words(rom3, (1 << address.bits,)), words(rom2, (hidden, outputs)), words(bias2, (outputs,)),
                      acc2_fmt, outputs)


# Each case: the graph, the layout, and what on the engine's words shows its rules matter.
CASES = {
    # acc1 9 bits saturating (sums of 6 products up to 8 * 32 pass 255): clamped after every step;
    # bias1 at exp 5 -> acc1 exp 7: a left shift by 2; address shifted right by 1 with half_even
    # (every odd sum is a tie); acc2 8 bits wrapping; bias2 right by 3 with floor
    "saturating-half-even-wrap": (lambda: designed_core(
        11, 6, 7, 3, 4, rom1=Fixed(6, 4), bias1=Fixed(5, 5), acc1=(9, True, "half_even", "saturate"),
        address=Fixed(5, 6, True, "half_even", "saturate"), rom3=Fixed(6, 5), rom2=Fixed(5, 3),
        bias2=Fixed(10, 11), acc2=(8, True, "floor", "wrap")), "flat"),
    # unsigned acc1 saturating (clamped at 0 whenever a step goes negative); the address has more
    # fraction bits than acc1: an exact left shift by 2, wrapped to 6 unsigned bits; unsigned acc2
    # wrapping; bias2 right by 2 toward zero
    "unsigned-left-shift": (lambda: designed_core(
        12, 5, 6, 4, 5, rom1=Fixed(7, 6), bias1=Fixed(8, 9), acc1=(11, False, "floor", "saturate"),
        address=Fixed(6, 12, False, "floor", "wrap"), rom3=Fixed(7, 6), rom2=Fixed(6, 5),
        bias2=Fixed(9, 13), acc2=(10, False, "toward_zero", "wrap")), "blocked"),
    # acc1 wrapping; the address shifted right by 3 toward zero; acc2 7 bits saturating, so
    # several outputs sit at its maximum and the max circuit must give the tie to the lowest;
    # bias2 right by 2 with half_up
    "toward-zero-ties": (lambda: designed_core(
        13, 7, 9, 5, 3, rom1=Fixed(8, 7), bias1=Fixed(9, 8), acc1=(10, True, "half_up", "wrap"),
        address=Fixed(4, 6, True, "toward_zero", "saturate"), rom3=Fixed(5, 4), rom2=Fixed(6, 5),
        bias2=Fixed(8, 11), acc2=(7, True, "half_up", "saturate")), "flat"),
    # tests/test_mlp_core.py's random cores
    "random-3": (lambda: random_core(np.random.default_rng(3)), "blocked"),
    "random-7": (lambda: random_core(np.random.default_rng(7)), "flat"),
}


def sizes(graph):
    inputs, hidden = graph.params["rom1"].words.shape
    return inputs, hidden


def export(graph, folder, layout, codes, name="core"):
    """The ROM files, the test vectors and the Verilog of `graph`; the engine's classes."""
    expected = engine.run(graph, {"codes": codes}).words("class")
    hardware_files.write(graph, folder, name, layout, ["mem"], {})
    test_vectors.write(folder, codes, expected, graph.tensors["class"].format.bits)
    files = verilog_core.write(graph, folder, name, layout)
    return expected, files


def run(folder, samples, work, **options):
    return rtl_simulation.simulate(folder, folder / "vectors_in.mem", folder / "vectors_out.mem", samples, work,
                                   **options)


def final_clamp_differs(graph, codes, layer):
    """Whether clamping the sum only at the end would change some word of a saturating layer."""
    result = engine.run(graph, {"codes": codes})
    op = next(op for op in graph.ops if op.output == layer)
    x = result.words(op.inputs[0])
    weight, bias, fmt = graph.param(op, "weight"), graph.param(op, "bias"), graph.tensors[layer].format
    exact = fmt.requantize(bias.words, bias.format.exp)[0] + x @ weight.words
    return bool((np.clip(exact, fmt.min_int, fmt.max_int) != result.words(layer)).any())


def address_rounding_matters(graph, codes):
    """Whether each other rounding would change some ROM3 address (only with a right shift)."""
    acc1, address = graph.tensors["acc1"].format, graph.tensors["address"].format
    words = engine.run(graph, {"codes": codes}).words("acc1")
    shift = acc1.exp - address.exp
    own = address.fit(shift_round(words, shift, address.rounding))[0]
    return all((address.fit(shift_round(words, shift, other))[0] != own).any()
               for other in ROUNDINGS if other != address.rounding)


# -- the paper's core --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    model = build(ARCH, "nguyen_widrow", 0)
    hw, q = paper_core()
    graph = mlp_core.build_graph(model, np.random.default_rng(0).integers(0, 32, (500, 16)), hw, q,
                                 ["a", "b", "c", "d"])
    codes = np.random.default_rng(1).integers(0, 32, (256, 16))
    folders = {}
    for layout in ("flat", "blocked"):
        folder = tmp_path_factory.mktemp(f"paper-{layout}")
        expected, files = export(graph, folder, layout, codes)
        folders[layout] = folder
    return graph, codes, expected, files, folders


@icarus
@pytest.mark.parametrize("layout", ["flat", "blocked"])
@pytest.mark.slow
def test_paper_core_answers_the_engines_classes_in_52_clocks(paper, layout, tmp_path):
    graph, codes, expected, files, folders = paper
    assert set(files) == {"core_core.v", "core_tb.v"}
    assert len(set(expected.tolist())) == 4                # every class occurs: the answers are not all alike
    result = run(folders[layout], len(codes), tmp_path)
    assert result.warnings == []                           # iverilog -Wall has nothing to say
    assert result.mismatches == 0 and result.messages == []
    assert result.cycles == result.cycles_min == 52 == graph.meta["cycles"]["total"]
    assert result.answers.tolist() == expected.tolist()
    # the answers file is a toolchain memory image verify can read
    answers = memory_files.read(tmp_path / rtl_simulation.ANSWERS, "mem", 2, len(codes))
    assert answers == expected.tolist()


def test_paper_core_text_takes_every_word_length_from_the_graph(paper):
    graph, *_ = paper
    text = verilog_core.render_core(graph, "core", "blocked")
    assert "localparam COUNT_BITS = 6;" in text                           # ceil(log2(52))
    assert "localparam TOTAL = 52;" in text
    assert "ROM1_BITS = 12, ROM1_SIGNED = 1, ROM1_WIDTH = 384, ROM1_DEPTH = 16;" in text
    assert "ROM3_BITS = 8, ROM3_SIGNED = 1, ROM3_DEPTH = 256;" in text
    acc1, address = graph.tensors["acc1"].format, graph.tensors["address"].format
    assert f"localparam ADDRESS_SHIFT = {acc1.exp - address.exp};" in text
    assert f"ACC1_BITS = {acc1.bits}, ACC1_SIGNED = 1, ACC1_ROUNDING = 1, ACC1_OVERFLOW = 0;" in text
    flat = verilog_core.render_core(graph, "core", "flat")
    assert "ROM1_WIDTH = 12, ROM1_DEPTH = 512;" in flat and "w <= rom1[row1 * HIDDEN + j];" in flat
    # same graph, same bytes; the ROM file names are the graph's parameter names
    assert text == verilog_core.render_core(graph, "core", "blocked")
    for pname in graph.params:
        assert f'"{pname}.mem"' in text
    # an override reaches the RTL: a wrapping acc1 with floor rounding
    wrapping = Tensor(acc1.with_(rounding="floor", overflow="wrap"), graph.tensors["acc1"].shape)
    tensors = {**graph.tensors, "acc1": wrapping}
    changed = verilog_core.render_core(IntegerGraph(graph.inputs, graph.outputs, tensors, graph.params, graph.ops,
                                                    graph.meta), "core", "blocked")
    assert f"ACC1_BITS = {acc1.bits}, ACC1_SIGNED = 1, ACC1_ROUNDING = 0, ACC1_OVERFLOW = 1;" in changed


@icarus
@pytest.mark.slow
def test_a_wrong_expected_class_is_exactly_one_named_mismatch(paper, tmp_path):
    graph, codes, expected, _, folders = paper
    wrong = expected.copy()
    wrong[7] = (wrong[7] + 1) % 4
    vectors = tmp_path / "vectors"
    vectors.mkdir()
    test_vectors.write(vectors, codes, wrong, 2)
    result = rtl_simulation.simulate(folders["blocked"], vectors / "vectors_in.mem", vectors / "vectors_out.mem",
                                     len(codes), tmp_path / "work")
    assert result.mismatches == 1
    assert result.messages == [f"MISMATCH sample=7 expected={wrong[7]} got={expected[7]}"]
    assert "RESULT samples=256 mismatches=1 cycles=52" in result.log
    assert result.answers.tolist() == expected.tolist()   # the core's answers are still the engine's


# -- small cores with every rule ----------------------------------------------------------------

@icarus
@pytest.mark.parametrize("case", sorted(CASES))
def test_small_cores_answer_the_engines_classes(case, tmp_path):
    make, layout = CASES[case]
    graph = make()
    inputs, hidden = sizes(graph)
    codes = np.random.default_rng(5).integers(0, 1 << graph.tensors["codes"].format.bits, (300, inputs))
    result_engine = engine.run(graph, {"codes": codes})
    saturated = result_engine.saturated
    # the rules each case is there for change some result, so a core that ignored one would fail
    if case == "saturating-half-even-wrap":
        assert final_clamp_differs(graph, codes, "acc1")
        assert address_rounding_matters(graph, codes)
        assert saturated["acc2"] > 0 and graph.tensors["acc2"].format.overflow == "wrap"
    elif case == "unsigned-left-shift":
        assert final_clamp_differs(graph, codes, "acc1")                 # clamped at 0 mid-sum
        assert saturated["address"] > 0                                   # the left-shifted address wraps
        assert saturated["acc2"] > 0
    elif case == "toward-zero-ties":
        assert address_rounding_matters(graph, codes)
        acc2 = result_engine.words("acc2")
        tied = (acc2 == acc2.max(axis=1, keepdims=True)).sum(axis=1) > 1
        assert tied.sum() >= 10                                           # ties go to the lowest index
    expected, _ = export(graph, tmp_path / "export", layout, codes)
    result = run(tmp_path / "export", len(codes), tmp_path / "work")
    assert result.warnings == []
    assert result.mismatches == 0, result.messages[:5]
    assert result.answers.tolist() == expected.tolist()
    assert result.cycles == result.cycles_min == mlp_core.cycles(inputs, hidden)["total"] == inputs + hidden + 4


@icarus
def test_a_stalled_bus_adds_its_clocks_and_changes_no_answer(tmp_path):
    """in_valid low for 3 clocks after word 0 (data and control x meanwhile), 2 idle clocks between
    samples: every class still right, each latency the schedule's plus the 3 clocks."""
    graph = CASES["saturating-half-even-wrap"][0]()
    inputs, hidden = sizes(graph)
    codes = np.random.default_rng(6).integers(0, 16, (60, inputs))
    expected, _ = export(graph, tmp_path / "export", "blocked", codes)
    result = run(tmp_path / "export", len(codes), tmp_path / "work", stall=3, idle=2)
    assert result.mismatches == 0
    assert result.answers.tolist() == expected.tolist()
    assert result.cycles == result.cycles_min == mlp_core.cycles(inputs, hidden)["total"] + 3


# -- errors --------------------------------------------------------------------------------------

def test_missing_icarus_is_a_user_error(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert not rtl_simulation.available()
    with pytest.raises(UserError) as info:
        rtl_simulation.simulate(tmp_path, tmp_path / "vectors_in.mem", tmp_path / "vectors_out.mem", 10, tmp_path)
    assert str(info.value) == ("verify.source: rtl needs Icarus Verilog (iverilog and vvp on PATH): "
                               "apt-get install iverilog")


@icarus
def test_a_core_that_does_not_compile_is_a_run_failure_with_the_first_error(paper, tmp_path):
    _, codes, _, _, folders = paper
    folder = tmp_path / "broken"
    shutil.copytree(folders["flat"], folder)
    core = folder / "core_core.v"
    core.write_text(core.read_text().replace("    reg                  busy;", "    reg                  busy"))
    with pytest.raises(RunFailure) as info:
        run(folder, len(codes), tmp_path / "work")
    message = str(info.value)
    assert message.startswith("rtl simulation: iverilog cannot compile core_core.v, core_tb.v: ")
    assert "core_core.v:" in message and "error" in message.lower() and "\n" not in message


@icarus
@pytest.mark.slow
def test_rom_files_of_the_other_layout_and_too_few_vectors_are_user_errors(paper, tmp_path):
    _, codes, _, _, folders = paper
    folder = tmp_path / "mixed"
    shutil.copytree(folders["blocked"], folder)
    shutil.copy(folders["flat"] / "rom1.mem", folder / "rom1.mem")      # 512 x 12 bits for a 16 x 384 ROM
    with pytest.raises(UserError, match=r"rom1.mem.*Too many words.*exported with another layout"):
        run(folder, 20, tmp_path / "work")
    with pytest.raises(UserError, match=r"vectors_in.mem.*Not enough words.*fewer words than the samples"):
        run(folders["blocked"], len(codes) + 1, tmp_path / "work")


def test_a_graph_that_is_not_the_core_is_refused(paper):
    graph, *_ = paper
    wrong = IntegerGraph(graph.inputs, graph.outputs, graph.tensors, graph.params, graph.ops[:2] + graph.ops[3:],
                         graph.meta)
    with pytest.raises(UserError, match="the MLP core needs offset, dense, requantize, lut, dense, argmax"):
        verilog_core.render_core(wrong, "core", "flat")
    other_schedule = IntegerGraph(graph.inputs, graph.outputs, graph.tensors, graph.params, graph.ops,
                                  {**graph.meta, "cycles": {**graph.meta["cycles"], "total": 51}})
    with pytest.raises(UserError, match="meta.cycles"):
        verilog_core.render_core(other_schedule, "core", "flat")


# -- the exported vectors against a mutated core -------------------------------------------------

# Edits a hardware engineer could plausibly make to the generated core (blocked layout): the text
# replaced, its replacement, and how many times the text occurs in the generated file.
RTL_MUTATIONS = {
    "max circuit >= (ties to the last index)": (
        "if (value > best_value) begin", "if (value >= best_value) begin", 1),
    "max circuit compares unsigned": (
        "reg signed [ACC2_BITS:0]  best_value, value;", "reg [ACC2_BITS:0]  best_value, value;", 1),
    "ROM3 read with the address's top bit inverted (offset binary)": (
        "h <= rom3[address];", "h <= rom3[{~address[ADDRESS_BITS-1], address[ADDRESS_BITS-2:0]}];", 1),
    "ROM1 lanes in reversed order": (
        "rom1_row[j*ROM1_BITS +: ROM1_BITS]", "rom1_row[(HIDDEN-1-j)*ROM1_BITS +: ROM1_BITS]", 1),
    "ROM2 lanes in reversed order": (
        "rom2_row[k*ROM2_BITS +: ROM2_BITS]", "rom2_row[(OUTPUTS-1-k)*ROM2_BITS +: ROM2_BITS]", 1),
    "no bias pre-load (the MACs start at 0)": ("acc <= preload;", "acc <= {ACC_BITS{1'b0}};", 1),
    "bias1 pre-loaded without its left shift": ("BIAS1_SHIFT = -1;", "BIAS1_SHIFT = 0;", 1),
    "bias2 pre-loaded without its right shift": ("BIAS2_SHIFT = 1;", "BIAS2_SHIFT = 0;", 1),
    "address shift one less": ("localparam ADDRESS_SHIFT = 10;", "localparam ADDRESS_SHIFT = 9;", 1),
    "address shift one more": ("localparam ADDRESS_SHIFT = 10;", "localparam ADDRESS_SHIFT = 11;", 1),
    "address by floor instead of half_up": ("ADDRESS_ROUNDING = 1,", "ADDRESS_ROUNDING = 0,", 1),
    "address wrapped (low bits) instead of saturated": ("ADDRESS_OVERFLOW = 0;", "ADDRESS_OVERFLOW = 1;", 1),
    "no offset (codes taken as x)": ("centred = code_v - OFFSET;", "centred = code_v;", 1),
}


@icarus
@pytest.mark.slow
def test_the_exported_vectors_catch_a_mutated_verilog_core(paper, tmp_path):
    """The vectors the export stage writes (100 samples, then the coverage vectors) pass the
    generated core and fail each plausible hand edit of it."""
    graph = paper[0]
    rng = np.random.default_rng(21)
    samples = rng.integers(0, 32, (100, 16))
    codes, _ = coverage_vectors.choose(graph, samples, 0, 64)
    assert len(codes) > len(samples)
    folder = tmp_path / "export"
    export(graph, folder, "blocked", codes)
    original = (folder / "core_core.v").read_text()
    result = run(folder, len(codes), tmp_path / "work")
    assert result.mismatches == 0 and result.messages == []
    escaped = []
    for number, (mistake, (old, new, count)) in enumerate(RTL_MUTATIONS.items()):
        assert original.count(old) == count, (mistake, old)
        mutated = original.replace(old, new)
        assert mutated != original
        mutant = tmp_path / f"mutant-{number}"
        shutil.copytree(folder, mutant)
        (mutant / "core_core.v").write_text(mutated)
        result = run(mutant, len(codes), tmp_path / f"work-{number}")
        if result.mismatches == 0:
            escaped.append(mistake)
        if mistake == "max circuit >= (ties to the last index)":
            # the 100 random samples alone hold no tie, so only the added vectors catch this one
            assert run(mutant, len(samples), tmp_path / "work-samples").mismatches == 0
    assert escaped == [], f"the exported vectors pass these mutated cores: {escaped}"
