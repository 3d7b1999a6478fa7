"""Export: exact file syntax, read-back of every format, bad files named, same bytes twice, ONNX."""

import hashlib
import numpy as np
import onnx
import onnxruntime
import pytest
import torch
from conftest import paper_core

from toolchain.errors import UserError
from toolchain.export import formats, hardware_files, memory_files, onnx_mlp, source_headers, test_vectors
from toolchain.fixedpoint import engine
from toolchain.fixedpoint.format import Fixed
from toolchain.hw import mlp_core, rom_layout
from toolchain.models.mlp import build

ARCH = {"kind": "mlp", "inputs": 16, "hidden": 32, "outputs": 4, "levels": 32, "activation": "tansig"}


def small_image():
    # -1, 5, -2048 and 2047 as 12-bit two's complement patterns
    return memory_files.Image("rom", 12, [0xFFF, 0x005, 0x800, 0x7FF], "fixed<12,9>, layout flat")


def test_coe_syntax():
    assert memory_files.render(small_image(), "coe") == (
        "; toolchain memory image v1: rom, 4 x 12 bits, fixed<12,9>, layout flat\n"
        "memory_initialization_radix=16;\n"
        "memory_initialization_vector=\n"
        "fff,\n005,\n800,\n7ff;\n")


def test_mif_syntax():
    assert memory_files.render(small_image(), "mif") == (
        "-- toolchain memory image v1: rom, 4 x 12 bits, fixed<12,9>, layout flat\n"
        "WIDTH=12;\nDEPTH=4;\nADDRESS_RADIX=UNS;\nDATA_RADIX=HEX;\nCONTENT BEGIN\n"
        "    0 : fff;\n    1 : 005;\n    2 : 800;\n    3 : 7ff;\nEND;\n")


def test_mem_syntax_and_digits_follow_the_width():
    assert memory_files.render(small_image(), "mem") == (
        "// toolchain memory image v1: rom, 4 x 12 bits, fixed<12,9>, layout flat\nfff\n005\n800\n7ff\n")
    # 5 bits -> 2 hex digits; 384 bits -> 96 digits
    assert memory_files.render(memory_files.Image("a", 5, [31, 0]), "mem").splitlines()[1:] == ["1f", "00"]
    wide = memory_files.render(memory_files.Image("b", 384, [1 << 383]), "mem").splitlines()[1]
    assert wide == "8" + "0" * 95


@pytest.mark.parametrize("kind", memory_files.FORMATS)
def test_each_format_reads_back(tmp_path, kind):
    path = tmp_path / f"rom.{kind}"
    memory_files.write(small_image(), path, kind)
    assert memory_files.read(path, kind, 12, 4) == [0xFFF, 0x005, 0x800, 0x7FF]


@pytest.mark.parametrize("kind,edit,message", [
    ("coe", lambda t: t.replace("7ff;\n", "7ff,\n"), "rom.coe:7: the vector does not end with ';' (truncated?)"),
    ("coe", lambda t: t.replace("005,", "005;"), "rom.coe:6: text after the vector's closing ';'"),
    ("coe", lambda t: t.replace("800", "80"), "rom.coe:6: word '80' has 2 hex digits, expected 3 for 12 bits"),
    ("coe", lambda t: t.replace("memory_initialization_radix=16", "memory_initialization_radix=10"),
     "rom.coe:2: expected 'memory_initialization_radix=16;'"),
    ("coe", lambda t: t.replace("; toolchain", "; another tool"), "rom.coe:1: not a toolchain memory image"),
    ("mif", lambda t: t.replace("END;\n", ""), "rom.mif:10: no 'END;' (truncated?)"),
    ("mif", lambda t: t.replace("    3 : 7ff;\n", ""), "rom.mif: DEPTH=4 but addresses 0..2 hold 3 words"),
    ("mif", lambda t: t.replace("1 : 005;", "1 = 005;"), "rom.mif:8: expected 'address : word;' or 'END;'"),
    ("mif", lambda t: t.replace("WIDTH=12", "WIDTH=16"), "rom.mif: WIDTH=16 in the header, expected 12"),
    ("mem", lambda t: t.rsplit("\n", 2)[0] + "\n", "rom.mem:4: holds 3 words, the manifest says 4 (truncated?)"),
    ("mem", lambda t: t.replace("005", "0g5"), "rom.mem:3: '0g5' is not a hex word"),
    ("mem", lambda t: t.replace("fff", "fff fff"), "rom.mem:5: holds 5 words"),
])
def test_malformed_files_are_named_with_their_line(tmp_path, kind, edit, message):
    path = tmp_path / f"rom.{kind}"
    memory_files.write(small_image(), path, kind)
    path.write_text(edit(path.read_text()))
    with pytest.raises(UserError) as info:
        memory_files.read(path, kind, 12, 4)
    assert message in str(info.value)
    assert str(info.value).startswith(str(tmp_path))


def test_blocked_layout_packs_one_wide_word_per_input():
    fmt = Fixed(4, 0)
    words = np.array([[1, -1, 2], [-8, 7, 0]])
    packed = rom_layout.pack(words, fmt, "blocked")
    # row 0: output 0 in the low bits: 0x1 | 0xf << 4 | 0x2 << 8
    assert packed == [0x2F1, 0x078]
    assert rom_layout.shape_of(words.shape, "blocked", 4) == (2, 12)
    assert rom_layout.pack(words, fmt, "flat") == [0x1, 0xF, 0x2, 0x8, 0x7, 0x0]
    for layout in rom_layout.LAYOUTS:
        assert rom_layout.unpack(rom_layout.pack(words, fmt, layout), fmt, words.shape, layout).tolist() == words.tolist()


@pytest.fixture(scope="module")
def graph_and_codes():
    model = build(ARCH, "nguyen_widrow", 0)
    codes = np.random.default_rng(0).integers(0, 32, (500, 16))
    hw, q = paper_core()
    return model, mlp_core.build_graph(model, codes, hw, q, ["a", "b", "c", "d"]), codes


@pytest.mark.parametrize("layout", rom_layout.LAYOUTS)
def test_export_parse_back_run_gives_identical_integers(tmp_path, graph_and_codes, layout):
    model, graph, codes = graph_and_codes
    manifest = hardware_files.write(graph, tmp_path, "core", layout, list(formats.SOURCES), {"r": 1})
    assert manifest["roms"]["rom1"]["depth"] == (16 if layout == "blocked" else 512)
    assert manifest["roms"]["rom1"]["width"] == (384 if layout == "blocked" else 12)
    assert manifest["roms"]["rom3"]["depth"] == 256 and manifest["roms"]["rom3"]["width"] == 8
    expected = engine.run(graph, {"codes": codes})
    for source in formats.SOURCES:
        again = hardware_files.read(tmp_path, source)
        for name, param in graph.params.items():
            assert np.array_equal(again.params[name].words, param.words), (source, name)
            assert again.params[name].format == param.format
        assert again.tensors == graph.tensors
        assert again.describe()["ops"] == graph.describe()["ops"]
        result = engine.run(again, {"codes": codes})
        for name in expected.values:
            assert torch.equal(result.values[name], expected.values[name]), (source, name)


def test_manifest_lists_hashes_and_refuses_an_edited_rom(tmp_path, graph_and_codes):
    _, graph, _ = graph_and_codes
    manifest = hardware_files.write(graph, tmp_path, "core", "flat", ["coe", "c"], {"r": 1})
    listed = {entry["path"]: entry["sha256"] for entry in manifest["files"]}
    assert set(listed) == {"rom1.coe", "bias1.coe", "rom3.coe", "rom2.coe", "bias2.coe", "core.h"}
    assert listed["rom1.coe"] == hashlib.sha256((tmp_path / "rom1.coe").read_bytes()).hexdigest()
    text = (tmp_path / "rom1.coe").read_text().replace("\n0", "\n1", 1)
    (tmp_path / "rom1.coe").write_text(text)
    with pytest.raises(UserError, match="rom1.coe: its bytes differ from the sha256"):
        hardware_files.read(tmp_path, "coe")
    with pytest.raises(UserError, match="not exported as mif"):
        hardware_files.read(tmp_path, "mif")


def test_same_graph_same_bytes(tmp_path, graph_and_codes):
    _, graph, _ = graph_and_codes
    for folder in ("a", "b"):
        hardware_files.write(graph, tmp_path / folder, "core", "blocked", list(formats.SOURCES), {"r": 1})
    files = sorted(p.name for p in (tmp_path / "a").iterdir() if not p.name.startswith("."))
    assert len(files) == 18
    for name in files:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_c_and_vhdl_headers_hold_signed_words(tmp_path, graph_and_codes):
    _, graph, _ = graph_and_codes
    hardware_files.write(graph, tmp_path, "my-core", "flat", ["c", "vhdl"], {})
    c = (tmp_path / "my_core.h").read_text()
    assert "#define ROM1_DEPTH 512" in c and "static const int16_t ROM1[512]" in c
    assert f"#define ROM1_EXP {graph.params['rom1'].format.exp}" in c and "#define ACC1_BITS 24" in c
    vhdl = (tmp_path / "my_core_pkg.vhd").read_text()
    assert "package my_core is" in vhdl and "type rom1_words is array (0 to 511) of integer range -2048 to 2047;" in vhdl
    assert np.array_equal(source_headers.read_c(tmp_path / "my_core.h", "rom2").reshape(32, 4),
                          graph.params["rom2"].words)
    (tmp_path / "my_core_pkg.vhd").write_text(vhdl.replace("  );\nend package", "\nend package"))
    with pytest.raises(UserError, match="my_core_pkg.vhd"):
        source_headers.read_vhdl(tmp_path / "my_core_pkg.vhd", "bias2")


def test_onnx_model_is_valid_and_matches_pytorch(tmp_path):
    model = build(ARCH, "nguyen_widrow", 1)
    onnx_mlp.export_mlp(model, tmp_path / "mlp.onnx")
    onnx.checker.check_model(onnx.load(tmp_path / "mlp.onnx"))
    codes = np.random.default_rng(2).integers(0, 32, (64, 16)).astype(np.float32)
    session = onnxruntime.InferenceSession(str(tmp_path / "mlp.onnx"), providers=["CPUExecutionProvider"])
    (scores,) = session.run(["scores"], {"codes": codes})
    with torch.no_grad():
        expected = model(torch.from_numpy(codes)).numpy()
    np.testing.assert_allclose(scores, expected, rtol=1e-5, atol=1e-6)
    onnx_mlp.export_mlp(model, tmp_path / "again.onnx")
    assert (tmp_path / "mlp.onnx").read_bytes() == (tmp_path / "again.onnx").read_bytes()


def test_test_vectors_hold_the_bus_words_in_order_and_the_engines_answers(tmp_path, graph_and_codes):
    model, graph, codes = graph_and_codes
    codes = codes[:7]
    expected = engine.run(graph, {"codes": codes}).words("class")
    test_vectors.write(tmp_path, codes, expected, graph.tensors["class"].format.bits)
    sent = memory_files.read(tmp_path / "vectors_in.mem", "mem", 8, 7 * 16)
    assert sent == codes.ravel().tolist()                      # sample 0's 16 codes first, then sample 1's
    assert sent[16:18] == [int(codes[1, 0]), int(codes[1, 1])]
    assert memory_files.read(tmp_path / "vectors_out.mem", "mem", 2, 7) == expected.tolist()
    assert (tmp_path / "vectors_in.mem").read_text().splitlines()[-1] == format(int(codes[6, 15]), "02x")


# sha256 (first 16 hex digits, the toolchain version replaced by VERSION) of every file the MLP
# writers produce for one fixed random core, recorded before the deployment stages were shared
# by the families: the MLP's exported bytes must not change with them. Issue 25 put the C
# header's arrays inside `#ifndef <NAME>_CONSTANTS_ONLY` (the HLS layer table includes the
# header for its numbers): pin_core.h was pinned again then, its numbers and arrays unchanged.
PINNED_MLP_FILES = {
    "bias1.coe": "b3d1f1f4e492b91c", "bias1.mem": "d529bdbdc05b68f5", "bias1.mif": "cd30a4337850b4f8",
    "bias2.coe": "b843a5cc64cea9d4", "bias2.mem": "7511486218d8105a", "bias2.mif": "f93b8c6cfcc035f0",
    "pin_core.h": "38c20d356604be86", "pin_core.v": "8260cbf5c5d9a138", "pin_core_pkg.vhd": "6596d4e9ce86d910",
    "pin_tb.v": "cf91f098310cad9f", "rom1.coe": "7ad6d31312ed3dc4", "rom1.mem": "32f1a399309c027e",
    "rom1.mif": "913b5fab50cd4ead", "rom2.coe": "1d5db46ff472ea55", "rom2.mem": "e5ec2eff74971dd8",
    "rom2.mif": "1aca153269c38835", "rom3.coe": "32050c6db5592b1a", "rom3.mem": "1da55dba03c004b7",
    "rom3.mif": "9feb2c298212cdac", "vectors_in.mem": "c0518bb2f9b41c01", "vectors_out.mem": "03f20fa164582184",
}
PINNED_MLP_MANIFEST = {"arithmetic": "1ce9c14d867f3908", "roms": "405c03ee9569dfe7", "graph": "d973d98a54e5e4aa"}


def test_mlp_export_files_keep_their_recorded_bytes(tmp_path):
    import json

    from conftest import random_core

    from toolchain import __version__
    from toolchain.export import verilog_core

    graph = random_core(np.random.default_rng(11))
    levels = 1 << graph.tensors["codes"].format.bits
    codes = np.random.default_rng(3).integers(0, levels, (6, graph.tensors["codes"].shape[0]))
    expected = engine.run(graph, {"codes": codes}).words("class")
    extra = test_vectors.write(tmp_path, codes, expected, graph.tensors["class"].format.bits)
    extra |= verilog_core.write(graph, tmp_path, "pin", "blocked")
    manifest = hardware_files.write(graph, tmp_path, "pin_core", "blocked", ["coe", "mem", "mif", "c", "vhdl"], {},
                                    extra)
    digest = lambda data: hashlib.sha256(data).hexdigest()[:16]
    found = {name: digest((tmp_path / name).read_bytes().replace(__version__.encode(), b"VERSION"))
             for name in PINNED_MLP_FILES}
    assert found == PINNED_MLP_FILES
    assert {key: digest(json.dumps(manifest[key], sort_keys=True).encode()) for key in PINNED_MLP_MANIFEST} \
        == PINNED_MLP_MANIFEST
