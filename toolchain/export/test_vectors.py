"""Test vectors for an HDL test bench of the MLP core, as $readmemh files.

`vectors_in.mem`: the input words exactly as they go on the 8-bit input bus, `parts` words
per sample in the order they are sent (the code in the low bits, the rest 0).
`vectors_out.mem`: one word per sample, the class code the core must answer (what the
bit-true engine computes, which is what the hardware must match, not the label).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolchain.export import memory_files
from toolchain.hw.mlp_core import BUS_BITS


def write(folder: Path, codes: np.ndarray, expected: np.ndarray, class_bits: int) -> dict[str, str]:
    count, parts = codes.shape
    inputs = memory_files.Image("vectors_in", BUS_BITS, [int(c) for c in codes.ravel()],
                                f"{count} samples x {parts} bus words, sent in order")
    outputs = memory_files.Image("vectors_out", class_bits, [int(c) for c in expected],
                                 f"{count} expected class codes")
    memory_files.write(inputs, Path(folder) / "vectors_in.mem", "mem")
    memory_files.write(outputs, Path(folder) / "vectors_out.mem", "mem")
    return {"vectors_in.mem": f"test bench input: {count} samples x {parts} words of the {BUS_BITS}-bit bus",
            "vectors_out.mem": f"test bench expected output: {count} class codes"}
