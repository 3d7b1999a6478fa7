"""The `run` command: stages one after another, each headline printed with its wall time."""

from __future__ import annotations

import time
from pathlib import Path

from toolchain.messages import say


def timed(stage, recipe, out: Path) -> str:
    started = time.perf_counter()
    line = stage(recipe, out)
    return f"{line}  [{time.perf_counter() - started:.1f} s]"


def run_in_order(recipe, out: Path, stages: list, last) -> str:
    """Each of `stages` in order, its headline printed with its time, then `last` (verify,
    whose headline, and failed gate, are the run's)."""
    for stage in stages:
        say(timed(stage, recipe, out))
    return last(recipe, out)
