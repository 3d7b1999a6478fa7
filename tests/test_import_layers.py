"""Imports only go down: the package's parts form no circle, read from the source files.

`layer_imports` parses every module of `toolchain/` (no import is executed) and records, per
top-level part (`models`, `data`, `export`, the module `recipe`, ...), the other parts it
imports. A circle between parts means neither can be read or tested without the other.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "toolchain"


def part_of(module: str) -> str:
    """toolchain.models.darknet -> models; toolchain.recipe -> recipe; toolchain -> toolchain."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def layer_imports() -> dict[str, set[str]]:
    edges: dict[str, set[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        relative = path.relative_to(PACKAGE.parent).with_suffix("")
        source = part_of(".".join(relative.parts))
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "toolchain":
                targets = [node.module] if node.module != "toolchain" else [f"toolchain.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name.split(".")[0] == "toolchain"]
            else:
                continue
            edges.setdefault(source, set()).update(part_of(t) for t in targets if part_of(t) != source)
    return edges


def circle(edges: dict[str, set[str]]) -> list[str] | None:
    """One circle of the graph as a path [a, b, ..., a], or None."""
    state: dict[str, int] = {}

    def visit(node, path):
        state[node] = 1
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt, path + [nxt])
                if found:
                    return found
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state:
            found = visit(node, [node])
            if found:
                return found
    return None


def test_the_circle_finder_finds_a_circle_and_only_a_circle():
    assert circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert circle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_parts_of_the_package_form_no_circle():
    edges = layer_imports()
    assert {"models", "data", "export", "pipelines"} <= set(edges)     # the reader sees the package
    assert circle(edges) is None, circle(edges)


@pytest.mark.parametrize("low, high", [
    ("models", "data"), ("models", "evaluation"), ("data", "evaluation"), ("fixedpoint", "export"),
    ("hw", "export"), ("models", "train"), ("export", "pipelines"), ("compress", "pipelines"),
])
def test_a_lower_part_never_imports_a_higher_one(low, high):
    assert high not in layer_imports().get(low, set())
