"""C header (MicroBlaze / HLS side) and VHDL package (the paper's hardware is VHDL).

Both hold every parameter of an integer graph as a constant array, one word per weight
(whatever the ROM layout), as signed integers, with its depth, word length and exponent,
and the same arithmetic constants (`contract.constants`: every tensor's bits, exponent,
signedness, rounding, overflow and range, every op's shifts, offset, LUT depth and tie rule,
the bus and the cycle count), so software can run the same integer arithmetic. Both open
with the memory-image header comment, and both are read back by `read_c` / `read_vhdl`.
Their fixed text is `templates/graph_constants.h` and `templates/graph_constants_pkg.vhd`, with
one `templates/graph_constants_array.*` per parameter; the lines made per constant, per op and
per row of words are made here.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from toolchain.errors import UserError
from toolchain.export import templates
from toolchain.export.contract import constants
from toolchain.fixedpoint.ops.spec import identifier as _identifier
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


def _decimal(values: np.ndarray) -> list[str]:
    """Each word as decimal text, without a Python call per word where the words are narrow:
    the text of every value in their range is made once and looked up (a CNN's 8-bit weights
    are millions of words over 256 values)."""
    flat = np.asarray(values).ravel()
    if flat.size > 1 << 16:
        low, high = int(flat.min()), int(flat.max())
        if high - low < 1 << 16:
            table = np.array([str(v) for v in range(low, high + 1)], dtype=object)
            return table[flat.astype(np.int64) - low].tolist()
    return list(map(str, flat.tolist()))


def _rows(values: np.ndarray, per_line: int = 16) -> list[str]:
    """The words as decimal text, `per_line` to a row."""
    flat = _decimal(values)
    return [", ".join(flat[i:i + per_line]) for i in range(0, len(flat), per_line)]


def _notes(graph: IntegerGraph) -> dict[str, str]:
    return {name: graph.meta.get("param_notes", {}).get(name, "") for name in graph.params}


def _array_values(pname: str, param, note: str) -> dict:
    """What the array templates state of one parameter (its rows are filled by the caller)."""
    p, f = _identifier(pname), param.format
    return {"PARAM": pname, "ID": p, "DEPTH": param.words.size, "BITS": f.bits, "EXP": f.exp, "FORMAT": f,
            "NOTE": f"; {note}" if note else ""}


def c_header(graph: IntegerGraph, name: str, version: str) -> str:
    """`templates/graph_constants.h` filled from the graph: a #define per constant, an array per parameter."""
    # a negative value in parentheses, so that `a-X_MIN` cannot read as a decrement
    declarations = [f"#define {n} {v if v >= 0 else f'({v})'}" + (f"  /* {_comment(c)} */" if c else "")
                    for n, v, c in constants(graph)]
    notes = _notes(graph)
    arrays = []
    for pname, param in graph.params.items():
        values = {**_array_values(pname, param, notes[pname]), "C_TYPE": _c_type(param.format.bits),
                  "ROWS": "\n".join(f"    {row}," for row in _rows(param.words))}
        arrays += ["", templates.fill("graph_constants_array.h", values).removesuffix("\n")]
    op_lines = [f" *   {op.name}: {op.kind} {', '.join(op.inputs)} -> {op.output}"
                + (f" with {', '.join(f'{r}={p}' for r, p in op.params.items())}" if op.params else "")
                for op in graph.ops]
    return templates.fill("graph_constants.h", {"MAGIC": MAGIC, "NAME": name, "VERSION": version,
                                                "GUARD": f"{_identifier(name)}_H", "OP_LINES": "\n".join(op_lines),
                                                "DECLARATIONS": "\n".join(declarations),
                                                "ONLY": f"{_identifier(name)}_CONSTANTS_ONLY",
                                                "ARRAYS": "\n".join(arrays[1:])})


def vhdl_package(graph: IntegerGraph, name: str, version: str) -> str:
    """`templates/graph_constants_pkg.vhd` filled from the graph: a constant per number, an array per parameter."""
    declarations = [_vhdl_constant(n, v, c) for n, v, c in constants(graph)]
    notes = _notes(graph)
    for pname, param in graph.params.items():
        rows = _rows(param.words)
        values = {**_array_values(pname, param, notes[pname]), "LOWER_ID": _identifier(pname).lower(),
                  "LAST": param.words.size - 1, "MIN": param.format.min_int, "MAX": param.format.max_int,
                  "ROWS": "\n".join(f"    {row}{',' if i < len(rows) - 1 else ''}" for i, row in enumerate(rows))}
        declarations += ["", templates.fill("graph_constants_array.vhd", values).removesuffix("\n")]
    return templates.fill("graph_constants_pkg.vhd", {"MAGIC": MAGIC, "NAME": name, "VERSION": version,
                                                      "PACKAGE": _identifier(name).lower(),
                                                      "DECLARATIONS": "\n".join(declarations)})


def _parse_numbers(path: Path, text: str, start: int, body_start: int, body: str, depth: int,
                   what: str) -> np.ndarray:
    """The comma-separated integers of an array body (a trailing comma allowed); `start` is where
    the array's declaration begins in `text`, `body_start` where its body does (for line numbers)."""
    items = body.split(",")
    if items and not items[-1].strip():
        items.pop()                                # the C rows' trailing comma
    try:
        values = np.array(list(map(int, items)), np.int64)
    except (ValueError, OverflowError):            # an empty, malformed or too large item: find and name it
        values = _parse_slowly(path, text, body_start, body, what)
    if len(values) != depth:
        line = text.count("\n", 0, start) + 1
        raise UserError(f"{path}:{line}: {what} holds {len(values)} words, declared {depth}")
    return values


def _parse_slowly(path: Path, text: str, body_start: int, body: str, what: str) -> np.ndarray:
    """Item by item, as `int` reads them: empty items are skipped (as they always were); the first
    bad one is named with its own line."""
    values, position = [], 0
    for raw in body.split(","):
        item = raw.strip()
        if item:
            try:
                value = int(item)
                problem = None if -(1 << 63) <= value < 1 << 63 else "does not fit 64 bits"
            except ValueError:
                problem = "is not an integer"
            if problem:
                line = text.count("\n", 0, body_start + position + len(raw) - len(raw.lstrip())) + 1
                raise UserError(f"{path}:{line}: {what}: {item!r} {problem}")
            values.append(value)
        position += len(raw) + 1
    return np.asarray(values, np.int64)


def read_c(path: Path, param: str) -> np.ndarray:
    text = read_tagged(path, "/*")
    p = _identifier(param)
    match = re.search(rf"static const int\d+_t {p}\[(\d+)\] = \{{", text)
    end = text.find("};", match.end()) if match else -1       # str.find: a regex scan of megabytes is slow
    if end < 0:
        raise UserError(f"{path}: no array {p} (truncated or edited?)")
    return _parse_numbers(path, text, match.start(), match.end(), text[match.end():end], int(match.group(1)), p)


def read_vhdl(path: Path, param: str) -> np.ndarray:
    text = read_tagged(path, "--")
    p = _identifier(param)
    match = re.search(rf"array \(0 to (\d+)\) of integer range -?\d+ to -?\d+;\s*constant {p} : \w+ := \(", text)
    end = text.find(");", match.end()) if match else -1
    if end < 0:
        raise UserError(f"{path}: no constant {p} (truncated or edited?)")
    return _parse_numbers(path, text, match.start(), match.end(), text[match.end():end], int(match.group(1)) + 1, p)
