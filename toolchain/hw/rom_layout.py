"""How a parameter's words sit in a ROM: one word per address, or the paper's blocks.

    flat     one word per weight; a weight matrix stored input-major, so address
             i * outputs + j holds w[i, j] (ROM1: 16 blocks of 32 consecutive words)
    blocked  one wide word per input: word i holds w[i, 0..outputs-1], output 0 in the
             least significant bits (ROM1: 16 words of 32 x 12 = 384 bits), so one read
             feeds every MAC of the layer at once

Vectors (biases, the sigmoid table) have no blocks and are always flat.

A conv weight (Cout, Cin, K, K) feeds the accelerator's tile buffers [Tcout][Tcin][K][K]
(seed 001), so it is stored in the order the accelerator loads them:

    tiles    for each output tile to = 0 .. ceil(Cout / Tcout) - 1, for each input tile
             ti = 0 .. ceil(Cin / Tcin) - 1, the block w[to*Tcout + a, ti*Tcin + b, ky, kx]
             for a < Tcout, b < Tcin, ky, kx < K, row-major (kx fastest); where Cout or Cin
             is not a multiple of its tile the block is filled up with zero words, so every
             block is Tcout * Tcin * K * K words and the buffers load without a special case.

`tile_words` / `untile_words` convert (vectorised: a YOLO graph holds millions of words) and
`tiled_length` gives the padded word count. "tiles" is not one of `LAYOUTS` (the MLP
core's ROMs): it is a stream order for the CNN accelerator's weight memory.
"""

from __future__ import annotations

import numpy as np

from toolchain.fixedpoint.format import Fixed

LAYOUTS = ("flat", "blocked")


def shape_of(words_shape: tuple, layout: str, bits: int) -> tuple[int, int]:
    """(depth, width in bits) of the ROM holding words of this shape."""
    if layout == "blocked" and len(words_shape) == 2:
        return words_shape[0], words_shape[1] * bits
    return int(np.prod(words_shape)), bits


def pack(words: np.ndarray, fmt: Fixed, layout: str) -> list[int]:
    """Words -> ROM contents (one bit pattern per address)."""
    patterns = [int(p) for p in fmt.to_unsigned(words).ravel()]
    if layout == "flat" or words.ndim != 2:
        return patterns
    per_row = words.shape[1]
    packed = []
    for row in range(words.shape[0]):
        value = 0
        for j, pattern in enumerate(patterns[row * per_row:(row + 1) * per_row]):
            value |= pattern << (j * fmt.bits)
        packed.append(value)
    return packed


def unpack(contents: list[int], fmt: Fixed, shape: tuple, layout: str) -> np.ndarray:
    """ROM contents -> words of `shape` (the inverse of `pack`)."""
    if layout == "flat" or len(shape) != 2:
        patterns = contents
    else:
        mask = (1 << fmt.bits) - 1
        patterns = [(value >> (j * fmt.bits)) & mask for value in contents for j in range(shape[1])]
    return fmt.from_unsigned(np.asarray(patterns, np.int64)).reshape(shape)


def _tiling(shape: tuple, tcout: int, tcin: int) -> tuple[int, int, int, int, int]:
    """(Cout, Cin, K, output tiles, input tiles); a ValueError for a shape or tile that cannot be tiled."""
    if len(shape) != 4 or shape[2] != shape[3] or min(shape) < 0:
        raise ValueError(f"a conv weight must have shape (Cout, Cin, K, K), not {list(shape)}")
    for name, tile in (("tcout", tcout), ("tcin", tcin)):
        if isinstance(tile, bool) or not isinstance(tile, (int, np.integer)) or tile < 1:
            raise ValueError(f"tile size {name} must be an integer >= 1, not {tile!r}")
    cout, cin, k = (int(s) for s in shape[:3])
    return cout, cin, k, -(-cout // tcout), -(-cin // tcin)


def tiled_length(shape: tuple, tcout: int, tcin: int) -> int:
    """Words of a (Cout, Cin, K, K) weight in tile order, zero padding included."""
    cout, cin, k, tiles_out, tiles_in = _tiling(tuple(shape), tcout, tcin)
    return tiles_out * tcout * tiles_in * tcin * k * k


def tile_words(words: np.ndarray, tcout: int, tcin: int) -> np.ndarray:
    """A (Cout, Cin, K, K) weight -> its words in tile order (1-D int64, see the module text)."""
    words = np.asarray(words)
    cout, cin, k, tiles_out, tiles_in = _tiling(words.shape, tcout, tcin)
    padded = np.zeros((tiles_out * tcout, tiles_in * tcin, k, k), np.int64)
    padded[:cout, :cin] = words
    blocks = padded.reshape(tiles_out, tcout, tiles_in, tcin, k, k).transpose(0, 2, 1, 3, 4, 5)
    return blocks.reshape(-1)


def untile_words(flat: np.ndarray, shape: tuple, tcout: int, tcin: int) -> np.ndarray:
    """Tile order -> the (Cout, Cin, K, K) weight (the inverse of `tile_words`).

    Refuses (ValueError) a stream of the wrong length and nonzero words in the padding: either
    means the stream was not written for this shape and these tiles."""
    flat = np.asarray(flat)
    cout, cin, k, tiles_out, tiles_in = _tiling(tuple(shape), tcout, tcin)
    expected = tiles_out * tcout * tiles_in * tcin * k * k
    if flat.ndim != 1 or flat.size != expected:
        raise ValueError(f"a {list(shape)} weight in {tcout} x {tcin} tiles is {expected} words, "
                         f"not {list(flat.shape)}")
    padded = (flat.astype(np.int64).reshape(tiles_out, tiles_in, tcout, tcin, k, k)
              .transpose(0, 2, 1, 3, 4, 5).reshape(tiles_out * tcout, tiles_in * tcin, k, k))
    pad_words = padded.copy()
    pad_words[:cout, :cin] = 0
    nonzero = np.flatnonzero(tile_words(pad_words, tcout, tcin))
    if nonzero.size:
        raise ValueError(f"word {nonzero[0]} of the tile stream is {flat[nonzero[0]]}, but it is padding "
                         f"(outside the {cout} x {cin} channels of a {list(shape)} weight) and must be 0")
    return padded[:cout, :cin].copy()
