"""One command at a time per run folder: a lock held for the whole command.

Two commands writing into one `--out` at once would leave one recipe's data beside the
other's models; the second is refused instead, at once, with the first one's process id.
The lock is an advisory `flock` on `<out>/.toolchain.lock`, so it goes with the process
however it ends (kill -9 included) and never needs clearing. Under `torchrun` the rank-0
process holds it for all ranks.

The lock file is opened without following a link, and only a plain file of its own (one
name, not a hard link to another file) is written: a link planted there must never let a
command empty the file it points to. While the lock is held, `artifacts` writes nothing
through a link inside the run folder (a planted `<out>/train -> /elsewhere`).
"""

from __future__ import annotations

import errno
import os
import stat
from contextlib import contextmanager
from pathlib import Path

from toolchain import artifacts
from toolchain.errors import RunFailure, UserError

try:
    import fcntl
except ImportError:             # Windows: no flock; commands there are not locked
    fcntl = None

LOCK = ".toolchain.lock"


def main_process() -> bool:
    """Whether this is the process that writes the run's files: the only one, or torchrun's rank 0."""
    return os.environ.get("RANK", "0").strip() in ("0", "")


@contextmanager
def locked(out: Path, command: str):
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: --out names a file, not a folder")
    if fcntl is None or not main_process():
        with artifacts.confined(out):
            yield
        return
    out.mkdir(parents=True, exist_ok=True)
    fd = _open_lock(out / LOCK)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
            raise RunFailure(f"{out}: in use by {holder}; wait for it to finish or choose another --out") from None
        _note(fd, f"`toolchain {command}` (pid {os.getpid()})\n")
        try:
            with artifacts.confined(out):
                yield
        finally:
            _note(fd, "")
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def _note(fd: int, text: str) -> None:
    """Say in the lock file who holds it (for a second command's message); unbuffered, and only
    best effort: on a full disk the flock still holds, and the stage's own files name the trouble."""
    try:
        os.ftruncate(fd, 0)
        if text:
            os.pwrite(fd, text.encode("utf-8"), 0)
    except OSError:
        pass


def _open_lock(path: Path) -> int:
    """The lock file, opened for writing only if it is a plain file with no other name."""
    refused = (f"{path}: not the toolchain's lock file ({{}}); refusing to open it: remove it, "
               f"or choose another --out")
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0),
                     0o666)
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.EISDIR):
            raise UserError(refused.format("a link" if exc.errno == errno.ELOOP else "a folder")) from None
        raise
    info = os.fstat(fd)
    problem = ("not a plain file" if not stat.S_ISREG(info.st_mode) else
               f"a file with {info.st_nlink} names (a hard link)" if info.st_nlink != 1 else None)
    if problem:
        os.close(fd)
        raise UserError(refused.format(problem))
    os.set_blocking(fd, True)
    return fd
