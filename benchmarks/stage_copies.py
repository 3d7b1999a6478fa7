"""A benchmark's own run folder: the model stages of a finished run, copied, for stages to run in.

`fresh_copy(run, name)` makes RUN/benchmarks/NAME/ anew with the run's data, train, prune and
anchors folders (those it has), so a benchmark's quantize, qat, export and verify never touch
the user's run.
"""

from __future__ import annotations

import shutil
from pathlib import Path

MODEL_STAGES = ("data", "train", "prune", "anchors")


def fresh_copy(run: Path, name: str) -> Path:
    folder = Path(run) / "benchmarks" / name
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for stage in MODEL_STAGES:
        if (Path(run) / stage).is_dir():
            shutil.copytree(Path(run) / stage, folder / stage, symlinks=True)
    return folder
