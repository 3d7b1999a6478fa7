"""Writing a run's output folder without ever leaving a half-written file.

Every file goes to a temporary name beside its target and is renamed over it, so a crash
or Ctrl-C leaves either the old file or the new one; a whole folder (a dataset) is filled
beside its place and moved in likewise (`staged_folder`). Each stage writes into its own
sub-folder of the run (`<out>/train`, `<out>/eval`, ...) the resolved recipe it ran with
(`recipe.yaml`) and its figures (`metrics.json`); later stages read earlier stages' files
from the same run folder.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from toolchain.errors import UserError


def write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: Path, value) -> None:
    write_text(path, json.dumps(_plain(value), indent=2) + "\n")


def write_with(path: Path, save) -> None:
    """Call `save(tmp_path)` for a writer that wants a file name (torch.save, savefig)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    try:
        save(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def replace_folder(tmp: Path, final: Path) -> None:
    """Move a fully written folder into place, removing what was there before."""
    old = final.with_name(f".{final.name}.old")
    if old.exists():
        shutil.rmtree(old)
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    if old.exists():
        shutil.rmtree(old)


@contextmanager
def staged_folder(final: Path) -> Iterator[Path]:
    """An empty folder beside `final` to fill; moved over `final` when the block ends without error.

    A crash or Ctrl-C while it is filled leaves `final` as it was (and the half-written
    folder, which the next call clears).
    """
    final = Path(final)
    tmp = final.with_name(f".{final.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    yield tmp
    replace_folder(tmp, final)


def refuse_to_replace(root: Path, marker: str, what: str, instead: str = "an empty or new folder") -> None:
    """Writing a dataset replaces its folder; refuse when that folder holds something else.

    A folder holding `marker` (the file every such dataset has) was written by us and may go;
    `what` names the kind of dataset and `instead` what to choose, in the message.
    """
    root = Path(root)
    if root.is_dir() and any(root.iterdir()) and not (root / marker).is_file():
        raise UserError(f"{root}: exists and is not {what} (no {marker}); refusing to replace it, "
                        f"choose {instead}")


def read_json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{path}: not found; run the stage that writes it first") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None


def record_stage(folder: Path, recipe, metrics: dict) -> None:
    """Write the resolved recipe and the stage's metrics into its folder."""
    write_text(Path(folder) / "recipe.yaml", recipe.to_yaml())
    write_json(Path(folder) / "metrics.json", metrics)


def _plain(value):
    """JSON-ready copy: NumPy scalars and arrays become Python numbers and lists."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value
