"""Recipes: load a YAML recipe, apply `key.sub=value` overrides, check it against its schema.

A schema is a tree of `Section`s whose leaves are `Key`s (type, default, allowed values, what
the key means). A recipe may start from another with `base: other.yaml` (relative to it)
and set only the keys it changes. Checking collects every problem before it reports, each as
`file:line: key.path: what is wrong`, so a user mends a recipe in one pass. Keys a recipe
leaves out take the schema's default; a key the schema does not know is an error with a
did-you-mean; a schema's `rules` check what single keys cannot (a split that leaves a split
empty, input bits too narrow for the codes). YAML is read with `yaml.safe_load` only, and an
override's value is parsed the same safe way, then must match the key's type.

A recipe file is not trusted either: a `base:` must name a .yaml / .yml file, a file whose
aliases expand past `MAX_VALUES` values is refused before it is built, messages quote at most
`QUOTE` characters of anything read from a file (escaped), and at most `MOST_PROBLEMS`
problems are listed per recipe.
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any, Iterator, Mapping

import yaml

from toolchain.errors import UserError
from toolchain.yaml_lines import key_lines

MAX_VALUES = 100_000       # values a recipe may expand to through YAML aliases (a "billion laughs" file has 10^9)
NOT_ADDED = object()       # Recipe.before of a path that is not a key added after the toolchain's first stage records
QUOTE = 60                 # characters of a value read from a file that a message quotes
MOST_PROBLEMS = 30         # problems listed for one recipe; the rest are counted


def quote(value) -> str:
    """A short, escaped rendering of a value read from a user's file, safe to put in a one-line message."""
    text = repr(value)
    return text if len(text) <= QUOTE else text[:QUOTE - 3] + "..."


class Key:
    """One recipe key: its type, default value, allowed values and meaning.

    `kind` is int, float, bool, str or list (then `of` is the element type and `length`
    an exact length or a (min, max) pair). `nullable` admits `null`. A float key accepts an
    int and a numeric string such as `1e-3` (which YAML 1.1 reads as a string). A key added
    to a schema after stages were already recorded without it names in `before` the value that
    gives what the toolchain did before it existed, so those records stay valid at that value
    (provenance.py).
    """

    def __init__(self, kind, default, doc: str, *, of=None, length=None, choices=None,
                 low=None, high=None, nullable: bool = False, before=NOT_ADDED):
        self.kind, self.default, self.doc = kind, default, doc
        self.of, self.length, self.choices = of, length, choices
        self.low, self.high, self.nullable = low, high, nullable
        self.before = before

    def check(self, value: Any) -> tuple[Any, str | None]:
        """Return (value coerced to the key's type, None) or (None, what is wrong)."""
        if value is None:
            return (None, None) if self.nullable else (None, f"must not be null ({self._what()})")
        if self.kind is list:
            if not isinstance(value, (list, tuple)):
                return None, f"expected a list of {self.of.__name__}, got {quote(value)}"
            if self.length is not None:
                lo, hi = self.length if isinstance(self.length, tuple) else (self.length,) * 2
                if not lo <= len(value) <= hi:
                    want = f"{lo}" if lo == hi else f"{lo} to {hi}"
                    return None, f"expected {want} items, got {len(value)}"
            items = []
            for i, item in enumerate(value):
                item, problem = _scalar(self.of, item, self.choices, self.low, self.high)
                if problem:
                    return None, f"item {i}: {problem}"
                items.append(item)
            return items, None
        return _scalar(self.kind, value, self.choices, self.low, self.high)

    def _what(self) -> str:
        if self.kind is list:
            return f"a list of {self.of.__name__}"
        return f"one of {', '.join(map(str, self.choices))}" if self.choices else f"a {self.kind.__name__}"


def _scalar(kind, value, choices, low, high) -> tuple[Any, str | None]:
    if kind is float and isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            return None, f"expected a number, got {quote(value)}"
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if kind is float and isinstance(value, float) and not math.isfinite(value):
        return None, f"expected a finite number, got {quote(value)}"
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        return None, f"expected {_article(kind)}, got {quote(value)}"
    if choices is not None and value not in choices:
        close = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        return None, f"expected one of {', '.join(map(str, choices))}, got {quote(value)}{hint}"
    if low is not None and value < low:
        return None, f"must be at least {low}, got {quote(value)}"
    if high is not None and value > high:
        return None, f"must be at most {high}, got {quote(value)}"
    return value, None


def _article(kind) -> str:
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}[kind]


class Section:
    """A mapping of named keys and sub-sections, in the order a recipe lists them.

    `rules` (on a schema's root) are checks across keys: each takes the resolved values (a
    `Node`) and returns (key path, what is wrong) pairs, reported at that key's line.
    """

    def __init__(self, doc: str, *, rules=(), **children: "Key | Section | Table"):
        self.doc, self.children, self.rules = doc, children, tuple(rules)


class Table:
    """A mapping from names the user chooses (layer names, say) to sections of one schema."""

    def __init__(self, doc: str, entry: Section):
        self.doc, self.entry = doc, entry


class Node(Mapping):
    """A read-only resolved recipe section: `recipe.train.lr` or `recipe["train"]["lr"]`."""

    def __init__(self, values: dict):
        self._values = {k: Node(v) if isinstance(v, dict) else v for k, v in values.items()}

    def __getattr__(self, name: str) -> Any:
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(name) from None

    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def to_dict(self) -> dict:
        return {k: v.to_dict() if isinstance(v, Node) else v for k, v in self._values.items()}


class Recipe(Node):
    """A checked recipe with its source file, name and the overrides applied to it."""

    def __init__(self, values: dict, source: Path, overrides: list[str], schema: Section | None = None):
        super().__init__(values)
        self._source, self._overrides, self._schema = source, overrides, schema

    def before(self, path: str) -> Any:
        """For key `path` (`prune.distill`) added to the schema later, the value that does what the
        toolchain did before it (`Key.before`); NOT_ADDED for any other path."""
        node = self._schema
        for part in path.split("."):
            if not isinstance(node, Section) or part not in node.children:
                return NOT_ADDED
            node = node.children[part]
        return node.before if isinstance(node, Key) else NOT_ADDED

    @property
    def source(self) -> Path:
        return self._source

    @property
    def name(self) -> str:
        return self._source.stem

    @property
    def overrides(self) -> list[str]:
        return list(self._overrides)

    def to_yaml(self) -> str:
        """The resolved recipe as YAML, with a header saying where it came from."""
        head = f"# resolved from {self._source}"
        if self._overrides:
            head += " with " + " ".join(self._overrides)
        return head + "\n" + yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)


def load(path: str | Path, overrides: list[str], schemas: Mapping[str, Section]) -> Recipe:
    """Read, override and check a recipe; raise UserError listing every problem."""
    path = Path(path)
    places: dict[str, str] = {}
    data, problems = _read_with_bases(path, places, [])
    for item in overrides:
        problems += _apply_override(data, item, places)

    task = data.get("task")
    if task not in schemas:
        where = places.get("task", f"{path}:1")
        close = difflib.get_close_matches(str(task), list(schemas), n=1)
        hint = f"; did you mean {close[0]}?" if close else ""
        problems.append(f"{where}: task: expected one of {', '.join(schemas)}, got {quote(task)}{hint}")
        raise UserError(*_at_most(problems))
    resolved = check(schemas[task], data, places, path)
    problems += resolved.problems
    if not problems:
        values = Node(resolved.values)
        problems += [f"{places.get(key, path)}: {key}: {what}" for rule in schemas[task].rules
                     for key, what in rule(values)]
    if problems:
        raise UserError(*_at_most(problems))
    return Recipe(resolved.values, path, list(overrides), schemas[task])


def _at_most(problems: list[str]) -> list[str]:
    if len(problems) <= MOST_PROBLEMS:
        return problems
    return problems[:MOST_PROBLEMS] + [f"... and {len(problems) - MOST_PROBLEMS} more problems"]


def _read_with_bases(path: Path, places: dict, chain: list[Path]) -> tuple[dict, list[str]]:
    """A recipe's mapping, on top of the recipe its `base:` key names (relative to it), if any."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read the recipe: {getattr(exc, 'strerror', None) or exc}")
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        _check_expansion(root, path)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        # Only the parser's own words and the line: its str() would echo lines of the file.
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark else str(path)
        raise UserError(f"{where}: not valid YAML: {getattr(exc, 'problem', None) or type(exc).__name__}")
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise UserError(f"{path}:1: a recipe must be a mapping of keys, got {type(data).__name__}")
    own_places: dict[str, str] = {}
    problems = _duplicate_keys(root, path, own_places)
    base = data.pop("base", None)
    if base is None:
        places.update(own_places)
        return data, problems
    if not isinstance(base, str) or Path(base).suffix.lower() not in (".yaml", ".yml"):
        raise UserError(f"{own_places.get('base', path)}: base: must name another recipe, a .yaml or .yml file, "
                        f"not {quote(base)}")
    try:
        base_path = (path.parent / base).resolve()
    except (OSError, ValueError, RuntimeError):       # a NUL byte, a link loop
        raise UserError(f"{own_places.get('base', path)}: base: {quote(base)} is not a usable path") from None
    if base_path in chain or len(chain) > 8:
        raise UserError(f"{own_places.get('base', path)}: base: {base} leads back to itself")
    merged, base_problems = _read_with_bases(base_path, places, chain + [path.resolve()])
    places.update(own_places)
    return _merge(merged, data), base_problems + problems


def _check_expansion(root, path) -> None:
    """Refuse a YAML tree whose aliases expand past MAX_VALUES values, before anything is built from it."""
    sizes: dict[int, int] = {}

    def size(node) -> int:
        if id(node) in sizes:           # an alias: the same node again, counted again but computed once
            return sizes[id(node)]
        sizes[id(node)] = 1             # a node that contains itself (a recursive alias) counts once
        children = node.value if isinstance(node.value, list) else []
        total = 1 + sum(size(part) for child in children
                        for part in (child if isinstance(child, tuple) else (child,)))
        sizes[id(node)] = total
        if total > MAX_VALUES:
            raise UserError(f"{path}: expands to more than {MAX_VALUES} values through YAML aliases; refusing it")
        return total

    if root is not None:
        size(root)


def _merge(base: dict, child: dict) -> dict:
    """`child` over `base`, section by section."""
    merged = dict(base)
    for key, value in child.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


class _Checked:
    def __init__(self):
        self.values: dict = {}
        self.problems: list[str] = []


def check(schema: Section, data: dict, places: dict[str, str], source: Path) -> _Checked:
    """Check `data` against `schema`, filling defaults; collect problems with their places."""
    out = _Checked()
    out.values = _check_section(schema, data, "", places, source, out.problems, schema)
    return out


def _check_section(section, data, prefix, places, source, problems, root) -> dict:
    values = {}
    for name in data:
        if name not in section.children:
            full = prefix + str(name)
            shown = prefix + quote(str(name))[1:-1]         # escaped and cut: a foreign file's lines stay unprinted
            problems.append(f"{places.get(full, source)}: {shown}: unknown key"
                            f"{_did_you_mean(str(name), prefix, section, root)}")
    for name, child in section.children.items():
        full = prefix + name
        present = name in data
        value = data.get(name)
        if isinstance(child, Key):
            if not present:
                values[name] = child.default
                continue
            value, problem = child.check(value)
            if problem:
                problems.append(f"{places.get(full, source)}: {full}: {problem}")
            values[name] = value
        elif isinstance(child, Section):
            if present and not isinstance(value, dict):
                problems.append(f"{places.get(full, source)}: {full}: expected a section of keys, got {quote(value)}")
                value = {}
            values[name] = _check_section(child, value or {}, full + ".", places, source, problems, root)
        else:  # Table
            if present and value is not None and not isinstance(value, dict):
                problems.append(f"{places.get(full, source)}: {full}: expected a mapping of names to sections, got {quote(value)}")
                value = {}
            table = {}
            for entry, entry_data in (value or {}).items():
                where = f"{full}.{entry}"
                if not isinstance(entry_data, dict):
                    problems.append(f"{places.get(where, source)}: {where}: expected a section of keys, got {quote(entry_data)}")
                    continue
                table[str(entry)] = _check_section(child.entry, entry_data, where + ".", places, source, problems, root)
            values[name] = table
    return values


def _did_you_mean(name: str, prefix: str, section: Section, root: Section) -> str:
    close = difflib.get_close_matches(name, list(section.children), n=1)
    if close:
        return f"; did you mean {prefix}{close[0]}?"
    elsewhere = [p for p in key_paths(root) if p.rsplit(".", 1)[-1] == name]
    if elsewhere:
        return f"; did you mean {elsewhere[0]}?"
    return f" (known here: {', '.join(section.children)})"


def key_paths(section: Section, prefix: str = "") -> list[str]:
    """Every key path of a schema, for example `train.lr`, in schema order."""
    paths = []
    for name, child in section.children.items():
        if isinstance(child, Section):
            paths += key_paths(child, prefix + name + ".")
        else:
            paths.append(prefix + name)
    return paths


def _duplicate_keys(node, source: Path, places: dict) -> list[str]:
    """Record each key's line in `places`; report keys a mapping lists twice."""
    lines, repeated = key_lines(node)
    places.update((key, f"{source}:{line}") for key, line in lines.items())
    return [f"{source}:{line}: {key}: listed twice" for key, line in repeated]


def _apply_override(data: dict, item: str, places: dict) -> list[str]:
    key, sep, text = item.partition("=")
    where = f"override {quote(item)}"
    if not sep or not key or any(not part for part in key.split(".")):
        return [f"{where}: expected key.sub=value"]
    try:
        if text.strip():
            _check_expansion(yaml.compose(text, Loader=yaml.SafeLoader), where)
        value = yaml.safe_load(text) if text.strip() else ""
    except yaml.YAMLError:
        value = text
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
            places.setdefault(".".join(parts[:i + 1]), where)
        if not isinstance(child, dict):
            return [f"{where}: {'.'.join(parts[:i + 1])} is a value, not a section"]
        node = child
    node[parts[-1]] = value
    places[key] = where
    return []
