"""What every family's pipeline module shares: its `COMMANDS` with `run`, and where its data is.

`commands` makes a family's CLI commands from its stages: `run` takes them in order, each
headline printed with its wall time, then verify, whose headline (and failed gate) are the
run's. `dataset_root` is the dataset a family's stages read: the user's folder (`data.path`),
else the one its data stage rendered under `<out>/data/`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from toolchain.messages import say
from toolchain.pipelines import deployment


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


def commands(stages: dict, left_out: Callable[..., tuple] = lambda recipe: ()) -> dict:
    """A family's COMMANDS: `stages` (CLI command -> stage, in the order `run` takes them, verify
    last) and `run`, the whole flow: every stage but data where data.path names the user's own
    data, but qat where the recipe does not fine-tune (qat.epochs 0), and but those
    `left_out(recipe)` names."""
    def run(recipe, out: Path) -> str:
        skipped = (set(left_out(recipe)) | ({"data"} if recipe.data.path else set())
                   | (set() if deployment.fine_tunes(recipe) else {"qat"}))
        return run_in_order(recipe, out, [stage for name, stage in stages.items()
                                          if name != "verify" and name not in skipped], stages["verify"])

    return {**stages, "run": run}


def dataset_root(recipe, out: Path, rendered: str) -> Path:
    """The recipe's dataset: data.path, else `<out>/data/<rendered>`, the family's data stage's."""
    return Path(recipe.data.path) if recipe.data.path else out / "data" / rendered
