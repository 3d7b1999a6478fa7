"""What each stage's results were made from, so that no stage mixes results of different settings.

Every stage writes `stage.json` into its folder beside `recipe.yaml` and `metrics.json`: the
recipe keys that decide its result (its pipeline's table, `Stages`), the fingerprints of the
earlier stages' results it read, and the sha256 of its own principal files. A stage that reads
an earlier stage's folder calls `Stages.require` first, which refuses with one line per
problem, naming what to re-run, when

- the earlier stage has no results here (or ones from a toolchain before stage records),
- the recipe given now disagrees with a key that decided the earlier result
  (`export hardware.rom1_bits=10` after a 12-bit `quantize`), or
- the earlier stage was made from results that have since been replaced (a new `train` after
  `quantize`), or its own files are not the ones it recorded (edited, or left by a run of it
  that did not finish), or from a user's folder (`data.path`) whose listing of paths, sizes
  and modification times has changed since.

A fingerprint is the sha256 of a stage.json, so it changes whenever the keys, the inputs or
the files of that result change, and not when the same recipe gives the same bytes again.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from toolchain import artifacts
from toolchain.recipe import NOT_ADDED
from toolchain.errors import UserError

RECORD = "stage.json"
MOST_LISTED = 5                  # differing keys listed per stage before "and N more"


RECORDS = ("recipe.yaml", "metrics.json", RECORD)    # what every stage writes besides its own files


class Stages:
    """A pipeline's stages: for each, the recipe keys (paths or section prefixes) that decide its
    result; `ignored` are keys inside those sections that do not (threads, checkpoint spacing)."""

    def __init__(self, decided_by: dict[str, tuple[str, ...]], ignored: tuple[str, ...] = ()):
        self.decided_by, self.ignored = decided_by, set(ignored)

    def writable(self, folder: Path, *names: str) -> None:
        """Refuse now what the stage could only be refused when it writes: files in its folder that are not ours."""
        artifacts.check_replaceable(folder, names + RECORDS)

    def require(self, out: Path, recipe, *names: str) -> dict[str, str]:
        """Check that the results of stages `names` in run folder `out` fit `recipe`; their fingerprints."""
        problems, prints = [], {}
        for name in names:
            folder = Path(out) / name
            saved = _read(folder)
            if saved is None:
                problems.append(f"{folder}: no results of `{name}` here (or ones made before stage records); "
                                f"run `toolchain {name}` with this recipe and --out first")
                continue
            now = artifacts.plain(recipe.to_dict())
            lines = []
            for key, old in saved.get("keys", {}).items():
                lines += [f"{folder} was made with {path}={_short(a)}, the recipe now says {_short(b)}"
                          for path, a, b in _differences(key, old, _lookup(now, key), recipe.before)
                          if path not in self.ignored]
            if len(lines) > MOST_LISTED:
                lines = lines[:MOST_LISTED] + [f"{folder}: and {len(lines) - MOST_LISTED} more keys differ"]
            if lines:
                problems += lines
                problems.append(f"{folder}: re-run `toolchain {name}` (or `toolchain run`) with this recipe, "
                                f"or choose another --out")
            for file, digest in saved.get("outputs", {}).items():
                if not (folder / file).is_file() or artifacts.sha256(folder / file) != digest:
                    problems.append(f"{folder / file}: not the file `{name}` recorded (changed, or written by a run "
                                    f"that did not finish); re-run `toolchain {name}` with this recipe")
            for source, listing in saved.get("sources", {}).items():
                if listing != folder_listing(Path(source)):
                    problems.append(f"{folder} was made from {source}, whose files have changed since (added, "
                                    f"removed or edited); re-run `toolchain {name}` with this recipe")
            for upstream, fingerprint in saved.get("inputs", {}).items():
                if fingerprint != _fingerprint(Path(out) / upstream):
                    problems.append(f"{folder} was made from `{upstream}` results that have since been replaced; "
                                    f"re-run `toolchain {name}` with this recipe")
            prints[name] = _fingerprint(folder)
        if problems:
            raise UserError(*problems)
        return prints

    def record(self, folder: Path, name: str, recipe, metrics: dict, inputs: dict[str, str],
               outputs: tuple[str, ...] = (), sources: tuple[Path, ...] = ()) -> None:
        """Write the stage's recipe.yaml, metrics.json and stage.json (keys, inputs, its files' sha256,
        and a listing of each of the user's folders in `sources` it read, such as data.path)."""
        folder = Path(folder)
        values = artifacts.plain(recipe.to_dict())
        record = {
            "stage": name,
            "keys": {key: _lookup(values, key) for key in self.decided_by[name]},
            "inputs": dict(sorted(inputs.items())),
            "outputs": {file: artifacts.sha256(folder / file) for file in outputs},
            "sources": {str(source): folder_listing(Path(source)) for source in sources},
        }
        artifacts.record_stage(folder, recipe, metrics)
        artifacts.write_text(folder / RECORD, json.dumps(record, indent=1, sort_keys=True) + "\n")


def data_stages(recipe, data_dir: Path | None = None) -> tuple[str, ...]:
    """The data stage a stage reads: none for the user's own folder (data.path, --data DIR)."""
    return () if recipe.data.path or data_dir is not None else ("data",)


def data_suffix(data_dir: Path) -> str:
    """The suffix of the eval / verify folder of `--data DIR`: `-<name>-<6 hex digits of its full
    path>`, so that two folders of the same last name (a/photos, b/photos) keep apart."""
    resolved = Path(data_dir).resolve()
    return f"-{resolved.name}-{hashlib.sha256(str(resolved).encode()).hexdigest()[:6]}"


def user_folders(recipe) -> tuple[Path, ...]:
    """The user's own data folders a result is made from, whose listings `record` keeps (data.path,
    and the fruit sorter's data.test_path)."""
    data = recipe.data.to_dict()
    return tuple(Path(data[key]) for key in ("path", "test_path") if data.get(key))


def _read(folder: Path) -> dict | None:
    path = folder / RECORD
    if not path.is_file():
        return None
    saved = artifacts.read_json(path)
    if not isinstance(saved, dict) or not all(isinstance(saved.get(k, {}), dict)
                                              for k in ("keys", "inputs", "outputs", "sources")):
        raise UserError(f"{path}: not a stage record; re-run `toolchain {folder.name}`")
    return saved


def dataset_records(folder: Path, dataset: str) -> tuple[str, ...]:
    """A written dataset's ownership records (relative to `folder`): they hold the sha256 of every
    image and label, so a stage's outputs that list them change with any file of the dataset."""
    return tuple(str(p.relative_to(folder)) for p in sorted((Path(folder) / dataset).rglob(artifacts.RECORD)))


def folder_listing(root: Path) -> str | None:
    """A digest of every file's path, size and modification time under a user's folder (no file is read)."""
    if not root.is_dir():
        return None
    entries = []
    for path in sorted(root.rglob("*")):
        if path.is_file() and not any(part.startswith(".") for part in path.relative_to(root).parts):
            stat = path.stat()
            entries.append(f"{path.relative_to(root)}\t{stat.st_size}\t{stat.st_mtime_ns}")
    return hashlib.sha256("\n".join(entries).encode()).hexdigest()[:16]


def _fingerprint(folder: Path) -> str | None:
    try:
        return hashlib.sha256((folder / RECORD).read_bytes()).hexdigest()[:16]
    except OSError:
        return None


def _lookup(values: dict, key: str):
    for part in key.split("."):
        values = values.get(part) if isinstance(values, dict) else None
    return values


def _differences(path: str, old, new, before_of):
    """(key path, old, new) for every leaf where the recorded and present values differ.

    A key the record does not have is a difference, unless the schema says it was added later
    (`Key.before`) and the recipe now sets it to the value that does what the toolchain did
    before it existed; a section added later is none where that holds for every key in it.
    """
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            sub = f"{path}.{key}"
            if key not in old and _as_before(sub, new[key], before_of):
                continue
            yield from _differences(sub, old.get(key), new.get(key), before_of)
    elif old != new:
        yield path, old, new


def _as_before(path: str, value, before_of) -> bool:
    """Whether `value` at `path` (a key or a section added later) does what the toolchain did before it."""
    if isinstance(value, dict):
        return bool(value) and all(_as_before(f"{path}.{k}", v, before_of) for k, v in value.items())
    return before_of(path) is not NOT_ADDED and value == before_of(path)


def _short(value, most: int = 60) -> str:
    text = json.dumps(value)
    return text if len(text) <= most else text[:most - 3] + "..."
