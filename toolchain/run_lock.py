"""One command at a time per run folder: a lock held for the whole command.

Two commands writing into one `--out` at once would leave one recipe's data beside the
other's models; the second is refused instead, at once, with the first one's process id.
The lock is an advisory `flock` on `<out>/.toolchain.lock`, so it goes with the process
however it ends (kill -9 included) and never needs clearing. Under `torchrun` the rank-0
process holds it for all ranks.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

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
        yield
        return
    out.mkdir(parents=True, exist_ok=True)
    with open(out / LOCK, "a+", encoding="utf-8") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read(200).strip() or "another process"
            raise RunFailure(f"{out}: in use by {holder}; wait for it to finish or choose another --out") from None
        f.seek(0)
        f.truncate()
        f.write(f"`toolchain {command}` (pid {os.getpid()})\n")
        f.flush()
        try:
            yield
        finally:
            f.seek(0)
            f.truncate()
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
