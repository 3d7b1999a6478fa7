"""Writing a run's output folder: never a half-written file, never over a file the toolchain did not write.

Atomic: every file goes to a unique temporary name beside its target (with the user's umask)
and is renamed over it, so a crash, Ctrl-C or full disk leaves the old file or the new one;
a whole folder (a dataset, the export) is filled beside its place and moved in likewise
(`staged_folder`).

Ownership: every folder the toolchain writes into holds a record, `.written-by-toolchain.json`,
of the files it wrote there (name -> sha256). A file may be replaced only while the record
lists it with its present content; anything else (a user's own file, or one of ours the user
edited) is kept: writing over it is refused with one line, and a folder replaced whole keeps
the user's files (they move into the new folder). Inside the run folder of a command
(`confined`, set by the run lock) nothing is written through a link: a `<out>/train` planted
as a link to another place is refused, not followed. A non-empty folder without a record is not
ours and is never replaced. Each stage writes into its own sub-folder of the run
(`<out>/train`, ...) the resolved recipe it ran with (`recipe.yaml`), its figures
(`metrics.json`) and what it was made from (`stage.json`, see `toolchain.provenance`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path

import numpy as np

from toolchain.errors import UserError

RECORD = ".written-by-toolchain.json"
_RUN_FOLDER: ContextVar[Path | None] = ContextVar("run_folder", default=None)


@contextmanager
def confined(run_folder: Path) -> Iterator[None]:
    """While the block runs, every write under `run_folder` is refused where a folder on its way is a link."""
    token = _RUN_FOLDER.set(Path(os.path.abspath(run_folder)))
    try:
        yield
    finally:
        _RUN_FOLDER.reset(token)


def refuse_links(path: Path) -> None:
    """UserError when a folder between the run folder and `path` is a link (the run folder itself may be one)."""
    root = _RUN_FOLDER.get()
    if root is None:
        return
    target = Path(os.path.abspath(path))
    if not target.is_relative_to(root):
        return
    step = root
    for part in target.relative_to(root).parts[:-1]:
        step = step / part
        if step.is_symlink():
            raise UserError(f"{step}: a link inside the run folder {root}; the toolchain does not write through "
                            f"links: remove it, or choose another --out")


def write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    _check_replaceable(path)
    tmp = _temporary_file(path)
    digest = hashlib.sha256(data).hexdigest()
    try:
        with _naming(path):
            with open(tmp, "wb") as f:
                f.write(data)
        _accept(path, digest)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _remember(path, digest)


def write_text(path: Path, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: Path, value) -> None:
    """Strict JSON: a figure that is not a number (NaN, infinity) is written as null."""
    write_text(path, json.dumps(plain(value), indent=2, allow_nan=False) + "\n")


def write_with(path: Path, save) -> None:
    """Call `save(tmp_path)` for a writer that wants a file name (torch.save, savefig)."""
    path = Path(path)
    _check_replaceable(path)
    tmp = _temporary_file(path, keep_suffix=True)
    try:
        with _naming(path):
            save(tmp)
        digest = sha256(tmp)
        _accept(path, digest)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _remember(path, digest)


@contextmanager
def staged_folder(final: Path) -> Iterator[Path]:
    """An empty folder beside `final` to fill; moved over `final` when the block ends without error.

    A crash, Ctrl-C or full disk while it is filled leaves `final` as it was; files of the
    user's in `final` move into the new folder (one of the new files of the same name is refused).
    """
    final = Path(final)
    refuse_links(final)
    refuse_foreign(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    _recover(final)
    for stale in final.parent.glob(f".{final.name}.tmp-*"):   # left by a killed run; the run lock makes this safe
        shutil.rmtree(stale, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-", dir=final.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        with _naming(final, staging=tmp):
            yield tmp
        _swap_in(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _swap_in(tmp: Path, final: Path) -> None:
    """Move a fully written folder into place; what the toolchain wrote there before goes, the user's files stay."""
    tmp, final = Path(tmp), Path(final)
    _record_tree(tmp)
    _recover(final)
    if final.exists():
        refuse_foreign(final)
        for rel in _foreign_files(final):
            target = tmp / rel
            if target.exists() or target.is_symlink():
                raise UserError(f"{final / rel}: not written by the toolchain; refusing to replace it with a new "
                                f"file of that name: move it away first")
            target.parent.mkdir(parents=True, exist_ok=True)
            _keep(final / rel, target)
        old = final.with_name(f".{final.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final)


def refuse_foreign(root: Path) -> None:
    """Refuse (UserError) to replace a folder that the toolchain did not write, or whose files of ours a user changed.

    Files the user added beside ours are not a reason to refuse: `_swap_in` keeps them.
    """
    root = Path(root)
    if root.is_symlink() or (root.exists() and not root.is_dir()):
        raise UserError(f"{root}: exists and is not a folder; refusing to replace it: choose another --out")
    if not root.is_dir() or not any(root.iterdir()):
        return
    if not (root / RECORD).is_file():
        raise UserError(f"{root}: exists and was not written by the toolchain; refusing to replace it: "
                        f"choose an empty or new folder")
    for folder, _, names in _our_tree(root):
        record = _record(folder)
        for name in names:
            if name in record and not _owned(folder / name, record):
                raise UserError(f"{folder / name}: changed since the toolchain wrote it; refusing to replace "
                                f"it: move it away first")


def check_replaceable(folder: Path, names) -> None:
    """Refuse at once, before a stage's long work, the files it would only be refused at its end."""
    for name in names:
        _check_replaceable(Path(folder) / name)


def owned(path: Path) -> bool:
    """Whether the toolchain wrote `path` and it is unchanged since (so it may be replaced)."""
    path = Path(path)
    return _owned(path, _record(path.parent))


def read_json(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{path}: not found; run the stage that writes it first") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: not valid JSON (not UTF-8 text)") from None


def read_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of an `.npz` file the toolchain wrote, refusing one that is not plain numbers.

    Each member's header is read first and its size compared with the member's bytes, so an
    edited header claiming terabytes is refused before anything is allocated; object arrays
    (pickles) are never loaded; a truncated or corrupt file is one line naming it."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: not found; run the stage that writes it first")
    try:
        with zipfile.ZipFile(path) as archive:
            for member in archive.infolist():
                with archive.open(member) as f:
                    version = np.lib.format.read_magic(f)
                    header = {(1, 0): np.lib.format.read_array_header_1_0,
                              (2, 0): np.lib.format.read_array_header_2_0}.get(version)
                    if header is None:
                        raise ValueError(f"{member.filename} is .npy version {version}, not one numpy.savez writes")
                    shape, _, dtype = header(f)
                    if dtype.hasobject or dtype.kind not in "biuf":
                        raise ValueError(f"{member.filename} holds {dtype} data, not plain numbers")
                    if math.prod(shape) * dtype.itemsize > member.file_size:
                        raise ValueError(f"{member.filename} claims {list(shape)} words, more than its "
                                         f"{member.file_size} bytes")
        with np.load(path, allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        raise UserError(f"{path}: not a readable array file ({str(exc)[:200]}); re-run the stage that "
                        f"writes it") from None


def record_stage(folder: Path, recipe, metrics: dict) -> None:
    """Write the resolved recipe and the stage's metrics into its folder."""
    write_text(Path(folder) / "recipe.yaml", recipe.to_yaml())
    write_json(Path(folder) / "metrics.json", metrics)


# ---- ownership records ------------------------------------------------------------------------

def _check_replaceable(path: Path) -> None:
    refuse_links(path)
    if path.is_dir() and not path.is_symlink():
        raise UserError(f"{path}: is a folder; refusing to replace it with a file")
    if (path.exists() or path.is_symlink()) and not owned(path):
        raise UserError(f"{path}: not written by the toolchain (or changed since it was); refusing to replace it: "
                        f"move it away or choose another --out")


def _record(folder: Path) -> dict:
    return _read_record(folder).get("files", {})


def _folders(folder: Path) -> list[str]:
    """The sub-folders the toolchain created in `folder` (only those are searched for its files)."""
    return _read_record(folder).get("folders", [])


def _read_record(folder: Path) -> dict:
    try:
        saved = json.loads((folder / RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(saved, dict):
        return {}
    files, folders = saved.get("files"), saved.get("folders")
    return {"files": files if isinstance(files, dict) else {},
            "folders": [f for f in folders if isinstance(f, str)] if isinstance(folders, list) else []}


def _owned(path: Path, record: dict) -> bool:
    if path.is_symlink() or not path.is_file() or path.name not in record:
        return False
    allowed = record[path.name]
    return sha256(path) in (allowed if isinstance(allowed, list) else [allowed])


def _accept(path: Path, digest: str) -> None:
    """Before a rename: the record accepts the old content and the new, so a crash between the
    rename and `_remember` never leaves a file of ours that the record disowns."""
    record = _record(path.parent)
    old = record.get(path.name)
    record[path.name] = sorted({*(old if isinstance(old, list) else [old] if old else []), digest})
    _write_record(path.parent, record)


def _remember(path: Path, digest: str) -> None:
    record = _record(path.parent)
    record[path.name] = digest
    _write_record(path.parent, record)


def _write_record(folder: Path, record: dict, folders: list[str] | None = None) -> None:
    folders = _folders(folder) if folders is None else folders
    text = json.dumps({"written_by": "toolchain", "files": dict(sorted(record.items())),
                       "folders": sorted(folders)}, indent=1) + "\n"
    tmp = _temporary_file(folder / RECORD)
    try:
        with _naming(folder / RECORD):
            tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, folder / RECORD)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _record_tree(root: Path) -> None:
    """Record every file and sub-folder of a freshly filled folder as the toolchain's (a record per folder)."""
    for folder, dirs, names in os.walk(root):
        files = {n: sha256(Path(folder) / n) for n in names if n != RECORD}
        _write_record(Path(folder), files, [d for d in dirs if not Path(folder, d).is_symlink()])


def _our_tree(root: Path):
    """os.walk of `root` that enters only the sub-folders a record says the toolchain created:
    a folder the user made or copied in (a backup of ours with its record) is theirs, whole."""
    for folder, dirs, names in os.walk(root):
        ours = set(_folders(Path(folder)))
        foreign = [d for d in dirs if d not in ours or Path(folder, d).is_symlink()]
        dirs[:] = [d for d in dirs if d not in foreign]
        yield Path(folder), foreign, names


def _foreign_files(root: Path) -> list[Path]:
    """Paths (relative to `root`) of what in `root` the toolchain did not write: files, and whole folders."""
    found = []
    for folder, foreign, names in _our_tree(root):
        record = _record(folder)
        found += [(folder / n).relative_to(root) for n in names if n != RECORD and not _owned(folder / n, record)]
        found += [(folder / d).relative_to(root) for d in foreign]
    return found


def _keep(source: Path, target: Path) -> None:
    """Put a user's file or folder into the new folder without ever having it in neither place
    (hard links, else copies; a folder's empty sub-folders too)."""
    if source.is_symlink():
        os.symlink(os.readlink(source), target)
    elif source.is_dir():
        shutil.copytree(source, target, symlinks=True, copy_function=_link_or_copy)
    else:
        _link_or_copy(source, target)


def _link_or_copy(source, target) -> None:
    try:
        os.link(source, target)
    except OSError:
        shutil.copy2(source, target)


def _recover(final: Path) -> None:
    """A run killed between the two renames of `_swap_in` left only `.<name>.old`: put it back."""
    old = final.with_name(f".{final.name}.old")
    if old.is_dir() and not final.exists():
        os.replace(old, final)


@contextmanager
def _naming(path: Path, staging: Path | None = None) -> Iterator[None]:
    """An I/O error of a write call carries no file name ("No space left on device"): give it `path`'s.
    One that names a file in the `staging` folder of `path` names it where it was going to be."""
    try:
        yield
    except OSError as exc:
        if exc.filename is None and exc.errno is not None:
            raise OSError(exc.errno, exc.strerror or os.strerror(exc.errno), str(path)) from None
        inside = str(staging) + os.sep if staging is not None else None
        if inside and isinstance(exc.filename, str) and exc.filename.startswith(inside):
            raise OSError(exc.errno, exc.strerror, str(Path(path) / exc.filename[len(inside):])) from None
        raise


# ---- temporary names ------------------------------------------------------------------------

def _temporary_file(path: Path, keep_suffix: bool = False) -> Path:
    """A new, unique, empty file beside `path` with the permissions a plain open() would give it."""
    refuse_links(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=(".tmp" + path.suffix) if keep_suffix else ".tmp",
                               dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    return Path(tmp)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def sha256(path: Path) -> str:
    """The sha256 of a file, read in blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def plain(value):
    """JSON-ready copy: NumPy scalars and arrays become Python numbers and lists, NaN and infinity null."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value
