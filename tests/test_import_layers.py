"""Imports only go down: every module of the package, read from the source files (nothing is run).

`module_imports` parses each module of `toolchain/` once and records every module it imports,
wherever the import stands (at the top or inside a function: both tie the two modules
together). On that graph: no circle between modules, of any length, and the layer order of
`LAYERS`, which names every part of the package: a module imports only from its own part,
from a part its part is allowed in the same layer, or from a lower layer.
"""

import ast
from functools import lru_cache
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "toolchain"

# Lowest first. Each part (a subpackage, or a module at the top of the package) with the parts
# of its own layer it may import; any part of a lower layer is allowed.
LAYERS = [
    ("core", {
        "toolchain": set(), "errors": set(), "messages": set(), "parallel": set(), "worker_signals": set(),
        "gate": set(), "yaml_lines": set(), "artifacts": {"errors"}, "recipe": {"errors", "yaml_lines"},
        "shipped_recipes": {"errors"}, "run_lock": {"artifacts", "errors"},
        "provenance": {"artifacts", "errors", "recipe"},
    }),
    # integer formats, graphs and their kernels: what every part below the stages computes with
    ("fixedpoint", {"fixedpoint": set()}),
    # what a model is, what data is, what is measured on images, how a score is counted, what the
    # hardware holds: none of the first four reads another's internals; the features of an image
    # read the image folder; the hardware builders lay out models and feature words; figures
    # draw images of the data
    ("parts", {
        "models": set(), "data": set(), "metrics": set(), "features": {"data"},
        "hw": {"models", "features"}, "plots": {"data"},
    }),
    # training scores its validation split with the evaluation stage
    ("stages", {"train": {"evaluation"}, "compress": set(), "export": set(), "evaluation": set()}),
    ("pipelines", {"pipelines": set()}),
    ("cli", {"cli": set(), "__main__": {"cli"}}),
]

# Crossings of the layers that are known and wait for a change of the source, each with why it
# is wrong; the test fails on any other (and on one of these once it is gone, so the list shrinks).
KNOWN_CROSSINGS: set[tuple[str, str]] = set()     # (importer, imported) the table allows for now: none


def part_of(module: str) -> str:
    """toolchain.models.darknet -> models; toolchain.recipe -> recipe; toolchain -> toolchain."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


@lru_cache(maxsize=None)
def module_imports(package_folder: Path = PACKAGE) -> dict[str, frozenset[str]]:
    """Every module of the package -> the package's modules it imports (each file parsed once)."""
    files = {}
    for path in sorted(package_folder.rglob("*.py")):
        parts = path.relative_to(package_folder.parent).with_suffix("").parts
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path

    def module_named(name: str) -> str:
        while name not in files:                 # toolchain.models.darknet.Section -> toolchain.models.darknet
            name = name.rpartition(".")[0]
        return name

    edges = {}
    for module, path in files.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:                   # from . import x, from ..data import y
                    above = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(above + ([base] if base else []))
                if base.split(".")[0] == "toolchain":
                    # `from toolchain.models import darknet` imports the module darknet
                    found.update(module_named(f"{base}.{a.name}" if f"{base}.{a.name}" in files else base)
                                 for a in node.names)
            elif isinstance(node, ast.Import):
                found.update(module_named(a.name) for a in node.names if a.name.split(".")[0] == "toolchain")
        edges[module] = frozenset(found - {module})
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


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """A circle through each group of modules that reach one another, so every tangle is named."""
    found, left = [], {node: set(targets) for node, targets in edges.items()}
    while (one := circle(left)) is not None:
        found.append(one)
        tangle = reachable_from(one[0], left) & {n for n in left if one[0] in reachable_from(n, left)}
        left = {node: targets - tangle for node, targets in left.items() if node not in tangle}
    return found


def reachable_from(start: str, edges: dict[str, set[str]]) -> set[str]:
    seen, todo = {start}, [start]
    while todo:
        for nxt in edges.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def crossings(edges: dict[str, set[str]], layers=LAYERS) -> list[str]:
    """Each import that goes up the layers, or sideways to a part not allowed, as 'a -> b (why)'."""
    level = {part: i for i, (_, parts) in enumerate(layers) for part in parts}
    allowed = {part: same for _, parts in layers for part, same in parts.items()}
    found = []
    for source, targets in sorted(edges.items()):
        here = part_of(source)
        if here not in level:
            found.append(f"{source}: its part {here!r} is in no layer")
            continue
        for target in sorted(targets):
            there = part_of(target)
            if there == here or level.get(there, len(layers)) < level[here] or there in allowed[here]:
                continue
            where = "in no layer" if there not in level else \
                f"layer {layers[level[there]][0]}" + (f", beside {here}" if level[there] == level[here] else "")
            found.append(f"{source} -> {target} ({there}: {where}; {here} is layer {layers[level[here]][0]})")
    return found


def short(module: str) -> str:
    return module.removeprefix("toolchain.").replace(".", "/")


def test_the_circle_finder_finds_a_circle_and_only_a_circle():
    assert circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert circle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None
    assert circles({"a": {"b"}, "b": {"a"}, "c": {"d", "a"}, "d": {"c"}, "e": {"a"}}) == [["a", "b", "a"],
                                                                                       ["c", "d", "c"]]


def test_the_layer_check_names_each_import_that_goes_up_or_sideways():
    layers = [("low", {"base": set()}), ("mid", {"x": set(), "y": {"x"}}), ("top", {"app": set()})]
    edges = {"toolchain.base": set(), "toolchain.x.a": {"toolchain.base", "toolchain.x.b"},
             "toolchain.x.b": {"toolchain.y.c"},                 # sideways, not allowed
             "toolchain.y.c": {"toolchain.x.a"},                 # sideways, allowed
             "toolchain.base.d": {"toolchain.app"},              # up
             "toolchain.app": {"toolchain.y.c", "toolchain.base", "toolchain.z"},     # z: in no layer
             "toolchain.w": set()}
    assert crossings(edges, layers) == [
        "toolchain.app -> toolchain.z (z: in no layer; app is layer top)",
        "toolchain.base.d -> toolchain.app (app: layer top; base is layer low)",
        "toolchain.w: its part 'w' is in no layer",
        "toolchain.x.b -> toolchain.y.c (y: layer mid, beside x; x is layer mid)",
    ]
    assert crossings({"toolchain.x.b": {"toolchain.base"}, "toolchain.y.c": {"toolchain.x.a"}}, layers) == []


def test_the_reader_sees_every_kind_of_import(tmp_path):
    package = tmp_path / "toolchain"
    for name, text in {"__init__.py": "", "errors.py": "", "models/__init__.py": "", "models/cfg.py": "",
                       "data/__init__.py": "from . import boxes\n",
                       "data/boxes.py": "import os\nfrom toolchain.models import cfg\n"
                                        "def late():\n    from ..errors import UserError\n"
                                        "    import toolchain.models.cfg.Section\n"
                                        "    from toolchain import errors, __version__\n"}.items():
        (package / name).parent.mkdir(parents=True, exist_ok=True)
        (package / name).write_text(text)
    edges = module_imports(package)
    assert edges["toolchain.data.boxes"] == {"toolchain.models.cfg", "toolchain.errors", "toolchain"}
    assert edges["toolchain.data"] == {"toolchain.data.boxes"} and edges["toolchain.models.cfg"] == set()


def test_the_package_is_read_once():
    edges = module_imports()
    assert module_imports() is edges
    assert {"toolchain.models.darknet", "toolchain.data.anchors", "toolchain.pipelines", "toolchain.cli"} <= set(edges)


def part_imports() -> dict[str, set[str]]:
    parts: dict[str, set[str]] = {}
    for source, targets in module_imports().items():
        parts.setdefault(part_of(source), set()).update(part_of(t) for t in targets if part_of(t) != part_of(source))
    return parts


def test_the_parts_of_the_package_form_no_circle():
    edges = part_imports()
    assert {"models", "data", "export", "pipelines"} <= set(edges)     # the reader sees the package
    assert circle(edges) is None, circle(edges)


@pytest.mark.parametrize("low, high", [
    ("models", "data"), ("models", "evaluation"), ("data", "evaluation"), ("fixedpoint", "export"),
    ("hw", "export"), ("models", "train"), ("export", "pipelines"), ("compress", "pipelines"),
])
def test_a_lower_part_never_imports_a_higher_one(low, high):
    assert high not in part_imports().get(low, set())


def test_no_module_imports_itself_round_a_circle():
    found = circles(module_imports())
    assert not found, "import circles: " + "; ".join(" -> ".join(map(short, one)) for one in found)


def test_every_import_goes_down_the_layers():
    edges = module_imports()
    found = crossings({source: targets - {b for a, b in KNOWN_CROSSINGS if a == source}
                       for source, targets in edges.items()})
    gone = sorted(f"{a} -> {b}" for a, b in KNOWN_CROSSINGS if b not in edges.get(a, ()))
    assert not found, "imports against the layers: " + "; ".join(found)
    assert not gone, f"known crossings no longer in the source (strike them from KNOWN_CROSSINGS): {gone}"
