"""The exported files are a complete contract: the datapath rebuilt from them alone equals the engine.

Three readers that never see graph.npz, the recipe or the toolchain's arithmetic code:
- `manifest_core`: Python integers, from manifest.json's `arithmetic` section and the .mem
  ROM images (unpacked here from the manifest's depth, width and layout);
- tests/c/mlp_from_header.c: the C header's constants and arrays, compiled with
  gcc -Wall -Wextra -pedantic -Werror;
- GHDL analyses the VHDL package and a small entity reads its constants back.
Each must match the bit-true engine on every exported vector, and edits of the files in the
usual ways (word order, bus order, a shift, a rounding, wrap for saturate) must be caught.
"""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest
from conftest import paper_core

from toolchain.export import coverage_vectors, formats, hardware_files, test_vectors
from toolchain.fixedpoint import engine
from toolchain.hw import mlp_core
from toolchain.models.mlp import build

ARCH = {"kind": "mlp", "inputs": 16, "hidden": 32, "outputs": 4, "levels": 32, "activation": "tansig"}
C_PROGRAM = __import__("pathlib").Path(__file__).parent / "c" / "mlp_from_header.c"


@pytest.fixture(scope="module")
def graph():
    model = build(ARCH, "nguyen_widrow", 0)
    hw, q = paper_core()
    return mlp_core.build_graph(model, np.random.default_rng(0).integers(0, 32, (500, 16)), hw, q, list("abcd"))


def stress_codes(graph, count=300, seed=3):
    """Random codes, plus per hidden neuron the codes that drive its sum to each extreme."""
    rng = np.random.default_rng(seed)
    w1 = graph.params["rom1"].words
    extremes = [np.where(w1[:, j] > 0, 31, 0) for j in range(w1.shape[1])]
    extremes += [31 - e for e in extremes]
    return np.vstack([rng.integers(0, 32, (count, 16)), np.array(extremes)])


def export(graph, folder, layout="blocked", codes=None):
    """The export stage's files: ROMs, headers and vectors (given codes, or 100 random samples
    followed by the coverage vectors the export chooses)."""
    if codes is None:
        samples = np.random.default_rng(5).integers(0, 32, (100, 16))
        codes, _ = coverage_vectors.choose(graph, samples, 0, 64)
    expected = engine.run(graph, {"codes": codes}).words("class")
    extra = test_vectors.write(folder, codes, expected, graph.tensors["class"].format.bits)
    hardware_files.write(graph, folder, "core", layout, list(formats.SOURCES), {}, extra)
    return codes, expected


# -- the reader that knows only the manifest and the .mem files -----------------------------

def read_mem(path):
    return [int(line, 16) for line in path.read_text().splitlines() if line and not line.startswith("//")]


def signed(pattern, bits, is_signed):
    return pattern - (1 << bits) if is_signed and pattern >= 1 << (bits - 1) else pattern


def rom_words(folder, manifest, name):
    """ROM name -> list of rows (a matrix) or a flat list, as the manifest says the ROM is laid out."""
    rom, fmt = manifest["roms"][name], manifest["arithmetic"]["params"][name]
    bits, lines = fmt["bits"], read_mem(folder / rom["files"]["mem"])
    assert len(lines) == rom["depth"]
    if rom["layout"] == "blocked":
        lanes = rom["width"] // bits
        flat = [(word >> (lane * bits)) & ((1 << bits) - 1) for word in lines for lane in range(lanes)]
    else:
        flat = lines
    flat = [signed(p, bits, fmt["signed"]) for p in flat]
    if len(rom["shape"]) == 2:
        columns = rom["shape"][1]
        return [flat[r * columns:(r + 1) * columns] for r in range(rom["shape"][0])]
    return flat


def shift(value, amount, direction, rounding):
    if direction == "left":
        return value * 2 ** amount
    if direction == "none" or amount == 0:
        return value
    floor, rest, half = value // 2 ** amount, value % 2 ** amount, 2 ** (amount - 1)
    if rounding == "floor":
        return floor
    if rounding == "half_up":
        return floor + (rest >= half)
    if rounding == "half_even":
        return floor + (rest > half or (rest == half and floor % 2 == 1))
    if rounding == "toward_zero":
        return floor + (value < 0 and rest != 0)
    raise AssertionError(rounding)


def fit(value, fmt):
    if fmt["min"] <= value <= fmt["max"]:
        return value
    if fmt["overflow"] == "saturate":
        return min(max(value, fmt["min"]), fmt["max"])
    return signed(value % (1 << fmt["bits"]), fmt["bits"], fmt["signed"])


def manifest_core(folder, codes):
    """Every sample through the datapath that manifest.json describes; its class per sample."""
    manifest = json.loads((folder / "manifest.json").read_text())
    arithmetic = manifest["arithmetic"]
    tensors = arithmetic["tensors"]
    roms = {name: rom_words(folder, manifest, name) for name in manifest["roms"]}
    classes = []
    for sample in codes:
        values = {arithmetic["ops"][0]["input"]: [int(c) for c in sample]}
        for op in arithmetic["ops"]:
            x, out = values[op["input"]], tensors[op["output"]]
            if op["op"] == "offset":
                y = [fit(v - op["offset"], out) for v in x]
            elif op["op"] == "dense":
                a = op["bias_alignment"]
                y = [fit(shift(b, a["shift"], a["direction"], a["rounding"]), out) for b in roms[op["bias"]]]
                for i, value in enumerate(x):                     # input 0 first, every MAC at once
                    y = [fit(acc + value * roms[op["weight"]][i][j], out) for j, acc in enumerate(y)]
            elif op["op"] == "requantize":
                y = [fit(shift(v, op["shift"], op["direction"], op["rounding"]), out) for v in x]
            elif op["op"] == "lut":
                y = [roms[op["table"]][v % op["depth"]] for v in x]
            elif op["op"] == "argmax":
                best = 0
                for k in range(1, len(x)):
                    if x[k] > x[best] or (op["ties"] == "last" and x[k] == x[best]):
                        best = k
                y = best
            values[op["output"]] = y
        classes.append(values[manifest["graph"]["outputs"][0]])
    return np.array(classes)


@pytest.mark.parametrize("layout", ["blocked", "flat"])
def test_the_manifest_alone_rebuilds_the_engine(tmp_path, graph, layout):
    codes, expected = export(graph, tmp_path, layout, stress_codes(graph))
    assert manifest_core(tmp_path, codes).tolist() == expected.tolist()
    assert read_mem(tmp_path / "vectors_out.mem") == expected.tolist()
    assert (np.bincount(expected, minlength=4) > 0).sum() >= 3       # not one class only


def test_the_manifest_states_every_number_of_the_paper_core(tmp_path, graph):
    export(graph, tmp_path)
    arithmetic = json.loads((tmp_path / "manifest.json").read_text())["arithmetic"]
    ops = {op["name"]: op for op in arithmetic["ops"]}
    t = graph.tensors
    # Hand-derived from the graph's formats: the hidden sum at exponent 12 + 4 shifted to the
    # address's, the biases moved to their accumulators' exponents.
    assert (t["acc1"].format.exp, t["address"].format.exp) == (16, 6)
    assert [ops["shift"][k] for k in ("shift", "direction", "rounding", "overflow")] == [
        10, "right", "half_up", "saturate"]
    assert graph.params["bias1"].format.exp == 15 and ops["hidden"]["bias_alignment"]["direction"] == "left"
    assert ops["hidden"]["bias_alignment"]["shift"] == 1
    assert graph.params["bias2"].format.exp == 17 and ops["output"]["bias_alignment"] == {
        "direction": "right", "shift": 1, "rounding": "half_up", "overflow": "saturate",
        "rule": "preload = saturate(round_half_up(bias >> 1))"}
    assert ops["centre"]["offset"] == 16 and "not only its label" in ops["centre"]["rule"]
    assert ops["max"]["ties"] == "first" and ops["sigmoid"]["depth"] == 256
    assert arithmetic["tensors"]["address"] == {"bits": 8, "exp": 6, "signed": True, "rounding": "half_up",
                                                "overflow": "saturate", "min": -128, "max": 127, "step": "2^-6",
                                                "text": "fixed<8,6>", "shape": [32]}
    bus = arithmetic["bus"]["input"]
    assert (bus["width"], bus["code_bits"], bus["words_per_sample"]) == (8, [4, 0], 16)
    assert arithmetic["cycles"]["total"] == 52
    # The largest partial sum, counted here: |preload| + 16 * sum over inputs of |w|.
    w1, b1 = graph.params["rom1"].words, graph.params["bias1"].words * 2
    acc = ops["hidden"]["accumulator"]
    bound = acc["partial_sum_bound"]
    assert bound == int(np.max(np.abs(b1) + 16 * np.abs(w1).sum(0)))
    assert ops["hidden"]["accumulator"]["can_overflow"] is False


EDITS = {
    "ROM1 words in reversed order": ("rom1.mem", lambda lines: lines[:1] + lines[1:][::-1]),
    "ROM2 words in reversed order": ("rom2.mem", lambda lines: lines[:1] + lines[1:][::-1]),
    "bus words of each sample reversed": (
        "vectors_in.mem", lambda lines: lines[:1] + [w for s in range(0, len(lines) - 1, 16)
                                                     for w in lines[1 + s:17 + s][::-1]]),
}
MANIFEST_EDITS = {
    "address shift one less": lambda a: a["ops"][2].update(shift=a["ops"][2]["shift"] - 1),
    "address shift one more": lambda a: a["ops"][2].update(shift=a["ops"][2]["shift"] + 1),
    "floor instead of half_up": lambda a: a["ops"][2].update(rounding="floor"),
    "wrap instead of saturate": lambda a: a["tensors"]["address"].update(overflow="wrap"),
    "no offset": lambda a: a["ops"][0].update(offset=0),
    "bias2 aligned by floor": lambda a: a["ops"][4]["bias_alignment"].update(rounding="floor"),
    "bias2 aligned by half_even": lambda a: a["ops"][4]["bias_alignment"].update(rounding="half_even"),
    "ties to the last index": lambda a: a["ops"][5].update(ties="last"),
}


@pytest.mark.parametrize("mistake", [*EDITS, *MANIFEST_EDITS])
def test_the_vectors_catch_a_mistaken_reading(tmp_path, graph, mistake):
    export(graph, tmp_path)
    if mistake in EDITS:
        name, edit = EDITS[mistake]
        lines = (tmp_path / name).read_text().splitlines()
        (tmp_path / name).write_text("\n".join(edit(lines)) + "\n")
    else:
        manifest = json.loads((tmp_path / "manifest.json").read_text())
        MANIFEST_EDITS[mistake](manifest["arithmetic"])
        (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    sent = np.array(read_mem(tmp_path / "vectors_in.mem")).reshape(-1, 16)
    wrong = (manifest_core(tmp_path, sent) != np.array(read_mem(tmp_path / "vectors_out.mem"))).sum()
    assert wrong > 0, mistake


# -- the C header -----------------------------------------------------------------------------

@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")
def test_a_c_program_runs_the_network_from_the_header_alone(tmp_path, graph):
    codes, expected = export(graph, tmp_path)
    binary = tmp_path / "mlp_from_header"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", f"-I{tmp_path}",
                    '-DCORE_HEADER="core.h"', str(C_PROGRAM), "-o", str(binary)], check=True, capture_output=True)
    text = "\n".join(" ".join(map(str, row)) for row in codes) + "\n"
    lines = subprocess.run([str(binary)], input=text, capture_output=True, text=True, check=True).stdout.split("\n")
    got = np.array([[int(v) for v in line.split()] for line in lines if line])
    run = engine.run(graph, {"codes": codes})
    assert got[:, 0].tolist() == expected.tolist()
    assert got[:, 1:].tolist() == run.words("acc2").tolist()


C_DEFINE = re.compile(r"^#define (\w+) (-?\d+|\(-\d+\))(?:\s.*)?$")
VHDL_CONSTANT = re.compile(r"^\s*constant (\w+) : (?:integer|natural) := (-?\d+);")
INT32 = range(-2 ** 31, 2 ** 31)


def c_defines(text):
    """NAME -> value of every `#define NAME VALUE` of the C header (a negative value in parentheses);
    every other #define is the include guard."""
    found, others = {}, []
    for line in text.splitlines():
        if line.startswith("#define "):
            match = C_DEFINE.match(line)
            if match:
                assert match.group(1) not in found, f"{match.group(1)} defined twice"
                found[match.group(1)] = int(match.group(2).strip("()"))
            else:
                others.append(line)
    assert others == ["#define CORE_H"], others
    return found


def vhdl_constants(text):
    """NAME -> value of every integer (or natural) `constant NAME : integer := VALUE;` of the package."""
    found = {}
    for line in text.splitlines():
        match = VHDL_CONSTANT.match(line)
        if match:
            assert match.group(1) not in found, f"{match.group(1)} declared twice"
            found[match.group(1)] = int(match.group(2))
    return found


def manifest_constants(manifest, roundings, overflows):
    """Every constant the header and the package should state, worked out from manifest.json's
    `arithmetic` section alone (the codes of the roundings and overflows are the header's)."""
    arithmetic = manifest["arithmetic"]
    ident = lambda text: re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_").upper()
    signed_shift = lambda shift: shift["shift"] * (-1 if shift["direction"] == "left" else 1)
    want = {f"ROUNDING_{name.upper()}": roundings[name] for name in arithmetic["roundings"]}
    want.update({f"OVERFLOW_{name.upper()}": overflows[name] for name in arithmetic["overflows"]})
    for name, t in arithmetic["tensors"].items():
        p = ident(name)
        want.update({f"{p}_BITS": t["bits"], f"{p}_EXP": t["exp"], f"{p}_SIGNED": int(t["signed"]),
                     f"{p}_ROUNDING": roundings[t["rounding"]], f"{p}_OVERFLOW": overflows[t["overflow"]],
                     f"{p}_MIN": t["min"], f"{p}_MAX": t["max"]})
    for op in arithmetic["ops"]:
        p = f"OP_{ident(op['name'])}"
        if op["op"] == "offset":
            want[f"{p}_OFFSET"] = op["offset"]
        elif op["op"] == "requantize":
            want[f"{p}_SHIFT"] = signed_shift(op)
        elif op["op"] == "dense":
            want.update({f"{p}_INPUTS": op["inputs"], f"{p}_OUTPUTS": op["outputs"],
                         f"{p}_BIAS_SHIFT": signed_shift(op["bias_alignment"]),
                         f"{p}_CAN_OVERFLOW": int(op["accumulator"]["can_overflow"])})
        elif op["op"] == "lut":
            want[f"{p}_DEPTH"] = op["depth"]
        elif op["op"] == "argmax":
            want[f"{p}_TIES_FIRST"] = int(op["ties"] == "first")
    bus = arithmetic["bus"]["input"]
    high, low = bus["code_bits"]
    assert low == 0                                   # BUS_CODE_BITS: the code sits in bits CODE_BITS-1..0
    want.update({"BUS_WIDTH": bus["width"], "BUS_CODE_BITS": high + 1, "BUS_WORDS_PER_SAMPLE": bus["words_per_sample"],
                 "CYCLES_TOTAL": arithmetic["cycles"]["total"]})
    for name, param in arithmetic["params"].items():
        p = ident(name)
        want.update({f"{p}_DEPTH": int(np.prod(param["shape"])), f"{p}_BITS": param["bits"], f"{p}_EXP": param["exp"]})
    return want


def test_c_and_vhdl_state_the_same_constants_as_the_manifest(tmp_path, graph):
    export(graph, tmp_path)
    c = (tmp_path / "core.h").read_text()
    vhdl = (tmp_path / "core_pkg.vhd").read_text()
    assert "#define ADDRESS_SIGNED 1" in c and "constant ADDRESS_SIGNED : integer := 1;" in vhdl
    assert "#define ADDRESS_ROUNDING 1" in c and "#define ROUNDING_HALF_UP 1" in c
    assert "#define OP_SHIFT_SHIFT 10" in c and "constant OP_SHIFT_SHIFT : integer := 10;" in vhdl
    assert "#define OP_HIDDEN_BIAS_SHIFT (-1)" in c and "constant OP_HIDDEN_BIAS_SHIFT : integer := -1;" in vhdl
    assert "#define X_MIN (-16)" in c and "constant ADDRESS_OVERFLOW : integer := 0;" in vhdl
    c_values, vhdl_values = c_defines(c), vhdl_constants(vhdl)
    # the two files state the same (name, value) pairs; a value a VHDL integer cannot hold may
    # stand in a comment line of the package instead
    comments = [line for line in vhdl.splitlines() if line.lstrip().startswith("--")]
    too_large = set(c_values) - set(vhdl_values)
    for name in too_large:
        assert c_values[name] not in INT32, f"{name} = {c_values[name]} is missing from the VHDL package"
        assert any(re.search(rf"\b{name}\b", line) for line in comments), f"{name} is not even a VHDL comment"
    assert set(vhdl_values.items()) == {(n, v) for n, v in c_values.items() if n not in too_large}
    assert all(value in INT32 for value in vhdl_values.values())
    # the codes of the roundings and overflows: the manifest's modes, numbered 0, 1, ...
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    roundings = {name[len("ROUNDING_"):].lower(): v for name, v in c_values.items() if name.startswith("ROUNDING_")}
    overflows = {name[len("OVERFLOW_"):].lower(): v for name, v in c_values.items() if name.startswith("OVERFLOW_")}
    for codes, modes in ((roundings, "roundings"), (overflows, "overflows")):
        assert set(codes) == set(manifest["arithmetic"][modes]) and sorted(codes.values()) == list(range(len(codes)))
    # every value worked out from the manifest's arithmetic section alone, and nothing else stated
    want = manifest_constants(manifest, roundings, overflows)
    assert {n: v for n, v in c_values.items() if want.get(n) != v} == {}
    assert set(c_values) == set(want), (set(want) ^ set(c_values))


@pytest.mark.skipif(shutil.which("ghdl") is None, reason="GHDL is not installed")
def test_ghdl_analyses_the_package_and_reads_its_constants(tmp_path, graph):
    export(graph, tmp_path)
    (tmp_path / "read_back.vhd").write_text(
        "library work;\nuse work.core.all;\nentity read_back is end entity;\n"
        "architecture a of read_back is begin\n  process begin\n"
        "    report \"shift=\" & integer'image(OP_SHIFT_SHIFT) & \" rom1_0=\" & integer'image(ROM1(0))"
        " & \" bias2_3=\" & integer'image(BIAS2(3)) & \" cycles=\" & integer'image(CYCLES_TOTAL);\n"
        "    wait;\n  end process;\nend architecture;\n")
    for step in (["-a", "core_pkg.vhd"], ["-a", "read_back.vhd"], ["-e", "read_back"]):
        subprocess.run(["ghdl", *step[:1], "--std=08", *step[1:]], cwd=tmp_path, check=True, capture_output=True)
    out = subprocess.run(["ghdl", "-r", "--std=08", "read_back"], cwd=tmp_path, capture_output=True, text=True,
                         check=True).stdout
    p = graph.params
    assert f"shift=10 rom1_0={p['rom1'].words[0, 0]} bias2_3={p['bias2'].words[3]} cycles=52" in out
