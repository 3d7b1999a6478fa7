"""The fixed text of the generated Verilog, VHDL and C files, and the one filler that completes it.

Each other file in this folder is a generated file, or a piece of one, as a hardware engineer
reads it, with `@@NAME@@` (upper-case letters, digits and `_`) where its writer puts what the
integer graph decides: a word length, a name, or lines a loop makes (one per parameter, per
op, per format). `@@` means nothing in Verilog, VHDL or C, so a placeholder never collides
with the code around it, as `{}` (Verilog's concatenation, C's braces) would with
`str.format`. The files are package data, read with `importlib.resources`, so an installed
wheel finds them as the source tree does.

`fill(name, values)` refuses a placeholder without a value, a value without a placeholder and
a stray `@@`: a template and the code that fills it cannot drift apart unnoticed.
"""

from __future__ import annotations

import re
from functools import lru_cache
from importlib import resources

PLACEHOLDER = re.compile(r"@@([A-Z][A-Z0-9_]*)@@")


class TemplateMismatch(ValueError):
    """A template and the values given for it do not match (a fault of the toolchain, not the user's)."""


@lru_cache(maxsize=None)
def text(name: str) -> str:
    """The template `name` (a file of this folder) as it is stored."""
    return resources.files(__name__).joinpath(name).read_text(encoding="utf-8")


def names() -> list[str]:
    """Every template of this folder."""
    return sorted(entry.name for entry in resources.files(__name__).iterdir()
                  if entry.is_file() and not entry.name.startswith(("_", ".")))


def placeholders(name: str) -> set[str]:
    """The placeholder names of the template `name`."""
    return set(PLACEHOLDER.findall(text(name)))


def fill(name: str, values: dict[str, object]) -> str:
    """The template `name` with every `@@KEY@@` replaced by `str(values[KEY])`."""
    return fill_text(text(name), values, f"template {name}")


def fill_text(template: str, values: dict[str, object], what: str = "template") -> str:
    """`template` with every `@@KEY@@` replaced by `str(values[KEY])`; `what` names it in a refusal."""
    bare = PLACEHOLDER.sub("", template)
    stray = bare.find("@@")
    if stray >= 0:
        raise TemplateMismatch(f"{what}: a stray '@@' on line {bare.count(chr(10), 0, stray) + 1} "
                               "(a placeholder is @@UPPER_CASE@@)")
    wanted = set(PLACEHOLDER.findall(template))
    missing = sorted(wanted - set(values))
    if missing:
        raise TemplateMismatch(f"{what}: no value for {', '.join(f'@@{key}@@' for key in missing)}")
    unused = sorted(set(values) - wanted)
    if unused:
        raise TemplateMismatch(f"{what}: no placeholder for the value(s) {', '.join(unused)}")
    return PLACEHOLDER.sub(lambda match: str(values[match.group(1)]), template)
