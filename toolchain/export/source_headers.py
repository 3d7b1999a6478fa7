"""C header (MicroBlaze / HLS side) and VHDL package (the paper's hardware is VHDL).

Both hold every parameter of an integer graph as a constant array, one word per weight
(whatever the ROM layout), as signed integers, with its depth, word length and exponent,
and the same arithmetic constants (`contract.constants`: every tensor's bits, exponent,
signedness, rounding, overflow and range, every op's shifts, offset, LUT depth and tie rule,
the bus and the cycle count), so software can run the same integer arithmetic. Both open
with the memory-image header comment, and both are read back by `read_c` / `read_vhdl`.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from toolchain.errors import UserError
from toolchain.export.contract import constants, identifier as _identifier
from toolchain.export.memory_files import MAGIC, read_tagged
from toolchain.fixedpoint.graph import IntegerGraph


def _c_type(bits: int) -> str:
    return next(f"int{n}_t" for n in (8, 16, 32, 64) if bits <= n)


def _comment(text: str) -> str:
    """One line of text safe inside a C or VHDL comment."""
    return " ".join(text.replace("*/", "* /").split())


VHDL_INTEGER = (-(1 << 31), (1 << 31) - 1)     # the range every VHDL tool's integer holds


def _vhdl_constant(name: str, value: int, comment: str) -> str:
    if not VHDL_INTEGER[0] <= value <= VHDL_INTEGER[1]:
        # e.g. the MIN / MAX of an accumulator wider than 32 bits: stated, but not as an integer
        return f"  -- constant {name} : integer := {value};  -- outside VHDL's 32-bit integer, so a comment"
    return f"  constant {name} : integer := {value};" + (f"  -- {_comment(comment)}" if comment else "")


def file_stem(name: str) -> str:
    """A name that is a valid C and VHDL identifier, for the files and the package."""
    return _identifier(name).lower()


def _rows(values: np.ndarray, per_line: int = 16) -> list[str]:
    flat = [str(int(v)) for v in values.ravel()]
    return [", ".join(flat[i:i + per_line]) for i in range(0, len(flat), per_line)]


def _notes(graph: IntegerGraph) -> dict[str, str]:
    return {name: graph.meta.get("param_notes", {}).get(name, "") for name in graph.params}


def c_header(graph: IntegerGraph, name: str, version: str) -> str:
    guard = f"{_identifier(name)}_H"
    lines = [f"/* {MAGIC}: {name} integer graph constants (toolchain {version}; generated, do not edit) */",
             f"#ifndef {guard}", f"#define {guard}", "", "#include <stdint.h>", "",
             "/* The integer graph, op by op (toolchain/fixedpoint/graph.py defines each op):"]
    lines += [f" *   {op.name}: {op.kind} {', '.join(op.inputs)} -> {op.output}"
              + (f" with {', '.join(f'{r}={p}' for r, p in op.params.items())}" if op.params else "") for op in graph.ops]
    lines += [" */", "", "/* The arithmetic (manifest.json's arithmetic section): formats of every tensor, a word w",
              " * standing for w * 2^-EXP; shifts are right shifts, a negative one shifts left. */"]
    # a negative value in parentheses, so that `a-X_MIN` cannot read as a decrement
    lines += [f"#define {n} {v if v >= 0 else f'({v})'}" + (f"  /* {_comment(c)} */" if c else "")
              for n, v, c in constants(graph)]
    for pname, param in graph.params.items():
        p = _identifier(pname)
        note = _notes(graph)[pname]
        lines += ["", f"/* {pname}: {param.words.size} x {param.format.bits} bits, {param.format}"
                  + (f"; {note}" if note else "") + " */",
                  f"#define {p}_DEPTH {param.words.size}", f"#define {p}_BITS {param.format.bits}",
                  f"#define {p}_EXP {param.format.exp}",
                  f"static const {_c_type(param.format.bits)} {p}[{param.words.size}] = {{"]
        lines += [f"    {row}," for row in _rows(param.words)]
        lines += ["};"]
    return "\n".join(lines + ["", f"#endif /* {guard} */", ""])


def vhdl_package(graph: IntegerGraph, name: str, version: str) -> str:
    package = _identifier(name).lower()
    lines = [f"-- {MAGIC}: {name} integer graph constants (toolchain {version}; generated, do not edit)",
             "library ieee;", "use ieee.numeric_std.all;", "", f"package {package} is",
             "  -- The arithmetic (manifest.json's arithmetic section): formats of every tensor, a word w",
             "  -- standing for w * 2**(-EXP); shifts are right shifts, a negative one shifts left."]
    lines += [_vhdl_constant(n, v, c) for n, v, c in constants(graph)]
    for pname, param in graph.params.items():
        p, f = _identifier(pname), param.format
        note = _notes(graph)[pname]
        lines += ["", f"  -- {pname}: {param.words.size} x {f.bits} bits, {f}" + (f"; {note}" if note else ""),
                  f"  constant {p}_DEPTH : natural := {param.words.size};",
                  f"  constant {p}_BITS : natural := {f.bits};",
                  f"  constant {p}_EXP : integer := {f.exp};",
                  f"  type {p.lower()}_words is array (0 to {param.words.size - 1}) of integer range {f.min_int} to {f.max_int};",
                  f"  constant {p} : {p.lower()}_words := ("]
        rows = _rows(param.words)
        lines += [f"    {row}{',' if i < len(rows) - 1 else ''}" for i, row in enumerate(rows)]
        lines += ["  );"]
    return "\n".join(lines + [f"end package {package};", ""])


def _parse_numbers(path: Path, text: str, start: int, body: str, depth: int, what: str) -> np.ndarray:
    line = text.count("\n", 0, start) + 1
    items = [item.strip() for item in body.replace("\n", " ").split(",") if item.strip()]
    try:
        values = np.asarray([int(item) for item in items], np.int64)
    except ValueError:
        bad = next(item for item in items if not re.fullmatch(r"-?\d+", item))
        raise UserError(f"{path}:{line}: {what}: {bad!r} is not an integer") from None
    if len(values) != depth:
        raise UserError(f"{path}:{line}: {what} holds {len(values)} words, declared {depth}")
    return values


def read_c(path: Path, param: str) -> np.ndarray:
    text = read_tagged(path, "/*")
    p = _identifier(param)
    match = re.search(rf"static const int\d+_t {p}\[(\d+)\] = \{{(.*?)\}};", text, re.S)
    if not match:
        raise UserError(f"{path}: no array {p} (truncated or edited?)")
    return _parse_numbers(path, text, match.start(), match.group(2), int(match.group(1)), p)


def read_vhdl(path: Path, param: str) -> np.ndarray:
    text = read_tagged(path, "--")
    p = _identifier(param)
    match = re.search(rf"array \(0 to (\d+)\) of integer range -?\d+ to -?\d+;\s*constant {p} : \w+ := \((.*?)\);",
                      text, re.S)
    if not match:
        raise UserError(f"{path}: no constant {p} (truncated or edited?)")
    return _parse_numbers(path, text, match.start(), match.group(2), int(match.group(1)) + 1, p)
