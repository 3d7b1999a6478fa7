"""`weights.bin`: every parameter's words in one binary file, for a CNN too big for text ROMs.

A YOLO graph holds millions of weight words; as hex ROM images or C arrays they are tens of
megabytes to write, parse and diff. This file holds them as the accelerator's loader wants
them: each parameter's words back to back as little-endian two's complement integers of the
narrowest byte width that holds its bits (1, 2, 4 or 8 bytes: a 12-bit word takes 2), each
parameter starting at an offset that is a multiple of `ALIGN` (16) bytes, zero bytes between.
The file carries no header; its index (what `write` returns, kept in the manifest) says per
parameter where it sits and what it holds:

    name        the parameter
    offset      its first byte
    bytes       its length in bytes (words * word_bytes)
    word_bytes  the width of one word (1, 2, 4 or 8)
    words       how many words
    bits        the word length (the words lie in its range: sign-extended when signed)
    signed      two's complement (True) or plain binary (False)
    sha256      of its bytes (hex), so an edit of the file is caught parameter by parameter

`read` checks the entry, the file's length, the sha256 and every word's range, and names the
file and the byte offset in a one-line `UserError` when one fails. Byte ranges in messages are
inclusive; "ends at byte N" means the file holds bytes 0..N-1.
"""

from __future__ import annotations

import hashlib
import os
from collections import Counter
from pathlib import Path

import numpy as np

from toolchain import artifacts
from toolchain.errors import UserError

ALIGN = 16
WIDTHS = (1, 2, 4, 8)
KEYS = {"name": str, "offset": int, "bytes": int, "word_bytes": int, "words": int, "bits": int, "signed": bool,
        "sha256": str}


def word_bytes(bits: int) -> int:
    """The narrowest width in bytes holding a word of `bits`."""
    return next(n for n in WIDTHS if bits <= 8 * n)


def word_range(bits: int, signed: bool) -> tuple[int, int]:
    return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)


def _max_bits(signed: bool) -> int:
    return 64 if signed else 63          # words are int64: an unsigned word has at most 63 bits


def _dtype(width: int, signed: bool) -> np.dtype:
    return np.dtype(f"<{'i' if signed else 'u'}{width}")


def _encode(name: str, words: np.ndarray, bits: int, signed: bool) -> bytes:
    """One parameter's bytes; a ValueError for a shape, type or word the file cannot hold."""
    words = np.asarray(words)
    if words.ndim != 1 or not (words.dtype.kind in "iu" or words.size == 0):
        raise ValueError(f"parameter {name}: words must be a 1-D integer array, not {words.dtype} of shape "
                         f"{list(words.shape)}")
    if isinstance(bits, bool) or not isinstance(bits, (int, np.integer)) or not 1 <= bits <= _max_bits(signed):
        raise ValueError(f"parameter {name}: bits {bits!r} is outside 1..{_max_bits(signed)}")
    low, high = word_range(int(bits), signed)
    words = words.astype(np.int64)
    outside = np.flatnonzero((words < low) | (words > high))
    if outside.size:
        raise ValueError(f"parameter {name}: word {outside[0]} is {words[outside[0]]}, outside the "
                         f"{bits}-bit {'signed' if signed else 'unsigned'} range {low}..{high}")
    return words.astype(_dtype(word_bytes(int(bits)), signed)).tobytes()


def write(path: Path, entries: list[tuple[str, np.ndarray, int, bool]]) -> list[dict]:
    """Write (name, words, bits, signed) parameters into one file, atomically; return its index."""
    names = [entry[0] for entry in entries]
    duplicates = sorted(n for n, count in Counter(names).items() if count > 1)
    if duplicates:
        raise ValueError(f"parameters {duplicates} appear more than once")
    parts, index, offset = [], [], 0
    for name, words, bits, signed in entries:
        data = _encode(name, words, bits, bool(signed))
        padding = -offset % ALIGN
        parts += [bytes(padding), data]
        offset += padding
        index.append({"name": name, "offset": offset, "bytes": len(data), "word_bytes": word_bytes(int(bits)),
                      "words": len(data) // word_bytes(int(bits)), "bits": int(bits), "signed": bool(signed),
                      "sha256": hashlib.sha256(data).hexdigest()})
        offset += len(data)
    artifacts.write_bytes(Path(path), b"".join(parts))
    return index


def _entry_problem(entry) -> str | None:
    """What makes an index entry unusable, or None."""
    if not isinstance(entry, dict):
        return f"is {type(entry).__name__}, not an object"
    for key, kind in KEYS.items():
        if key not in entry:
            return f"has no {key!r}"
        value = entry[key]
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            return f"{key!r} is {value!r}, not {'true/false' if kind is bool else kind.__name__}"
        if kind is int and value < 0:
            return f"{key!r} is {value}, below 0"
    if not 1 <= entry["bits"] <= _max_bits(entry["signed"]):
        return f"'bits' is {entry['bits']}, outside 1..{_max_bits(entry['signed'])}"
    if entry["word_bytes"] != word_bytes(entry["bits"]):
        return f"'word_bytes' is {entry['word_bytes']}, but {entry['bits']}-bit words take {word_bytes(entry['bits'])}"
    if entry["bytes"] != entry["words"] * entry["word_bytes"]:
        return f"'bytes' is {entry['bytes']}, not words x word_bytes = {entry['words'] * entry['word_bytes']}"
    if len(entry["sha256"]) != 64 or any(c not in "0123456789abcdef" for c in entry["sha256"]):
        return f"'sha256' is {entry['sha256']!r}, not 64 hex digits"
    return None


def _read_span(path: Path, name: str, start: int, length: int) -> bytes:
    """Bytes start..start+length-1 of the file, refusing a file too short to hold them before reading."""
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if start + length > size:       # an edited index may claim terabytes: never allocate them
                raise UserError(f"{path}: ends at byte {size}, parameter {name} needs bytes {start}..{start + length - 1} "
                                f"(truncated?)")
            f.seek(start)
            data = f.read(length)
    except FileNotFoundError:
        raise UserError(f"{path}: missing (the manifest lists it)") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc}") from None
    if len(data) != length:
        raise UserError(f"{path}: ends before byte {start + length}, parameter {name} needs bytes "
                        f"{start}..{start + length - 1} (truncated while read?)")
    return data


def read(path: Path, entry: dict) -> np.ndarray:
    """One parameter's words (1-D int64) from the file, checked against its index entry."""
    problem = _entry_problem(entry)
    if problem:
        label = entry.get("name") if isinstance(entry, dict) and isinstance(entry.get("name"), str) else "?"
        raise UserError(f"{path}: index entry of parameter {label} {problem} (edited manifest?)")
    name, start, length, width = entry["name"], entry["offset"], entry["bytes"], entry["word_bytes"]
    data = _read_span(path, name, start, length)
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise UserError(f"{path}: bytes {start}..{start + length - 1} (parameter {name}) differ from the index's "
                        f"sha256 (edited after export?)")
    words = np.frombuffer(data, _dtype(width, entry["signed"])).astype(np.int64)
    low, high = word_range(entry["bits"], entry["signed"])
    outside = np.flatnonzero((words < low) | (words > high))
    if outside.size:
        first = int(outside[0])
        raise UserError(f"{path}: byte {start + first * width}: word {first} of parameter {name} is {words[first]}, "
                        f"outside the {entry['bits']}-bit {'signed' if entry['signed'] else 'unsigned'} range "
                        f"{low}..{high}")
    return words
