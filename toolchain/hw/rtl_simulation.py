"""Simulating the generated Verilog core (`toolchain.export.verilog_core`) with Icarus Verilog.

`simulate` compiles the export folder's `<stem>_core.v` and `<stem>_tb.v` with
`iverilog -g2001 -Wall` into a work folder, runs the test bench with `vvp` in the export
folder (the ROMs' `$readmemh` file names are relative to it) on the given test vectors, and
returns what the RTL answered: every class, the test bench's mismatch count and the latency
it measured in clocks (the edge that takes word 0 to the edge where out_valid is 1), so that
`verify` can score the hardware model the same way it scores the bit-true engine.

Missing tools are the user's to fix (`UserError`: install Icarus Verilog); a core that does
not compile, a simulation that fails or runs past its time limit is a `RunFailure`.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from toolchain.errors import RunFailure, UserError

MISSING = "verify.source: rtl needs Icarus Verilog (iverilog and vvp on PATH): apt-get install iverilog"
CORE_SUFFIX = "_core.v"                 # the exported core and test bench: <stem>_core.v, <stem>_tb.v
BENCH_SUFFIX = "_tb.v"
ANSWERS_NAME = "rtl_answers"            # the memory-image name in the answers file's header
ANSWERS = f"{ANSWERS_NAME}.mem"
COMPILE_TIMEOUT_S = 120.0
_RESULT = re.compile(r"^RESULT samples=(\d+) mismatches=(\d+) cycles=(-?\d+) cycles_min=(-?\d+)\s*$", re.M)


@dataclass
class SimulationResult:
    answers: np.ndarray          # the class the core answered for each sample (-1: an x or z word)
    mismatches: int              # answers that differ from vectors_out (the test bench's count)
    cycles: int                  # the largest latency of a sample, in clocks
    seconds: float               # wall time of compile + run
    cycles_min: int = 0          # the smallest latency (equal to `cycles` for back-to-back words)
    warnings: list[str] = field(default_factory=list)    # iverilog -Wall's output (empty for a clean core)
    messages: list[str] = field(default_factory=list)    # the test bench's MISMATCH lines
    log: str = ""                # everything vvp printed


def available() -> bool:
    """Whether Icarus Verilog's compiler and runtime are on PATH."""
    return shutil.which("iverilog") is not None and shutil.which("vvp") is not None


def find_sources(folder: Path, stem: str | None = None) -> tuple[Path, Path, str]:
    """(core file, test bench file, stem) of the export folder."""
    folder = Path(folder)
    if stem is None:
        cores = sorted(folder.glob(f"*{CORE_SUFFIX}"))
        if len(cores) != 1:
            found = ", ".join(p.name for p in cores) or "none"
            raise UserError(f"{folder}: expected one *{CORE_SUFFIX} file (the exported Verilog core), found {found}")
        stem = cores[0].name[:-len(CORE_SUFFIX)]
    core, bench = folder / f"{stem}{CORE_SUFFIX}", folder / f"{stem}{BENCH_SUFFIX}"
    for path in (core, bench):
        if not path.is_file():
            raise UserError(f"{path}: missing (export the Verilog core first)")
    return core, bench, stem


def _first_error(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for line in lines:
        if "error" in line.lower():
            return line[:300]
    return lines[0][:300] if lines else "no message"


def _read_answers(path: Path) -> np.ndarray:
    try:
        text = path.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFailure(f"rtl simulation: cannot read its answers {path}: {exc}") from None
    answers = []
    for line in text.splitlines():
        word = line.split("//", 1)[0].strip()
        if word:
            answers.append(int(word, 16) if re.fullmatch(r"[0-9a-fA-F]+", word) else -1)
    return np.asarray(answers, np.int64)


def _check_files_read(log: str, core_name: str) -> None:
    """A memory file the simulation could not read, or that does not fit its memory, is the
    user's to fix: a missing ROM or vector file, too few vectors, ROMs of another layout.
    (More vector words than the samples asked for is fine: the test bench reads the first ones.)"""
    for line in log.splitlines():
        if "$readmemh" not in line:
            continue
        text = (line.split(": ", 1)[1] if line.startswith(("WARNING: ", "ERROR: ")) else line).strip().rstrip(".")
        if "Unable to open" in line:
            raise UserError(f"rtl simulation: {text.strip()[:300]}")
        if "Not enough words" in line:
            raise UserError(f"rtl simulation: {text.strip()[:240]} (the file holds fewer words than the "
                            f"{'ROM' if core_name in line else 'samples asked for'})")
        if core_name in line:
            raise UserError(f"rtl simulation: {text.strip()[:240]} (a ROM file that does not fit the core: "
                            f"exported with another layout?)")


def simulate(folder: Path, vectors_in: Path, vectors_out: Path, samples: int, work: Path, *,
             stem: str | None = None, stall: int = 0, idle: int = 0,
             timeout_s: float | None = None) -> SimulationResult:
    """Compile and run the export folder's test bench on `samples` test vectors.

    `work` receives the compiled simulation and the answers file (`rtl_answers.mem`); the
    export folder is only read. `stall` and `idle` are the test bench's +stall / +idle
    (clocks of in_valid = 0 inside and between samples). The run is bounded by `timeout_s`
    (default 60 s plus 20 ms per sample).
    """
    if not available():
        raise UserError(MISSING)
    if samples < 1:
        raise UserError(f"rtl simulation: {samples} samples; the test bench needs at least 1")
    began = time.perf_counter()
    folder, work = Path(folder).resolve(), Path(work).resolve()
    vectors_in, vectors_out = Path(vectors_in).resolve(), Path(vectors_out).resolve()
    for path in (vectors_in, vectors_out):
        if not path.is_file():
            raise UserError(f"{path}: missing (the test vectors the RTL simulation reads)")
    core, bench, stem = find_sources(folder, stem)
    work.mkdir(parents=True, exist_ok=True)
    program, answers = work / f"{stem}_sim.vvp", work / ANSWERS
    answers.unlink(missing_ok=True)
    compile_command = ["iverilog", "-g2001", "-Wall", f"-P{stem}_tb.MAX_SAMPLES={samples}", "-s", f"{stem}_tb",
                       "-o", str(program), str(core), str(bench)]
    try:
        compiled = subprocess.run(compile_command, cwd=work, capture_output=True, text=True,
                                  timeout=COMPILE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise RunFailure(f"rtl simulation: iverilog did not finish compiling {core.name} within "
                         f"{COMPILE_TIMEOUT_S:.0f} s") from None
    output = (compiled.stdout + compiled.stderr).strip()
    if compiled.returncode != 0 or not program.is_file():
        raise RunFailure(f"rtl simulation: iverilog cannot compile {core.name}, {bench.name}: {_first_error(output)}")
    limit = timeout_s if timeout_s is not None else 60.0 + 0.02 * samples
    run_command = ["vvp", "-n", str(program), f"+samples={samples}", f"+in={vectors_in}", f"+out={vectors_out}",
                   f"+answers={answers}", f"+stall={int(stall)}", f"+idle={int(idle)}"]
    try:
        ran = subprocess.run(run_command, cwd=folder, capture_output=True, text=True, timeout=limit)
    except subprocess.TimeoutExpired:
        raise RunFailure(f"rtl simulation: vvp did not finish {samples} samples within {limit:.0f} s") from None
    log = ran.stdout + ran.stderr
    _check_files_read(log, core.name)
    match = _RESULT.search(log)
    if ran.returncode != 0 or match is None:
        problem = next((line.strip() for line in log.splitlines()
                        if line.startswith(("ERROR", "TIMEOUT")) or "error" in line.lower()), None)
        raise RunFailure(f"rtl simulation: the test bench gave no RESULT line (vvp exit {ran.returncode}): "
                         f"{(problem or _first_error(log))[:300]}")
    words = _read_answers(answers)
    if len(words) != samples:
        raise RunFailure(f"rtl simulation: {answers} holds {len(words)} answers for {samples} samples")
    return SimulationResult(
        answers=words, mismatches=int(match.group(2)), cycles=int(match.group(3)),
        seconds=time.perf_counter() - began, cycles_min=int(match.group(4)),
        warnings=[line for line in output.splitlines() if line.strip()],
        messages=[line.strip() for line in log.splitlines() if line.startswith("MISMATCH")], log=log)
