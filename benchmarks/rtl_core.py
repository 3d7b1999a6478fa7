"""The exported MLP core in a real HDL simulator: mismatches, clocks per sample, simulation time.

    python benchmarks/rtl_core.py [RUN_FOLDER]     # default exports/chaincode-mlp (toolchain run it first)

Reads only the export folder (the way a hardware engineer would): it runs the exported
Verilog test bench in Icarus Verilog on the exported vectors, then on those vectors repeated
to 2,000 samples for a timing that start-up does not dominate, compiles
tests/c/mlp_from_header.c against the exported C header and runs it on the same vectors,
and prints mismatches against vectors_out.mem, the clocks the test bench measured against
the manifest's schedule, the vector coverage export recorded, and wall times.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from toolchain.export import memory_files, test_vectors
from toolchain.hw import rtl_simulation

ROOT = Path(__file__).resolve().parents[1]


def c_program(folder: Path, manifest: dict, codes: np.ndarray, work: Path) -> tuple[np.ndarray, float]:
    header = next(entry["path"] for entry in manifest["files"] if entry["path"].endswith(".h"))
    binary = work / "mlp_from_header"
    subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", f"-I{folder}",
                    f'-DCORE_HEADER="{header}"', str(ROOT / "tests" / "c" / "mlp_from_header.c"), "-o", str(binary)],
                   check=True)
    started = time.perf_counter()
    text = "\n".join(" ".join(map(str, row)) for row in codes) + "\n"
    lines = subprocess.run([str(binary)], input=text, capture_output=True, text=True, check=True).stdout.split("\n")
    return np.array([int(line.split()[0]) for line in lines if line]), time.perf_counter() - started


def main() -> None:
    run = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "exports" / "chaincode-mlp"
    folder = run / "export"
    if not (folder / "manifest.json").is_file() or not (folder / "metrics.json").is_file():
        sys.exit(f"{folder}: no export here; run `toolchain run recipes/chaincode-mlp.yaml` first")
    manifest = json.loads((folder / "manifest.json").read_text())
    inputs = manifest["arithmetic"]["bus"]["input"]["words_per_sample"]
    promised = manifest["arithmetic"]["cycles"]["total"]
    class_bits = manifest["arithmetic"]["bus"]["output"]["width"]
    count = json.loads((folder / "metrics.json").read_text())["coverage"]["vectors"]
    codes = np.array(memory_files.read(folder / "vectors_in.mem", "mem", 8, count * inputs)).reshape(-1, inputs)
    expected = np.array(memory_files.read(folder / "vectors_out.mem", "mem", class_bits, len(codes)))
    coverage = json.loads((folder / "metrics.json").read_text())["coverage"]
    print(f"load average {os.getloadavg()[0]:.2f}; {len(codes)} exported vectors "
          f"({coverage.get('samples', '?')} test-split, {coverage.get('added', '?')} for coverage; "
          f"{coverage.get('vectors_needed', '?')} of them catch every mistake: "
          f"{len(coverage.get('mutants', {})) - len(coverage.get('uncaught', []))} of {len(coverage.get('mutants', {}))} "
          f"mutants caught or proved equivalent)")
    with tempfile.TemporaryDirectory() as work:
        work = Path(work)
        result = rtl_simulation.simulate(folder, folder / "vectors_in.mem", folder / "vectors_out.mem", len(codes),
                                         work / "a")
        print(f"Icarus Verilog, exported vectors: {len(codes)} samples, {result.mismatches} mismatches, "
              f"{result.cycles} clocks per sample (manifest promises {promised}), {result.seconds:.2f} s")
        repeat = -(-2000 // len(codes))
        many = np.tile(codes, (repeat, 1))[:2000]
        test_vectors.write(work, many, np.tile(expected, repeat)[:2000], class_bits)
        result = rtl_simulation.simulate(folder, work / "vectors_in.mem", work / "vectors_out.mem", 2000, work / "b")
        print(f"Icarus Verilog, 2,000 samples: {result.mismatches} mismatches, {result.seconds:.2f} s "
              f"({result.seconds / 2000 * 1e3:.2f} ms per sample)")
        answers, seconds = c_program(folder, manifest, codes, work)
        print(f"C program from the header: {int((answers != expected).sum())} mismatches of {len(codes)}, "
              f"{seconds * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
