"""A stage's headline with its wall time, for the `run` command's chained output."""

from __future__ import annotations

import time
from pathlib import Path


def timed(stage, recipe, out: Path) -> str:
    started = time.perf_counter()
    line = stage(recipe, out)
    return f"{line}  [{time.perf_counter() - started:.1f} s]"
