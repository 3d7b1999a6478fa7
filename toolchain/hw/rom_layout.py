"""How a parameter's words sit in a ROM: one word per address, or the paper's blocks.

    flat     one word per weight; a weight matrix stored input-major, so address
             i * outputs + j holds w[i, j] (ROM1: 16 blocks of 32 consecutive words)
    blocked  one wide word per input: word i holds w[i, 0..outputs-1], output 0 in the
             least significant bits (ROM1: 16 words of 32 x 12 = 384 bits), so one read
             feeds every MAC of the layer at once

Vectors (biases, the sigmoid table) have no blocks and are always flat.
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
