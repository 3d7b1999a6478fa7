"""Storing a CNN's millions of weight words: tile order, `weights.bin`, and fast C / VHDL arrays.

What this proves: `rom_layout.tile_words` puts a conv weight in the accelerator's
[Tcout][Tcin][K][K] block order (hand-written sequences, a literal loop reference, zero
padding) and `untile_words` inverts it and refuses a stream of the wrong length or with words
in its padding; `weight_blob` writes the exact bytes a hand example gives (little-endian, the
narrowest width, 16-byte alignment), reads back every word length from 1 to 62 bits and
refuses a truncated file, an edited byte, a word outside its bits and a malformed index entry
with one line naming the file and the byte; the C and VHDL array text of a large parameter is
the same text as the old per-word formatting, reads back, and names a bad item's own line.
"""

import hashlib

import numpy as np
import pytest

from toolchain.errors import UserError
from toolchain.export import source_headers, weight_blob
from toolchain.fixedpoint.format import Fixed
from toolchain.fixedpoint.graph import IntegerGraph, Op, Param, Tensor
from toolchain.hw import rom_layout


# -- tile order ------------------------------------------------------------------------------

def literal_tiles(words: np.ndarray, tcout: int, tcin: int) -> list[int]:
    """The tile order as the module text states it, one word at a time."""
    cout, cin, k, _ = words.shape
    out = []
    for to in range(-(-cout // tcout)):
        for ti in range(-(-cin // tcin)):
            for a in range(tcout):
                for b in range(tcin):
                    for ky in range(k):
                        for kx in range(k):
                            co, ci = to * tcout + a, ti * tcin + b
                            out.append(int(words[co, ci, ky, kx]) if co < cout and ci < cin else 0)
    return out


def test_tiles_by_hand_one_by_one_kernel():
    """Cout 3, Cin 2, K 1, tiles 2 x 1: w[co, ci] = 1 2 / 3 4 / 5 6. Block (to 0, ti 0) is
    w[0,0], w[1,0]; (0, 1) is w[0,1], w[1,1]; (1, 0) is w[2,0] and a padding 0; (1, 1) w[2,1], 0."""
    words = np.array([[1, 2], [3, 4], [5, 6]]).reshape(3, 2, 1, 1)
    assert rom_layout.tile_words(words, 2, 1).tolist() == [1, 3, 2, 4, 5, 0, 6, 0]
    assert rom_layout.tiled_length((3, 2, 1, 1), 2, 1) == 8
    assert rom_layout.untile_words(np.array([1, 3, 2, 4, 5, 0, 6, 0]), (3, 2, 1, 1), 2, 1).tolist() == words.tolist()


def test_tiles_by_hand_two_by_two_kernel():
    """Cout 1, Cin 3, K 2, tiles 1 x 2: w[0, ci, ky, kx] = 10 ci + 2 ky + kx. Input tile 0 holds
    channels 0 and 1 (row-major 2 x 2 each), input tile 1 channel 2 and a zero channel."""
    words = np.array([[[[10 * ci + 2 * ky + kx for kx in range(2)] for ky in range(2)] for ci in range(3)]])
    assert rom_layout.tile_words(words, 1, 2).tolist() == [0, 1, 2, 3, 10, 11, 12, 13, 20, 21, 22, 23, 0, 0, 0, 0]
    assert rom_layout.tiled_length(words.shape, 1, 2) == 16


@pytest.mark.parametrize("seed", range(12))
def test_tiles_equal_the_literal_loop_and_round_trip(seed):
    rng = np.random.default_rng(seed)
    cout, cin, k = int(rng.integers(1, 11)), int(rng.integers(1, 9)), int(rng.choice([1, 3]))
    tcout, tcin = int(rng.integers(1, 6)), int(rng.integers(1, 5))
    words = rng.integers(-128, 128, (cout, cin, k, k)).astype(np.int64)
    flat = rom_layout.tile_words(words, tcout, tcin)
    assert flat.dtype == np.int64 and flat.ndim == 1
    assert flat.tolist() == literal_tiles(words, tcout, tcin)
    assert flat.size == rom_layout.tiled_length(words.shape, tcout, tcin)
    back = rom_layout.untile_words(flat, words.shape, tcout, tcin)
    assert back.shape == words.shape and np.array_equal(back, words)


def test_untile_refuses_a_wrong_length_and_words_in_the_padding():
    stream = np.array([1, 3, 2, 4, 5, 0, 6, 0])
    with pytest.raises(ValueError, match=r"a \[3, 2, 1, 1\] weight in 2 x 1 tiles is 8 words, not \[7\]"):
        rom_layout.untile_words(stream[:7], (3, 2, 1, 1), 2, 1)
    with pytest.raises(ValueError, match=r"not \[2, 4\]"):
        rom_layout.untile_words(stream.reshape(2, 4), (3, 2, 1, 1), 2, 1)
    edited = stream.copy()
    edited[7] = 9
    with pytest.raises(ValueError, match="word 7 of the tile stream is 9, but it is padding"):
        rom_layout.untile_words(edited, (3, 2, 1, 1), 2, 1)


def test_tiles_refuse_a_shape_or_tile_that_does_not_fit():
    with pytest.raises(ValueError, match=r"\(Cout, Cin, K, K\), not \[3, 2\]"):
        rom_layout.tile_words(np.zeros((3, 2)), 2, 1)
    with pytest.raises(ValueError, match="tcin must be an integer >= 1, not 0"):
        rom_layout.tile_words(np.zeros((3, 2, 1, 1)), 2, 0)
    with pytest.raises(ValueError, match="tcout must be an integer >= 1"):
        rom_layout.tiled_length((3, 2, 1, 1), True, 1)


# -- weights.bin -----------------------------------------------------------------------------

HAND = [("a", np.array([-1, 2]), 8, True), ("b", np.array([-2, 300]), 12, True), ("c", np.array([255]), 8, False)]


def test_exact_bytes_and_index_of_a_hand_example(tmp_path):
    """a: 8-bit -1, 2 -> ff 02 at 0, then 14 zero bytes to 16; b: 12-bit words take 2 bytes,
    little-endian: -2 -> fe ff, 300 -> 2c 01 at 16, 12 zero bytes to 32; c: unsigned 255 -> ff."""
    index = weight_blob.write(tmp_path / "weights.bin", HAND)
    data = (tmp_path / "weights.bin").read_bytes()
    assert data == b"\xff\x02" + bytes(14) + b"\xfe\xff\x2c\x01" + bytes(12) + b"\xff"
    sha = lambda raw: hashlib.sha256(raw).hexdigest()
    assert index == [
        {"name": "a", "offset": 0, "bytes": 2, "word_bytes": 1, "words": 2, "bits": 8, "signed": True,
         "sha256": sha(b"\xff\x02")},
        {"name": "b", "offset": 16, "bytes": 4, "word_bytes": 2, "words": 2, "bits": 12, "signed": True,
         "sha256": sha(b"\xfe\xff\x2c\x01")},
        {"name": "c", "offset": 32, "bytes": 1, "word_bytes": 1, "words": 1, "bits": 8, "signed": False,
         "sha256": sha(b"\xff")}]
    assert [weight_blob.read(tmp_path / "weights.bin", e).tolist() for e in index] == [[-1, 2], [-2, 300], [255]]


def test_widths_alignment_and_an_empty_parameter(tmp_path):
    """Widths 1, 2, 4, 8 bytes at 8, 9/16, 17/32, 33/64 bits; an empty parameter takes no bytes."""
    assert [weight_blob.word_bytes(b) for b in (1, 8, 9, 16, 17, 32, 33, 64)] == [1, 1, 2, 2, 4, 4, 8, 8]
    entries = [("one", np.array([-1, 0]), 1, True), ("empty", np.zeros(0, np.int64), 5, True),
               ("wide", np.array([-(1 << 63), (1 << 63) - 1]), 64, True), ("u17", np.array([(1 << 17) - 1]), 17, False)]
    index = weight_blob.write(tmp_path / "w.bin", entries)
    assert [(e["offset"], e["bytes"]) for e in index] == [(0, 2), (16, 0), (16, 16), (32, 4)]
    data = (tmp_path / "w.bin").read_bytes()
    assert data[:2] == b"\xff\x00" and data[16:32] == bytes(7) + b"\x80" + b"\xff" * 7 + b"\x7f"
    assert data[32:] == b"\xff\xff\x01\x00"
    for entry, (_, words, _, _) in zip(index, entries):
        assert weight_blob.read(tmp_path / "w.bin", entry).tolist() == words.tolist()


@pytest.mark.parametrize("signed", [True, False])
def test_every_word_length_round_trips(tmp_path, signed):
    rng = np.random.default_rng(int(signed))
    entries = []
    for bits in range(1, 63):
        low, high = weight_blob.word_range(bits, signed)
        words = np.concatenate([[low, high], rng.integers(low, high + 1, int(rng.integers(0, 40)))]).astype(np.int64)
        entries.append((f"p{bits}", words, bits, signed))
    index = weight_blob.write(tmp_path / "weights.bin", entries)
    assert all(e["offset"] % 16 == 0 for e in index)
    for entry, (_, words, bits, _) in zip(index, entries):
        back = weight_blob.read(tmp_path / "weights.bin", entry)
        assert back.dtype == np.int64 and back.tolist() == words.tolist(), bits


def test_write_refuses_words_it_cannot_hold(tmp_path):
    with pytest.raises(ValueError, match=r"parameter b: word 1 is 2048, outside the 12-bit signed range -2048..2047"):
        weight_blob.write(tmp_path / "w.bin", [("b", np.array([-2048, 2048]), 12, True)])
    with pytest.raises(ValueError, match=r"word 0 is -1, outside the 4-bit unsigned range 0..15"):
        weight_blob.write(tmp_path / "w.bin", [("u", np.array([-1]), 4, False)])
    with pytest.raises(ValueError, match=r"bits 0 is outside 1..64"):
        weight_blob.write(tmp_path / "w.bin", [("z", np.array([0]), 0, True)])
    with pytest.raises(ValueError, match=r"bits 64 is outside 1..63"):
        weight_blob.write(tmp_path / "w.bin", [("z", np.array([0]), 64, False)])
    with pytest.raises(ValueError, match=r"1-D integer array, not int64 of shape \[2, 2\]"):
        weight_blob.write(tmp_path / "w.bin", [("m", np.zeros((2, 2), np.int64), 8, True)])
    with pytest.raises(ValueError, match=r"1-D integer array, not float64"):
        weight_blob.write(tmp_path / "w.bin", [("f", np.array([0.5]), 8, True)])
    with pytest.raises(ValueError, match=r"parameters \['a'\] appear more than once"):
        weight_blob.write(tmp_path / "w.bin", [HAND[0], HAND[0]])
    assert not (tmp_path / "w.bin").exists()


def test_write_is_the_toolchains_atomic_write(tmp_path):
    """It goes through `artifacts.write_bytes`: a file the user put there is never overwritten."""
    (tmp_path / "weights.bin").write_bytes(b"mine")
    with pytest.raises(UserError, match="not written by the toolchain"):
        weight_blob.write(tmp_path / "weights.bin", HAND)
    assert (tmp_path / "weights.bin").read_bytes() == b"mine"


@pytest.fixture
def hand(tmp_path):
    return tmp_path / "weights.bin", weight_blob.write(tmp_path / "weights.bin", HAND)


def refusal(path, entry) -> str:
    with pytest.raises(UserError) as caught:
        weight_blob.read(path, entry)
    assert len(caught.value.problems) == 1 and "\n" not in caught.value.problems[0]
    return caught.value.problems[0]


def test_read_refuses_a_truncated_file(hand):
    path, index = hand
    path.write_bytes(path.read_bytes()[:18])
    assert weight_blob.read(path, index[0]).tolist() == [-1, 2]
    assert refusal(path, index[1]) == f"{path}: ends at byte 18, parameter b needs bytes 16..19 (truncated?)"
    assert refusal(path, index[2]) == f"{path}: ends at byte 18, parameter c needs bytes 32..32 (truncated?)"
    path.unlink()
    assert refusal(path, index[0]) == f"{path}: missing (the manifest lists it)"


def test_read_refuses_an_edited_byte(hand):
    path, index = hand
    data = bytearray(path.read_bytes())
    data[17] ^= 0x01                                   # fe ff -> fe fe: still a 12-bit-looking pattern
    path.write_bytes(bytes(data))
    assert refusal(path, index[1]) == (f"{path}: bytes 16..19 (parameter b) differ from the index's sha256 "
                                       f"(edited after export?)")
    assert weight_blob.read(path, index[0]).tolist() == [-1, 2]


def test_read_refuses_a_word_outside_its_bits(hand):
    """An index that says fewer bits (or unsigned) than the words hold: the sha256 still matches,
    the range check names the byte of the first bad word."""
    path, index = hand
    assert refusal(path, {**index[1], "bits": 9}) == (
        f"{path}: byte 18: word 1 of parameter b is 300, outside the 9-bit signed range -256..255")
    assert refusal(path, {**index[1], "signed": False}) == (
        f"{path}: byte 16: word 0 of parameter b is 65534, outside the 12-bit unsigned range 0..4095")
    assert refusal(path, {**index[2], "bits": 7}) == (
        f"{path}: byte 32: word 0 of parameter c is 255, outside the 7-bit unsigned range 0..127")


@pytest.mark.parametrize("edit, message", [
    (lambda e: e.pop("sha256"), "index entry of parameter b has no 'sha256'"),
    (lambda e: e.update(offset="16"), "index entry of parameter b 'offset' is '16', not int"),
    (lambda e: e.update(offset=-16), "index entry of parameter b 'offset' is -16, below 0"),
    (lambda e: e.update(words=True), "index entry of parameter b 'words' is True, not int"),
    (lambda e: e.update(signed=1), "index entry of parameter b 'signed' is 1, not true/false"),
    (lambda e: e.update(bits=0), "index entry of parameter b 'bits' is 0, outside 1..64"),
    (lambda e: e.update(word_bytes=4), "index entry of parameter b 'word_bytes' is 4, but 12-bit words take 2"),
    (lambda e: e.update(bytes=6), "index entry of parameter b 'bytes' is 6, not words x word_bytes = 4"),
    (lambda e: e.update(sha256="xyz"), "index entry of parameter b 'sha256' is 'xyz', not 64 hex digits"),
    (lambda e: e.update(name=3), "index entry of parameter ? 'name' is 3, not str"),
])
def test_read_refuses_a_malformed_entry(hand, edit, message):
    path, index = hand
    entry = dict(index[1])
    edit(entry)
    assert refusal(path, entry) == f"{path}: {message} (edited manifest?)"


def test_read_refuses_an_entry_that_is_not_an_object(hand):
    path, _ = hand
    assert refusal(path, ["b"]) == f"{path}: index entry of parameter ? is list, not an object (edited manifest?)"


def test_a_large_parameter_round_trips(tmp_path):
    """Two million 8-bit words (a YOLO graph's size): vectorised, so this stays quick."""
    words = np.random.default_rng(0).integers(-128, 128, 2_000_000)
    (entry,) = weight_blob.write(tmp_path / "weights.bin", [("w", words, 8, True)])
    assert entry["bytes"] == 2_000_000 and (tmp_path / "weights.bin").stat().st_size == 2_000_000
    assert np.array_equal(weight_blob.read(tmp_path / "weights.bin", entry), words)


# -- C and VHDL arrays of many words ---------------------------------------------------------

def old_rows(values, per_line=16):
    """The per-word formatting `_rows` used before it was vectorised: its text must not change."""
    flat = [str(int(v)) for v in values.ravel()]
    return [", ".join(flat[i:i + per_line]) for i in range(0, len(flat), per_line)]


@pytest.mark.parametrize("words", [
    np.random.default_rng(0).integers(-128, 128, (300, 300)),            # narrow: the looked-up text
    np.random.default_rng(1).integers(-2 ** 40, 2 ** 40, (70_000,)),     # wide: per word
    np.random.default_rng(2).integers(-5, 5, (70_001,)).astype(np.int8),
    np.array([-(1 << 63), (1 << 63) - 1, 0, -1]),
    np.random.default_rng(3).integers(0, 4096, (37, 5)),
    np.zeros(0, np.int64),
])
def test_rows_are_the_text_they_always_were(words):
    assert source_headers._rows(words) == old_rows(words)
    assert source_headers._rows(words, 7) == old_rows(words, 7)


def blob_graph(words: np.ndarray, fmt: Fixed) -> IntegerGraph:
    tensors = {"codes": Tensor(Fixed(5, 0, signed=False), (4,)), "x": Tensor(Fixed(5, 4), (4,))}
    params = {"big": Param(fmt, words), "small": Param(Fixed(12, 3), np.array([-2048, 7, 2047]))}
    ops = [Op("centre", "offset", ["codes"], "x", attrs={"offset": 16})]
    return IntegerGraph(["codes"], ["x"], tensors, params, ops)


@pytest.mark.parametrize("kind", ["c", "vhdl"])
def test_a_large_parameter_reads_back_from_c_and_vhdl(tmp_path, kind):
    words = np.random.default_rng(4).integers(-128, 128, (64, 32, 3, 3))
    graph = blob_graph(words, Fixed(8, 6))
    make, read, suffix = ((source_headers.c_header, source_headers.read_c, ".h") if kind == "c" else
                          (source_headers.vhdl_package, source_headers.read_vhdl, ".vhd"))
    (tmp_path / f"core{suffix}").write_text(make(graph, "core", "1"))
    assert np.array_equal(read(tmp_path / f"core{suffix}", "big"), words.ravel())
    assert read(tmp_path / f"core{suffix}", "small").tolist() == [-2048, 7, 2047]


def test_a_bad_item_is_named_with_its_own_line(tmp_path):
    graph = blob_graph(np.arange(40).reshape(40), Fixed(8, 0))
    text = source_headers.c_header(graph, "core", "1")
    lines = text.split("\n")
    start = next(i for i, line in enumerate(lines) if line.startswith("static const int8_t BIG[40]"))
    assert lines[start + 3] == "    32, 33, 34, 35, 36, 37, 38, 39,"
    lines[start + 3] = "    32, 33, 3x4, 35, 36, 37, 38, 39,"
    (tmp_path / "bad.h").write_text("\n".join(lines))
    with pytest.raises(UserError, match=rf"bad.h:{start + 4}: BIG: '3x4' is not an integer$"):
        source_headers.read_c(tmp_path / "bad.h", "big")
    lines[start + 3] = "    32, 33, 99999999999999999999, 35, 36, 37, 38, 39,"
    (tmp_path / "bad.h").write_text("\n".join(lines))
    with pytest.raises(UserError, match=rf"bad.h:{start + 4}: BIG: '99999999999999999999' does not fit 64 bits$"):
        source_headers.read_c(tmp_path / "bad.h", "big")
    lines[start + 3] = "    32, 33, 34,, 35, 36, 37, 38, 39,"          # an empty item is skipped, as it always was
    (tmp_path / "bad.h").write_text("\n".join(lines))
    assert source_headers.read_c(tmp_path / "bad.h", "big").tolist() == list(range(40))
    lines[start + 3] = "    32, 33, 34, 36, 37, 38, 39,"
    (tmp_path / "bad.h").write_text("\n".join(lines))
    with pytest.raises(UserError, match=rf"bad.h:{start + 1}: BIG holds 39 words, declared 40$"):
        source_headers.read_c(tmp_path / "bad.h", "big")
