"""What the toolchain prints: every message one line, safe on a terminal, quoting files in short.

A file or folder name may hold a newline, a carriage return or a terminal escape code: printed
raw it could forge a line of its own (`gate passed` under a failed gate) or rewrite the screen.
`line` escapes every character that is not printable (as Python's repr does, `\\n`, `\\x1b`),
and every line the toolchain prints goes through it (`say`, and the CLI's error lines), so no
name or text from a user's file can start a line. `quote` shows something read from a user's
file (a label's kind, a cfg line) as a repr of at most `MOST` characters, so that a megabyte
of text in a file is never echoed whole, neither on the terminal nor in metrics.json.
"""

from __future__ import annotations

import sys

MOST = 60                       # characters of a user's file quoted in a message


def line(text) -> str:
    """`text` with every character that is not printable escaped: one line, whatever it holds."""
    text = str(text)
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def say(text, file=None) -> None:
    """Print one line of `text` (escaped) to `file` (standard output by default)."""
    print(line(text), file=file or sys.stdout, flush=file is sys.stderr)


def quote(value, most: int = MOST) -> str:
    """A repr of `value` for a message, cut to about `most` characters (with "..." when cut)."""
    if isinstance(value, str):
        return repr(value) if len(value) <= most else repr(value[:most]) + "..."
    text = repr(value)
    return line(text) if len(text) <= most else line(text[:most]) + "..."
