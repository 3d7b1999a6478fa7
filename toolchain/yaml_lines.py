"""Where each key of a YAML file is written: the line a `file:line: key: ...` message names.

A recipe (`toolchain.recipe`) and a YOLO dataset's data.yaml (`toolchain.data.yolo_labels`) both
point a user at the line of the key a problem is about. Both find it here, from the node tree
that `yaml.compose` (or a loader's `get_single_node`) builds, so the line is the file's own.
"""

from __future__ import annotations

import yaml


def key_lines(node, nested: bool = True) -> tuple[dict[str, int], list[tuple[str, int]]]:
    """(1-based line of each key, (key, line) of each key its mapping lists again) of a composed node.

    Keys below the top are dotted (`train.epochs`); a key listed twice keeps its last line.
    With `nested=False` only the top mapping's keys are read and its values are never
    walked, so an alias there costs nothing however far it would expand.
    """
    lines: dict[str, int] = {}
    repeated: list[tuple[str, int]] = []
    _walk(node, "", nested, lines, repeated)
    return lines, repeated


def _walk(node, prefix: str, nested: bool, lines: dict, repeated: list) -> None:
    if not isinstance(node, yaml.MappingNode):
        return
    seen = set()
    for key_node, value_node in node.value:
        full = prefix + str(key_node.value)
        line = key_node.start_mark.line + 1
        if full in seen:
            repeated.append((full, line))
        seen.add(full)
        lines[full] = line
        if nested:
            _walk(value_node, full + ".", nested, lines, repeated)
