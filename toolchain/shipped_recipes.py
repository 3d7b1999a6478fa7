"""The recipes that ship with the toolchain: where they are, their names, and a RECIPE argument as a file.

In an installed wheel the recipes are package data, `toolchain/recipes/` (with the Darknet cfg
they name, `cfg/yolov3-tiny.cfg`, and every `base:` beside them, so the relative paths inside
them resolve there too); in a source checkout or an editable install they are the repository's
`recipes/` folder, beside the package. Every command that takes a recipe takes a file or a
shipped recipe's name, its file name without `.yaml` (`toolchain run chaincode-mlp`, as
Ultralytics takes its configs): a file of that name wins; a bare name that is not a file is
looked up here; anything else stays a path, whose reading error names it as before.
"""

from __future__ import annotations

import difflib
from pathlib import Path

from toolchain.errors import UserError

PACKAGE = Path(__file__).resolve().parent
SUFFIX = ".yaml"


def folder() -> Path:
    """Where the shipped recipes are: inside the package once installed, else the checkout's `recipes/`."""
    installed = PACKAGE / "recipes"
    return installed if installed.is_dir() else PACKAGE.parent / "recipes"


def names() -> list[str]:
    """The shipped recipes' names, sorted."""
    return sorted(path.stem for path in folder().glob("*" + SUFFIX))


def path_of(name: str) -> Path:
    """The file of the shipped recipe `name`."""
    return folder() / (name + SUFFIX)


def is_name(text: str) -> bool:
    """Whether a RECIPE argument reads as a recipe's name rather than a path: no folder, no suffix."""
    path = Path(text)
    return bool(text) and path.name == text and not path.suffix and text not in (".", "..")


def resolve(text: str) -> Path:
    """The recipe file a RECIPE argument means (see the module text); an unknown name is a UserError."""
    path = Path(text)
    if not is_name(text) or _is_file(path):
        return path
    shipped = names()
    if text in shipped:
        return path_of(text)
    close = difflib.get_close_matches(text, shipped, n=1)
    hint = f"; did you mean {close[0]}?" if close else ""
    raise UserError(f"{text}: no such recipe file, nor a shipped recipe of that name (shipped: "
                    f"{', '.join(shipped) or 'none'}){hint}")


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except (OSError, ValueError):       # a name the system cannot look up (a NUL byte, too long)
        return False


def description(path: Path) -> str:
    """A recipe's one-line description: the first sentence of its leading comment, up to the
    line that ends it ('' without a comment)."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return ""
    words = []
    for line in lines:
        text = line.lstrip("#").strip()
        if not line.startswith("#") or not text:
            break
        words.append(text)
        if text.endswith("."):
            break
    return " ".join(words)
