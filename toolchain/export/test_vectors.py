"""Test vectors for an HDL test bench, as $readmemh files: what goes in, what must come out.

The MLP core and the fruit sorter's classifier (`write`):
`vectors_in.mem`: the input words exactly as they go on the input bus, `parts` words per
sample in the order they are sent (the MLP: a code in the low bits of the 8-bit bus; the
classifier: its feature words).
`vectors_out.mem`: one word per sample, the class code the core must answer (what the
bit-true engine computes, which is what the hardware must match, not the label).

The CNN accelerator (`write_images`):
`vectors_in.mem`: each image's input words (C, H, W order: channel 0's rows top to bottom,
then channel 1's ...), images one after another.
`vectors_<head>.mem`: each head's raw output words in the same order, as two's complement
bit patterns of the head's format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolchain.export import memory_files
from toolchain.hw.mlp_core import BUS_BITS


def write(folder: Path, codes: np.ndarray, expected: np.ndarray, class_bits: int,
          bus_bits: int = BUS_BITS) -> dict[str, str]:
    count, parts = codes.shape
    inputs = memory_files.Image("vectors_in", bus_bits, [int(c) for c in codes.ravel()],
                                f"{count} samples x {parts} bus words, sent in order")
    outputs = memory_files.Image("vectors_out", class_bits, [int(c) for c in expected],
                                 f"{count} expected class codes")
    memory_files.write(inputs, Path(folder) / "vectors_in.mem", "mem")
    memory_files.write(outputs, Path(folder) / "vectors_out.mem", "mem")
    return {"vectors_in.mem": f"test bench input: {count} samples x {parts} words of the {bus_bits}-bit bus",
            "vectors_out.mem": f"test bench expected output: {count} class codes"}


def write_images(folder: Path, images: np.ndarray, input_bits: int, heads: list[tuple[str, np.ndarray, object]]
                 ) -> dict[str, str]:
    """Images (N, C, H, W) of `input_bits`-bit words and each head's (name, words (N, C, H, W), Fixed)."""
    count = len(images)
    shape = "x".join(str(s) for s in images.shape[1:])
    written = {"vectors_in.mem": f"test bench input: {count} images of {shape} words ({input_bits} bits), "
                                 "C, H, W order"}
    memory_files.write(memory_files.Image("vectors_in", input_bits, np.asarray(images).reshape(-1).tolist(),
                                          f"{count} images x {shape}, C, H, W order"), Path(folder) / "vectors_in.mem",
                       "mem")
    for name, words, fmt in heads:
        file = f"vectors_{name}.mem"
        patterns = fmt.to_unsigned(words).reshape(-1).tolist()
        head_shape = "x".join(str(s) for s in words.shape[1:])
        memory_files.write(memory_files.Image(f"vectors_{name}", fmt.bits, patterns,
                                              f"{count} images x {head_shape}, {fmt}, C, H, W order"),
                           Path(folder) / file, "mem")
        written[file] = f"test bench expected output: head {name}, {count} images of {head_shape} words, {fmt}"
    return written
