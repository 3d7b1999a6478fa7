"""ROM images in the three memory-file formats FPGA tools load, written and read back.

Words are bit patterns (two's complement `v & (2^bits - 1)`) in exactly ceil(width/4)
lower-case hex digits. Each file opens with a comment line that names this format and its
version, so a reader refuses a file from another tool or an older toolchain.

    Xilinx COE   ; header
                 memory_initialization_radix=16;
                 memory_initialization_vector=
                 0ab,
                 ...
                 7ff;                    the last word ends with ';'
    Verilog MEM  // header               one word per line, for $readmemh; `@addr` allowed
    Intel MIF    -- header
                 WIDTH=12; DEPTH=512; ADDRESS_RADIX=UNS; DATA_RADIX=HEX;
                 CONTENT BEGIN
                     0 : 0ab;
                 END;

Readers check the syntax, the word count and each word's width, and report a problem as
`file:line: what is wrong`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from toolchain import artifacts
from toolchain.errors import UserError

MAGIC = "toolchain memory image v1"
FORMATS = ("coe", "mem", "mif")


@dataclass
class Image:
    name: str
    width: int                  # bits per word
    words: list[int]            # bit patterns, 0 <= word < 2^width
    note: str = ""              # what the image holds (format, layout), for the header

    @property
    def digits(self) -> int:
        return (self.width + 3) // 4

    def header(self) -> str:
        return f"{MAGIC}: {self.name}, {len(self.words)} x {self.width} bits" + (f", {self.note}" if self.note else "")


def _hex(image: Image, word: int) -> str:
    if not 0 <= word < 1 << image.width:
        raise ValueError(f"{image.name}: word {word} does not fit {image.width} bits")
    return f"{word:0{image.digits}x}"


def render(image: Image, kind: str) -> str:
    if kind == "coe":
        body = ",\n".join(_hex(image, w) for w in image.words)
        return f"; {image.header()}\nmemory_initialization_radix=16;\nmemory_initialization_vector=\n{body};\n"
    if kind == "mem":
        return f"// {image.header()}\n" + "".join(_hex(image, w) + "\n" for w in image.words)
    if kind == "mif":
        lines = [f"-- {image.header()}", f"WIDTH={image.width};", f"DEPTH={len(image.words)};",
                 "ADDRESS_RADIX=UNS;", "DATA_RADIX=HEX;", "CONTENT BEGIN"]
        lines += [f"    {address} : {_hex(image, w)};" for address, w in enumerate(image.words)]
        return "\n".join(lines + ["END;"]) + "\n"
    raise ValueError(f"unknown memory format {kind!r}")


def write(image: Image, path: Path, kind: str) -> None:
    artifacts.write_text(path, render(image, kind))


def read(path: Path, kind: str, width: int, depth: int) -> list[int]:
    """The words of a memory file, which must hold `depth` words of `width` bits."""
    path = Path(path)
    lines = read_tagged(path, {"coe": ";", "mem": "//", "mif": "--"}[kind]).splitlines()
    words = {"coe": _read_coe, "mem": _read_mem, "mif": _read_mif}[kind](path, lines, width)
    if len(words) != depth:
        raise UserError(f"{path}:{len(lines)}: holds {len(words)} words, the manifest says {depth} (truncated?)")
    return words


def read_tagged(path: Path, comment: str) -> str:
    """The text of a file this toolchain wrote: ASCII, opening with the `MAGIC` header comment."""
    try:
        text = Path(path).read_text(encoding="ascii")
    except FileNotFoundError:
        raise UserError(f"{path}: missing (the manifest lists it)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read: {exc}") from None
    if not text.startswith(f"{comment} {MAGIC}"):
        raise UserError(f"{path}:1: not a {MAGIC.rsplit(' ', 1)[0]} file of version 1 "
                        f"(expected the header comment '{comment} {MAGIC}: ...')")
    return text


def _word(path: Path, number: int, text: str, width: int) -> int:
    digits = (width + 3) // 4
    if not re.fullmatch(r"[0-9a-fA-F]+", text):
        raise UserError(f"{path}:{number}: {text!r} is not a hex word")
    if len(text) != digits:
        raise UserError(f"{path}:{number}: word {text!r} has {len(text)} hex digits, expected {digits} for {width} bits")
    value = int(text, 16)
    if value >= 1 << width:
        raise UserError(f"{path}:{number}: word {text!r} does not fit {width} bits")
    return value


def _strip(line: str, comment: str) -> str:
    return line.split(comment, 1)[0].strip()


def _read_coe(path: Path, lines: list[str], width: int) -> list[int]:
    words, state = [], "radix"
    for number, raw in enumerate(lines, 1):
        line = raw.strip()
        if not line or line.startswith(";"):          # blank or a comment line
            continue
        if state == "ended":
            raise UserError(f"{path}:{number}: text after the vector's closing ';' (a stray ';' truncates a COE vector)")
        key = line.replace(" ", "").lower()
        if state == "radix":
            if key != "memory_initialization_radix=16;":
                raise UserError(f"{path}:{number}: expected 'memory_initialization_radix=16;'")
            state = "start"
            continue
        if state == "start":
            if not key.startswith("memory_initialization_vector="):
                raise UserError(f"{path}:{number}: expected 'memory_initialization_vector='")
            state, line = "vector", line.split("=", 1)[1].strip()
            if not line:
                continue
        body, semicolon, rest = line.partition(";")
        if rest.strip():
            raise UserError(f"{path}:{number}: text after ';' in the vector")
        for item in filter(None, (part.strip() for part in body.split(","))):
            words.append(_word(path, number, item, width))
        if semicolon:
            state = "ended"
        elif not body.rstrip().endswith(","):
            raise UserError(f"{path}:{number}: a word must end with ',' or, the last one, with ';'")
    if state != "ended":
        raise UserError(f"{path}:{len(lines)}: the vector does not end with ';' (truncated?)")
    return words


def _read_mem(path: Path, lines: list[str], width: int) -> list[int]:
    words, address = {}, 0
    for number, raw in enumerate(lines, 1):
        for item in _strip(raw, "//").split():
            if item.startswith("@"):
                try:
                    address = int(item[1:], 16)
                except ValueError:
                    raise UserError(f"{path}:{number}: {item!r} is not an address") from None
                continue
            if address in words:
                raise UserError(f"{path}:{number}: address {address} is written twice")
            words[address] = _word(path, number, item, width)
            address += 1
    if sorted(words) != list(range(len(words))):
        first_gap = next(a for a in range(len(words) + 1) if a not in words)
        raise UserError(f"{path}: no word at address {first_gap}")
    return [words[a] for a in range(len(words))]


def _read_mif(path: Path, lines: list[str], width: int) -> list[int]:
    settings, words, state = {}, {}, "header"
    for number, raw in enumerate(lines, 1):
        line = _strip(raw, "--")
        if not line:
            continue
        if state == "header":
            if line.upper().replace(" ", "") == "CONTENTBEGIN":
                state = "content"
                continue
            match = re.fullmatch(r"(\w+)\s*=\s*(\w+)\s*;", line)
            if not match:
                raise UserError(f"{path}:{number}: expected 'KEY=VALUE;' or 'CONTENT BEGIN'")
            settings[match.group(1).upper()] = match.group(2).upper()
        elif state == "content":
            if line.upper().replace(" ", "") == "END;":
                state = "end"
                continue
            match = re.fullmatch(r"(\d+)\s*:\s*(\w+)\s*;", line)
            if not match:
                raise UserError(f"{path}:{number}: expected 'address : word;' or 'END;'")
            address = int(match.group(1))
            if address in words:
                raise UserError(f"{path}:{number}: address {address} is written twice")
            words[address] = _word(path, number, match.group(2), width)
        else:
            raise UserError(f"{path}:{number}: text after 'END;'")
    want = {"WIDTH": str(width), "ADDRESS_RADIX": "UNS", "DATA_RADIX": "HEX"}
    for key, value in want.items():
        if settings.get(key) != value:
            raise UserError(f"{path}: {key}={settings.get(key)} in the header, expected {value}")
    if state != "end":
        raise UserError(f"{path}:{len(lines)}: no 'END;' (truncated?)")
    depth = int(settings.get("DEPTH", "-1")) if settings.get("DEPTH", "").isdigit() else -1
    if depth != len(words) or sorted(words) != list(range(len(words))):
        raise UserError(f"{path}: DEPTH={settings.get('DEPTH')} but addresses 0..{len(words) - 1} hold "
                        f"{len(words)} words")
    return [words[a] for a in range(len(words))]
